"""Masks on the data side of the detector: targets carry them (with has_mask), augmentation
moves them with their boxes, and evaluation scores them (COCO segm AP beside box AP)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from inference.detection.augment import Augment
from inference.detection.data import DetectionSamples, StoreDetections
from inference.detection.errors import DetectorError
from inference.detection.evaluate import compute_metrics, format_table
from inference.detection.toy import toy_samples
from labeling.masks import from_bitmap, to_bitmap


def _extent(mask: torch.Tensor) -> list[float]:
    ys, xs = np.nonzero(mask.numpy())
    return [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]


@pytest.mark.parametrize("aug", [
    Augment(max_rotation_deg=0, scale_range=(1, 1), hflip_prob=1.0, jitter=0),
    Augment(max_rotation_deg=0, scale_range=(0.7, 0.7), hflip_prob=1.0, jitter=0),
    Augment(max_rotation_deg=0, scale_range=(1.3, 1.3), hflip_prob=0.0, jitter=0),
])
def test_augmentation_moves_masks_with_their_boxes(aug: Augment) -> None:
    data = toy_samples(3, masks=True, per_image=1, seed=7)
    data.augment = aug
    for i in range(3):
        _, t = data[i]
        assert t["masks"].shape[0] == len(t["boxes"]) == len(t["has_mask"])
        for box, mask in zip(t["boxes"], t["masks"], strict=True):
            np.testing.assert_allclose(_extent(mask), box.numpy(), atol=2.5)  # a pixel of the scaled grid


def test_augment_apply_draws_like_call() -> None:
    data = toy_samples(1, masks=True, seed=1)
    image, boxes = data.images[0], data.boxes[0]
    masks = np.stack([np.asarray(m, dtype=np.uint8) for m in data.masks[0]])
    a = Augment()(image, boxes, np.random.default_rng(4))
    b = Augment().apply(image, boxes, masks, np.random.default_rng(4))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert b[2] is not None and len(b[2]) == len(b[3])


def test_targets_mix_stored_masks_and_box_only_instances() -> None:
    image = np.zeros((20, 30, 3), np.uint8)
    poly = {"polygons": [[2, 2, 12, 2, 12, 10, 2, 10]]}
    data = DetectionSamples([image], [[[2, 2, 12, 10], [15, 5, 25, 15]]], [[1, 2]],
                            masks=[[poly, None]])
    _, t = data[0]
    assert t["masks"].dtype == torch.uint8 and t["masks"].shape == (2, 20, 30)
    assert t["has_mask"].tolist() == [True, False]
    assert int(t["masks"][0].sum()) == 80 and int(t["masks"][1].sum()) == 0
    assert "masks" not in DetectionSamples([image], [[[2, 2, 12, 10]]], [[1]])[0][1]
    with pytest.raises(DetectorError, match="one entry"):
        DetectionSamples([image], [[[2, 2, 12, 10]]], [[1]], masks=[[]])


class _FakeStore:
    """What StoreDetections reads: the store side's box dicts carry "mask"."""

    def __init__(self) -> None:
        self.classes = type("C", (), {"all": staticmethod(lambda: [{"name": "stairs"}])})()
        bitmap = np.zeros((12, 16), bool)
        bitmap[2:8, 3:9] = True
        boxes = {1: [{"class_name": "stairs", "x1": 3, "y1": 2, "x2": 9, "y2": 8,
                      "mask": from_bitmap(bitmap)},
                     {"class_name": "stairs", "x1": 10, "y1": 1, "x2": 15, "y2": 6,
                      "mask": None}]}
        self.images = type("I", (), {
            "find": staticmethod(lambda split, limit=None: [{"id": 1, "width": 16, "height": 12}]),
            "load_rgb": staticmethod(lambda _i: np.zeros((12, 16, 3), np.uint8))})()
        self.boxes = type("B", (), {
            "for_images": staticmethod(lambda ids, source="human": boxes)})()


def test_store_boxes_masks_reach_the_targets_when_asked() -> None:
    store = _FakeStore()
    _, t = StoreDetections(store, "train", masks=True)[0]
    assert t["has_mask"].tolist() == [True, False]
    assert int(t["masks"][0].sum()) == 36
    assert "masks" not in StoreDetections(store, "train")[0][1]


def _rle(h: int, w: int, x1: int, y1: int, x2: int, y2: int) -> dict:
    b = np.zeros((h, w), bool)
    b[y1:y2, x1:x2] = True
    return from_bitmap(b)


def test_mask_ap_beside_box_ap_with_box_only_gt_ignored() -> None:
    h, w = 40, 60
    gt = {"boxes": torch.tensor([[5., 5, 25, 25], [30, 10, 50, 30]]),
          "labels": torch.tensor([1, 1]), "occlusion": torch.tensor([0, 1]),
          "masks": [_rle(h, w, 5, 5, 25, 25), None], "size": (h, w)}
    good = {"boxes": gt["boxes"][:1], "labels": torch.tensor([1]), "scores": torch.tensor([0.9]),
            "masks": [_rle(h, w, 5, 5, 25, 25)]}
    m = compute_metrics([gt], [good], ["stairs"])
    assert m["mask_map50"] == pytest.approx(1.0)
    assert m["per_class"]["stairs"]["mask_ap50"] == pytest.approx(1.0)
    assert m["by_occlusion"]["low"]["mask_map50"] == pytest.approx(1.0)
    assert "mask mAP@0.5 1.0000" in format_table(m)
    # A detection of the box-only instance is neither a TP nor an FP for mask AP.
    both = {"boxes": gt["boxes"], "labels": torch.tensor([1, 1]),
            "scores": torch.tensor([0.8, 0.95]),
            "masks": [_rle(h, w, 5, 5, 25, 25), _rle(h, w, 30, 10, 50, 30)]}
    assert compute_metrics([gt], [both], ["stairs"])["mask_map50"] == pytest.approx(1.0)
    # Right box, wrong mask: box AP holds, mask AP falls.
    wrong = dict(good, masks=[_rle(h, w, 5, 5, 25, 9)])
    m = compute_metrics([gt], [wrong], ["stairs"])
    assert m["map50"] > 0.4 and m["mask_map50"] == pytest.approx(0.0)
    # Box-only predictions: no mask metrics at all.
    plain = {k: v for k, v in good.items() if k != "masks"}
    assert "mask_map50" not in compute_metrics([gt], [plain], ["stairs"])
    assert to_bitmap(good["masks"][0], h, w).sum() == 400
