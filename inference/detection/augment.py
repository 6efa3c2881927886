"""Training augmentation with exact box geometry: rotation, scaling, horizontal flip, colour jitter.

Images are HxWx3 uint8 arrays (what the store returns); boxes are (N, 4) float xyxy in pixel
edge coordinates (pixel i spans [i, i+1)). Rotation and scaling are one affine warp about the
image centre on a canvas of the same size, so the detector's own resize does not undo the scale.
A rotated box's new box is the axis-aligned hull of its four rotated corners: exact for the
rectangle itself. Boxes pushed mostly out of the frame are dropped (``keep`` says which stay).
Instance masks ((N, H, W) uint8, ``Augment.apply``) take the same flip and warp (nearest pixel).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


def hflip_masks(masks: np.ndarray) -> np.ndarray:
    """(N, H, W) instance masks mirrored like ``hflip`` mirrors the image."""
    return np.ascontiguousarray(masks[:, :, ::-1])


def affine_masks(masks: np.ndarray, angle_deg: float, scale: float) -> np.ndarray:
    """(N, H, W) uint8 instance masks through ``affine``'s warp (nearest pixel: still 0/1)."""
    if len(masks) == 0:
        return masks
    h, w = masks.shape[1:]
    m_edge = affine_matrix(w, h, angle_deg, scale)
    m_centre = _centre_matrix(m_edge)
    return np.stack([cv2.warpAffine(m, m_centre, (w, h), flags=cv2.INTER_NEAREST,
                                    borderMode=cv2.BORDER_CONSTANT) for m in masks])


def hflip(image: np.ndarray, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w = image.shape[1]
    out = boxes.copy()
    out[:, 0] = w - boxes[:, 2]
    out[:, 2] = w - boxes[:, 0]
    return np.ascontiguousarray(image[:, ::-1]), out


def affine_matrix(width: int, height: int, angle_deg: float, scale: float) -> np.ndarray:
    """2x3 matrix in edge coordinates: rotate by angle (counter-clockwise) and scale about the
    image centre."""
    return cv2.getRotationMatrix2D((width / 2.0, height / 2.0), angle_deg, scale)


def transform_boxes(boxes: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """Axis-aligned hull of each box's four corners mapped through ``matrix``."""
    if len(boxes) == 0:
        return boxes.reshape(0, 4).astype(np.float32)
    x1, y1, x2, y2 = boxes.T
    corners = np.stack(
        [np.stack([x1, y1], 1), np.stack([x2, y1], 1), np.stack([x1, y2], 1), np.stack([x2, y2], 1)],
        axis=1,
    )  # (N, 4, 2)
    mapped = corners @ matrix[:, :2].T + matrix[:, 2]
    return np.concatenate([mapped.min(axis=1), mapped.max(axis=1)], axis=1).astype(np.float32)


def _centre_matrix(m_edge: np.ndarray) -> np.ndarray:
    """The same map in pixel-centre coordinates (what cv2 warps with): edge = centre + 0.5."""
    m_centre = m_edge.copy()
    m_centre[:, 2] += m_edge[:, :2].sum(axis=1) * 0.5 - 0.5
    return m_centre


def affine(
    image: np.ndarray, boxes: np.ndarray, angle_deg: float, scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """Rotate + scale image and boxes together (same canvas, black border)."""
    h, w = image.shape[:2]
    m_edge = affine_matrix(w, h, angle_deg, scale)
    m_centre = _centre_matrix(m_edge)
    warped = cv2.warpAffine(
        image, m_centre, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
    )
    return warped, transform_boxes(boxes, m_edge)


def clip_boxes(
    boxes: np.ndarray, width: int, height: int, min_visible: float = 0.3, min_side: float = 2.0
) -> tuple[np.ndarray, np.ndarray]:
    """Clip to the image; keep boxes that keep ``min_visible`` of their area and ``min_side`` px."""
    if len(boxes) == 0:
        return boxes.reshape(0, 4), np.zeros(0, dtype=bool)
    clipped = boxes.copy()
    clipped[:, [0, 2]] = clipped[:, [0, 2]].clip(0, width)
    clipped[:, [1, 3]] = clipped[:, [1, 3]].clip(0, height)
    area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    cw = clipped[:, 2] - clipped[:, 0]
    ch = clipped[:, 3] - clipped[:, 1]
    keep = (cw >= min_side) & (ch >= min_side) & (cw * ch >= min_visible * np.maximum(area, 1e-6))
    return clipped[keep], keep


def colour_jitter(image: np.ndarray, rng: np.random.Generator, strength: float) -> np.ndarray:
    """Brightness, contrast, saturation and hue jitter; geometry untouched."""
    if strength <= 0:
        return image
    img = image.astype(np.float32)
    brightness = 1 + rng.uniform(-strength, strength)
    contrast = 1 + rng.uniform(-strength, strength)
    saturation = 1 + rng.uniform(-strength, strength)
    img = img * brightness
    mean = img.mean()
    img = (img - mean) * contrast + mean
    grey = img.mean(axis=2, keepdims=True)
    img = (img - grey) * saturation + grey
    img = img.clip(0, 255).astype(np.uint8)
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
    shift = int(rng.uniform(-strength, strength) * 18)  # OpenCV hue is 0..179
    hsv[..., 0] = ((hsv[..., 0].astype(np.int16) + shift) % 180).astype(np.uint8)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)


@dataclass(frozen=True)
class Augment:
    """Random augmentation; each part can be switched off (0 / 1.0 / (1, 1))."""

    max_rotation_deg: float = 10.0
    scale_range: tuple[float, float] = (0.8, 1.2)
    hflip_prob: float = 0.5
    jitter: float = 0.2

    def __call__(
        self, image: np.ndarray, boxes: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """-> (image, boxes, keep) where keep indexes the input boxes that survive."""
        image, boxes, _, keep = self.apply(image, boxes, None, rng)
        return image, boxes, keep

    def apply(
        self, image: np.ndarray, boxes: np.ndarray, masks: np.ndarray | None,
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
        """``__call__`` with (N, H, W) uint8 instance masks moved with their boxes (the same
        random draws: a sample's augmentation does not depend on whether it has masks)
        -> (image, boxes, masks of the kept boxes, keep)."""
        boxes = np.asarray(boxes, dtype=np.float32).reshape(-1, 4)
        if rng.random() < self.hflip_prob:
            image, boxes = hflip(image, boxes)
            masks = hflip_masks(masks) if masks is not None else None
        angle = rng.uniform(-self.max_rotation_deg, self.max_rotation_deg)
        scale = rng.uniform(*self.scale_range)
        keep = np.ones(len(boxes), dtype=bool)
        if angle != 0.0 or scale != 1.0:
            image, boxes = affine(image, boxes, angle, scale)
            masks = affine_masks(masks, angle, scale) if masks is not None else None
            h, w = image.shape[:2]
            boxes, keep = clip_boxes(boxes, w, h)
        image = colour_jitter(image, rng, self.jitter)
        if masks is not None:
            masks = masks[keep]
        return image, boxes, masks, np.flatnonzero(keep)
