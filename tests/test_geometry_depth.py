"""Depth units and "no return": uint16 with a scale, float metres, 0/NaN/out-of-range."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from inference.depth import (
    DepthError,
    DepthRange,
    from_metres,
    read_depth_png,
    to_metres,
    valid_mask,
)
from tests.conftest import REALDATA, needs_shared


def test_uint16_millimetres_and_other_scales() -> None:
    raw = np.array([[0, 150, 1000], [2500, 9999, 65535]], np.uint16)
    m = to_metres(raw)  # default 1000 units/m, range 0.2-10 m
    assert np.isnan(m[0, 0]) and np.isnan(m[0, 1])  # 0 and below min range
    assert m[0, 2] == pytest.approx(1.0) and m[1, 0] == pytest.approx(2.5)
    assert m[1, 1] == pytest.approx(9.999, abs=1e-6)
    assert np.isnan(m[1, 2])  # beyond max range
    tum = to_metres(np.array([[5000, 10000]], np.uint16), scale=5000.0)
    np.testing.assert_allclose(tum, [[1.0, 2.0]])
    assert valid_mask(m).sum() == 3


@pytest.mark.parametrize("scale", [1000.0, 5000.0, 10000.0, 3.3])
@pytest.mark.parametrize("lo,hi", [(0.2, 10.0), (0.7, 10.0), (0.301, 0.9), (0.0, 65.0)])
def test_uint16_conversion_is_the_table_for_every_reading(scale: float, lo: float, hi: float) -> None:
    """The compiled one-pass conversion gives the numpy table's bits for all 65536 readings
    (the range's ends compared in float32, as numpy does), for a strided view too."""
    pytest.importorskip("numba", reason="the compiled conversion needs numba (without it to_metres is the table)")
    from inference.depth import _uint16_table

    allv = np.arange(65536, dtype=np.uint16).reshape(256, 256)
    want = _uint16_table(scale, lo, hi).take(allv)
    got = to_metres(allv, scale=scale, valid=DepthRange(lo, hi))
    assert got.dtype == np.float32 and got.shape == allv.shape
    np.testing.assert_array_equal(got, want)  # NaN where NaN, equal bits elsewhere
    np.testing.assert_array_equal(to_metres(allv[:, ::3], scale=scale, valid=DepthRange(lo, hi)), want[:, ::3])


def test_float_metres_nan_inf_and_custom_range() -> None:
    f = np.array([[np.nan, np.inf, 0.0, 0.5, 3.0]], np.float32)
    m = to_metres(f, scale=1000.0, valid=DepthRange(0.3, 2.0))  # scale ignored for floats
    assert np.isnan(m[0, :3]).all() and m[0, 3] == 0.5 and np.isnan(m[0, 4])
    with pytest.raises(DepthError, match="2-D"):
        to_metres(np.zeros((2, 2, 2)))
    with pytest.raises(DepthError, match="min < max"):
        DepthRange(3, 1)


def test_png_round_trip(tmp_path) -> None:
    m = np.full((4, 6), 1.234, np.float32)
    m[0, 0] = np.nan
    p = tmp_path / "d.png"
    cv2.imwrite(str(p), from_metres(m))
    back = read_depth_png(p)
    assert np.isnan(back[0, 0])
    np.testing.assert_allclose(back[1:], 1.234, atol=1e-6)
    p8 = tmp_path / "rgb.png"
    cv2.imwrite(str(p8), np.zeros((3, 3), np.uint8))
    with pytest.raises(DepthError, match="rgb.png: 8-bit"):
        read_depth_png(p8)


@needs_shared
def test_real_tum_frame_scale_5000() -> None:
    p = REALDATA / "rgbd/open3d_testdata/RGBD/other_formats/TUM_depth.png"
    m = read_depth_png(p, scale=5000.0)
    ok = m[np.isfinite(m)]
    assert m.shape == (480, 640) and ok.size > 0.5 * m.size
    assert 0.3 < np.median(ok) < 6.0  # an office scene, metres
