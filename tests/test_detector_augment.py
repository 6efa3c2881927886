"""Augmentations move boxes exactly like the pixels they cover."""

from __future__ import annotations

import numpy as np
import pytest

from inference.detection.augment import Augment, affine, colour_jitter, hflip


def _rect_image(box, w=160, h=120):
    img = np.zeros((h, w, 3), np.uint8)
    x1, y1, x2, y2 = box
    img[y1:y2, x1:x2] = (250, 200, 40)
    return img, np.array([box], np.float32)


def _bbox_of_pixels(img: np.ndarray) -> np.ndarray:
    mask = img.max(axis=2) >= 128  # half intensity: the edge of a bilinearly warped rectangle
    ys, xs = np.nonzero(mask)
    return np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], np.float32)


def test_hflip_box_matches_pixels() -> None:
    img, boxes = _rect_image((20, 30, 70, 90))
    out, b = hflip(img, boxes)
    assert np.abs(_bbox_of_pixels(out) - b[0]).max() <= 1e-6
    assert b[0].tolist() == [90, 30, 140, 90]


@pytest.mark.parametrize("angle,scale", [(0.0, 1.3), (0.0, 0.7), (15.0, 1.0), (-25.0, 1.1),
                                         (37.0, 0.8)])
def test_rotation_and_scaling_box_matches_pixels_within_1px(angle: float, scale: float) -> None:
    img, boxes = _rect_image((50, 35, 100, 80))
    out, b = affine(img, boxes, angle, scale)
    assert np.abs(_bbox_of_pixels(out) - b[0]).max() <= 1.0


def test_random_augment_keeps_boxes_exact_and_drops_boxes_leaving_frame() -> None:
    aug = Augment(max_rotation_deg=20, scale_range=(0.7, 1.3), hflip_prob=0.5, jitter=0.0)
    for seed in range(8):
        img, boxes = _rect_image((55, 40, 105, 85))
        out, b, keep = aug(img, boxes, np.random.default_rng(seed))
        assert keep.tolist() == [0]
        assert np.abs(_bbox_of_pixels(out) - b[0]).max() <= 1.0
    img, boxes = _rect_image((0, 0, 12, 12))
    out, b, keep = Augment(max_rotation_deg=0, scale_range=(2.0, 2.0), hflip_prob=0, jitter=0)(
        img, boxes, np.random.default_rng(0))
    assert len(keep) == 0 and b.shape == (0, 4)


def test_colour_jitter_changes_colours_not_geometry() -> None:
    img, boxes = _rect_image((20, 30, 70, 90))
    img[:] += 30  # non-black background so brightness shows
    out = colour_jitter(img, np.random.default_rng(1), 0.4)
    assert out.shape == img.shape and out.dtype == np.uint8
    assert not np.array_equal(out, img)
