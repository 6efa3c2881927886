"""Datasets the training and evaluation code consume: torchvision detection format.

Each item is ``(image float CxHxW in [0, 1], target)`` with target ``boxes`` (N, 4) xyxy px,
``labels`` (N,) int64 = 1 + position of the class in the store's class list, ``image_id`` and
``occlusion`` (N,) int64 codes (OCCLUSION_LEVELS index, -1 unknown; used by evaluation only).
A dataset built with masks adds ``masks`` (N, H, W) uint8 and ``has_mask`` (N,) bool: an
instance without a mask has an all-zero row and ``has_mask`` False (the mask head learns only
from the others, inference/detection/mask_head.py). Masks are decoded per item
(labeling.masks.to_bitmap) and augmented with their boxes.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from inference.detection.augment import Augment
from inference.detection.errors import DetectorError
from labeling.masks import to_bitmap

# One instance's mask as a dataset holds it: a stored mask dict, a bool (H, W) bitmap, or None.
MaskEntry = dict | np.ndarray | None

OCCLUSION_LEVELS = ("low", "medium", "high")


def occlusion_code(value: Any) -> int:
    v = str(value or "unknown").lower()
    return OCCLUSION_LEVELS.index(v) if v in OCCLUSION_LEVELS else -1


def store_class_names(store: Any) -> list[str]:
    """The store's class names in taxonomy order: label i+1 means names[i]."""
    return [c["name"] for c in store.classes.all()]


def _box_class(box: dict) -> str:
    for key in ("class_name", "class", "name", "label"):
        if key in box:
            return str(box[key])
    raise DetectorError(f"box {box.get('id', '?')} has no class name field")


def _box_mask(box: dict) -> dict | None:
    """A store box's mask dict (None: the box has none; JSON text is read)."""
    mask = box.get("mask")
    if isinstance(mask, str):
        mask = json.loads(mask)
    return mask if isinstance(mask, dict) else None


def to_tensor(rgb: np.ndarray) -> torch.Tensor:
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise DetectorError(f"expected an HxWx3 RGB image, got shape {rgb.shape}")
    return torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float().div_(255.0)


class DetectionSamples(Dataset):
    """Images + boxes already in memory (tests, generated benchmarks, the store adapter)."""

    def __init__(
        self,
        images: Sequence[np.ndarray | None],  # None: a subclass's load() reads it
        boxes: Sequence[np.ndarray],
        labels: Sequence[np.ndarray],
        *,
        occlusion: Sequence[np.ndarray] | None = None,
        image_ids: Sequence[int] | None = None,
        augment: Augment | None = None,
        seed: int = 0,
        masks: Sequence[Sequence[MaskEntry]] | None = None,
    ) -> None:
        if not (len(images) == len(boxes) == len(labels)):
            raise DetectorError("images, boxes and labels must have the same length")
        if masks is not None and (len(masks) != len(boxes) or any(
                len(m) != len(b) for m, b in zip(masks, boxes, strict=True))):
            raise DetectorError("masks need one entry (a mask or None) per box of every image")
        self.images = list(images)
        self.boxes = [np.asarray(b, dtype=np.float32).reshape(-1, 4) for b in boxes]
        self.labels = [np.asarray(lab, dtype=np.int64).reshape(-1) for lab in labels]
        self.occlusion = (
            [np.asarray(o, dtype=np.int64).reshape(-1) for o in occlusion]
            if occlusion is not None
            else [np.full(len(b), -1, dtype=np.int64) for b in self.boxes]
        )
        self.image_ids = list(image_ids) if image_ids is not None else list(range(len(images)))
        self.masks = [list(m) for m in masks] if masks is not None else None
        # (width, height) per image: what anchor fitting needs without decoding any image.
        self.image_sizes = [(int(im.shape[1]), int(im.shape[0])) if im is not None else (0, 0)
                            for im in self.images]
        self.augment = augment
        self.seed = seed
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Different, reproducible augmentation per epoch (and per rank via the sampler)."""
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.images)

    def load(self, index: int) -> np.ndarray:
        image = self.images[index]
        if image is None:
            raise DetectorError(f"image {self.image_ids[index]} is not in memory")
        return image

    def instance_masks(self, index: int, height: int, width: int
                       ) -> tuple[np.ndarray, np.ndarray] | None:
        """(N, H, W) uint8 masks and (N,) has_mask of an item, None for a box-only dataset."""
        if self.masks is None:
            return None
        entries = self.masks[index]
        out = np.zeros((len(entries), height, width), dtype=np.uint8)
        has = np.zeros(len(entries), dtype=bool)
        for i, m in enumerate(entries):
            if m is None:
                continue
            bitmap = np.asarray(m, dtype=bool) if isinstance(m, np.ndarray) else \
                to_bitmap(m, height, width)
            if bitmap.shape != (height, width):
                raise DetectorError(f"image {self.image_ids[index]}: mask {i} is"
                                    f" {bitmap.shape}, the image ({height}, {width})")
            out[i] = bitmap
            has[i] = True
        return out, has

    def __getitem__(self, index: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        rgb = self.load(index)
        boxes, labels, occ = self.boxes[index], self.labels[index], self.occlusion[index]
        inst = self.instance_masks(index, rgb.shape[0], rgb.shape[1])
        masks, has = inst if inst is not None else (None, None)
        if self.augment is not None:
            rng = np.random.default_rng([self.seed, self.epoch, index])
            rgb, boxes, masks, keep = self.augment.apply(rgb, boxes, masks, rng)
            labels, occ = labels[keep], occ[keep]
            has = has[keep] if has is not None else None
        target = {
            "boxes": torch.as_tensor(boxes, dtype=torch.float32).reshape(-1, 4),
            "labels": torch.as_tensor(labels, dtype=torch.int64),
            "occlusion": torch.as_tensor(occ, dtype=torch.int64),
            "image_id": torch.tensor(int(self.image_ids[index])),
        }
        if masks is not None and has is not None:
            target["masks"] = torch.from_numpy(np.ascontiguousarray(masks)).reshape(
                -1, rgb.shape[0], rgb.shape[1])
            target["has_mask"] = torch.from_numpy(has)
        return to_tensor(rgb), target


class StoreDetections(DetectionSamples):
    """One split of the store; images are read lazily, boxes once at construction."""

    def __init__(
        self,
        store: Any,
        split: str,
        *,
        classes: Sequence[str] | None = None,
        source: str = "labelled",
        augment: Augment | None = None,
        seed: int = 0,
        limit: int | None = None,
        masks: bool = False,
    ) -> None:
        """``source``: which boxes are truth (labeling Boxes.for_images: "labelled" = human boxes
        and accepted suggestions). ``masks``: targets carry the boxes' masks."""
        names = list(classes) if classes is not None else store_class_names(store)
        index = {n: i + 1 for i, n in enumerate(names)}
        rows = store.images.find(split=split, limit=limit)
        image_ids = [int(r["id"]) for r in rows]
        by_image = store.boxes.for_images(image_ids, source=source)
        ids, boxes, labels, occ = [], [], [], []
        inst: list[list[MaskEntry]] = []
        for image_id in image_ids:
            b, lab, o = [], [], []
            m: list[MaskEntry] = []
            for box in by_image.get(image_id, []):
                name = _box_class(box)
                if name not in index:
                    raise DetectorError(f"image {image_id}: box class '{name}' not in {names}")
                b.append([box["x1"], box["y1"], box["x2"], box["y2"]])
                lab.append(index[name])
                o.append(occlusion_code(box.get("occlusion")))
                m.append(_box_mask(box))
            ids.append(image_id)
            boxes.append(np.asarray(b, dtype=np.float32).reshape(-1, 4))
            labels.append(np.asarray(lab, dtype=np.int64))
            occ.append(np.asarray(o, dtype=np.int64))
            inst.append(m)
        super().__init__(
            [None] * len(ids), boxes, labels, occlusion=occ, image_ids=ids, augment=augment,
            seed=seed, masks=inst if masks else None,
        )
        self.image_sizes = [(int(r["width"]), int(r["height"])) for r in rows]
        self.store = store
        self.split = split
        self.classes = names

    def load(self, index: int) -> np.ndarray:
        return np.asarray(self.store.images.load_rgb(self.image_ids[index]))


def collate(batch: list) -> tuple[list[torch.Tensor], list[dict[str, torch.Tensor]]]:
    images, targets = zip(*batch, strict=True)
    return list(images), list(targets)
