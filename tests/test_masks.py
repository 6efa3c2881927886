"""Instance masks in their one stored shape: checked, rasterised and traced through
pycocotools, so every format and the model read the same pixels."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from labeling.errors import ValidationError
from labeling.masks import check_mask, from_bitmap, mask_area, mask_bbox, polygons_of, to_bitmap


def test_polygon_rasterises_to_its_pixels_and_extent():
    m = check_mask({"polygons": [[10, 10, 30, 10, 30, 20, 10, 20]]}, 64, 48)
    bm = to_bitmap(m, 48, 64)
    assert bm.sum() == 200 and bm[10:20, 10:30].all()
    assert mask_bbox(m, 48, 64) == (10.0, 10.0, 30.0, 20.0)


def test_rle_round_trip_and_traced_polygons():
    bm = np.zeros((48, 64), bool)
    bm[10:20, 10:30] = True
    bm |= cv2.circle(np.zeros((48, 64), np.uint8), (45, 30), 10, 1, -1).astype(bool)
    r = from_bitmap(bm)
    assert check_mask(r, 64, 48) == r
    assert (to_bitmap(r, 48, 64) == bm).all() and mask_area(r, 48, 64) == bm.sum()
    assert mask_bbox(r, 48, 64) == (10.0, 10.0, 56.0, 41.0)
    rings = polygons_of(r, 48, 64)
    assert len(rings) == 2
    back = to_bitmap({"polygons": rings}, 48, 64)
    assert (back & bm).sum() / (back | bm).sum() > 0.98


def test_uncompressed_rle_is_compressed():
    bm = np.zeros((4, 5), bool)
    bm[1:3, 2:4] = True
    runs = [9, 2, 2, 2, 5]  # column-major runs, COCO's iscrowd form
    m = check_mask({"rle": {"size": [4, 5], "counts": runs}}, 5, 4)
    assert isinstance(m["rle"]["counts"], str) and (to_bitmap(m, 4, 5) == bm).all()


def test_polygons_past_the_border_are_clipped():
    m = check_mask({"polygons": [[-3, -2, 70, 0, 70, 50]]}, 64, 48)
    xs, ys = m["polygons"][0][0::2], m["polygons"][0][1::2]
    assert min(xs) == 0 and max(xs) == 64 and min(ys) == 0 and max(ys) == 48


@pytest.mark.parametrize(("mask", "msg"), [
    ({"polygons": [[1, 2, 3, 4]]}, "at least 3"),
    ({"polygons": [[1, 2, 3, "x", 5, 6]]}, "not a number"),
    ({"polygons": []}, "non-empty"),
    ({"rle": {"size": [10, 10], "counts": "abc"}}, "not the image's"),
    ({"shape": 1}, "expected"),
    ({"polygons": [[0, 0, 1, 0, 1, 1]], "colour": 3}, "unknown key"),
])
def test_bad_masks_are_refused_by_name(mask, msg):
    with pytest.raises(ValidationError, match=msg):
        check_mask(mask, 64, 48, where="box 3 mask")
