"""Coloured rectangles on noise: a tiny detection set that needs no simulator or store.

Used by tests and smoke runs to prove that a training step learns something. Class c is drawn
in a fixed colour, so the task is learnable in a few steps.
"""

from __future__ import annotations

import numpy as np

from inference.detection.data import DetectionSamples

COLOURS = np.array([(230, 40, 40), (40, 200, 60), (50, 80, 230), (230, 200, 30)], np.uint8)


def toy_samples(n: int, *, width: int = 128, height: int = 96, num_classes: int = 2,
                per_image: int = 2, seed: int = 0) -> DetectionSamples:
    rng = np.random.default_rng(seed)
    images, boxes, labels, occ = [], [], [], []
    for _ in range(n):
        img = rng.integers(0, 90, (height, width, 3), dtype=np.uint8)
        b, lab = [], []
        for _ in range(per_image):
            w = int(rng.integers(width // 5, width // 2))
            h = int(rng.integers(height // 5, height // 2))
            x = int(rng.integers(0, width - w))
            y = int(rng.integers(0, height - h))
            c = int(rng.integers(1, num_classes + 1))
            img[y:y + h, x:x + w] = COLOURS[(c - 1) % len(COLOURS)]
            b.append([x, y, x + w, y + h])
            lab.append(c)
        images.append(img)
        boxes.append(np.array(b, np.float32))
        labels.append(np.array(lab, np.int64))
        occ.append(rng.integers(0, 3, per_image))
    return DetectionSamples(images, boxes, labels, occlusion=occ)
