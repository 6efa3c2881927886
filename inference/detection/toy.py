"""Coloured rectangles (or ellipses, with masks) on noise: a tiny detection set that needs no
simulator or store.

Used by tests and smoke runs to prove that a training step learns something. Class c is drawn
in a fixed colour, so the task is learnable in a few steps. With ``masks`` the objects are
ellipses filling their boxes and each carries its visible mask (what later objects leave of
it); ``unmasked`` is the share of images whose boxes have no mask (box-only labels), so a set
mixes both kinds as real stores do.
"""

from __future__ import annotations

import cv2
import numpy as np

from inference.detection.data import DetectionSamples, MaskEntry

COLOURS = np.array([(230, 40, 40), (40, 200, 60), (50, 80, 230), (230, 200, 30)], np.uint8)


def _ellipse(height: int, width: int, x: int, y: int, w: int, h: int) -> np.ndarray:
    canvas = np.zeros((height, width), np.uint8)
    centre = ((2 * x + w - 1) / 2.0, (2 * y + h - 1) / 2.0)
    cv2.ellipse(canvas, ((centre[0], centre[1]), (float(w), float(h)), 0.0), 1, -1)
    return canvas.astype(bool)


def toy_samples(n: int, *, width: int = 128, height: int = 96, num_classes: int = 2,
                per_image: int = 2, seed: int = 0, masks: bool = False,
                unmasked: float = 0.0) -> DetectionSamples:
    rng = np.random.default_rng(seed)
    images, boxes, labels, occ = [], [], [], []
    inst: list[list[MaskEntry]] = []
    for k in range(n):
        img = rng.integers(0, 90, (height, width, 3), dtype=np.uint8)
        b, lab, shapes = [], [], []
        for _ in range(per_image):
            w = int(rng.integers(width // 5, width // 2))
            h = int(rng.integers(height // 5, height // 2))
            x = int(rng.integers(0, width - w))
            y = int(rng.integers(0, height - h))
            c = int(rng.integers(1, num_classes + 1))
            colour = COLOURS[(c - 1) % len(COLOURS)]
            if masks:
                shape = _ellipse(height, width, x, y, w, h)
                img[shape] = colour
                shapes.append(shape)
            else:
                img[y:y + h, x:x + w] = colour
            b.append([x, y, x + w, y + h])
            lab.append(c)
        images.append(img)
        boxes.append(np.array(b, np.float32))
        labels.append(np.array(lab, np.int64))
        occ.append(rng.integers(0, 3, per_image))
        if masks:
            boxed_only = k < round(unmasked * n)
            visible: list[MaskEntry] = []
            for i, shape in enumerate(shapes):
                later = np.zeros_like(shape)
                for s in shapes[i + 1:]:
                    later |= s
                visible.append(None if boxed_only else shape & ~later)
            inst.append(visible)
    return DetectionSamples(images, boxes, labels, occlusion=occ,
                            masks=inst if masks else None)
