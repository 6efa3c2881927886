"""Distance read inside a box's instance mask (inference.distance.mask_read) on analytic depth
scenes: the mask's own pixels, not an occluder in the box; glass that the mask reads through
takes the floor contact at the mask's bottom; boxes without a mask read exactly as before;
and the safety invariant: a hazard within 0.5 m of the camera is never green."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from inference.distance import (
    METHOD_DEPTH,
    METHOD_FLOOR,
    METHOD_NONE,
    DistanceSettings,
    estimate_distances,
)
from labeling.masks import from_bitmap
from tests.test_geometry_scene import INTR, MOUNT, Panel, panel_box, render_depth


def panel_mask(panels: list[Panel], k: int) -> np.ndarray:
    """Pixels where panel k is the nearest surface (a glass panel counted as opaque: its pane
    is what a labeller outlines)."""
    solid = [dataclasses.replace(p, glass=False) for p in panels]
    with_k = render_depth(INTR, MOUNT, solid)
    without = render_depth(INTR, MOUNT, [p for i, p in enumerate(solid) if i != k])
    return np.isfinite(with_k) & ~(np.abs(with_k - np.nan_to_num(without, nan=np.inf)) < 1e-6)


def _fields(r, i: int) -> tuple:
    return (r.method[i], r.reason[i], r.zone[i], float(r.distance_m[i]), tuple(r.point_base[i]))


def test_mask_reads_the_object_not_the_occluder_in_its_box() -> None:
    wall = Panel(x=4.15, y0=-0.6, y1=0.6, top=1.6)  # the object, 4.0 m ahead
    pole = Panel(x=1.65, y0=-0.25, y1=0.05, top=1.8)  # an occluder standing in front of it
    panels = [wall, pole]
    depth = render_depth(INTR, MOUNT, panels)
    box = panel_box(INTR, MOUNT, wall)[None]
    m = panel_mask(panels, 0)
    r = estimate_distances(box, ["elevator"], depth, INTR, MOUNT, masks=[m])
    assert r.method[0] == METHOD_DEPTH
    assert r.distance_m[0] == pytest.approx(4.0, abs=0.03)
    assert abs(r.point_base[0, 0] - 4.15) < 0.03 and -0.6 <= r.point_base[0, 1] <= 0.6
    # the stored forms (RLE) read the same as the bitmap
    r2 = estimate_distances(box, ["elevator"], depth, INTR, MOUNT, masks=[from_bitmap(m)])
    assert _fields(r2, 0) == _fields(r, 0)


def test_boxes_without_a_mask_read_as_the_box_estimator() -> None:
    wall = Panel(x=3.15, y0=-0.9, y1=-0.2, top=1.5)
    chair = Panel(x=2.15, y0=0.3, y1=0.8, top=0.9)
    panels = [wall, chair]
    depth = render_depth(INTR, MOUNT, panels)
    boxes = np.array([panel_box(INTR, MOUNT, p) for p in panels])
    classes = ["elevator", "furniture"]
    plain = estimate_distances(boxes, classes, depth, INTR, MOUNT)
    for masks in ([None, None], [panel_mask(panels, 0), None]):
        r = estimate_distances(boxes, classes, depth, INTR, MOUNT, masks=masks)
        assert _fields(r, 1) == _fields(plain, 1)
    off = estimate_distances(boxes, classes, depth, INTR, MOUNT, DistanceSettings(use_masks=False),
                             masks=[panel_mask(panels, 0), panel_mask(panels, 1)])
    for i in range(2):
        assert _fields(off, i) == _fields(plain, i)


def test_glass_mask_reading_through_takes_the_floor_contact() -> None:
    glass = Panel(x=2.65, y0=-0.5, y1=0.5, top=2.0, glass=True)  # 2.5 m ahead
    back = Panel(x=7.0, y0=-5, y1=5, top=3.0)  # the room seen through it
    panels = [glass, back]
    depth = render_depth(INTR, MOUNT, panels)
    m = panel_mask(panels, 0)
    r = estimate_distances(panel_box(INTR, MOUNT, glass)[None], ["glass_door"], depth, INTR, MOUNT, masks=[m])
    assert r.method[0] == METHOD_FLOOR and "glass" in r.reason[0]
    assert r.distance_m[0] == pytest.approx(2.5, abs=0.05) and abs(r.point_base[0, 2]) < 1e-6


def test_glass_cut_by_the_bottom_border_reading_through_gets_no_distance() -> None:
    glass = Panel(x=0.45, y0=-0.6, y1=0.6, top=2.0, glass=True)  # its foot is below the image
    back = Panel(x=5.0, y0=-5, y1=5, top=3.0)
    panels = [glass, back]
    depth = render_depth(INTR, MOUNT, panels)
    m = panel_mask(panels, 0)
    r = estimate_distances(np.array([[0, 0, 640, 480]], float), ["glass_door"], depth, INTR, MOUNT, masks=[m])
    assert r.method[0] == METHOD_NONE and "bottom border" in r.reason[0]
    assert r.zone[0] == "unknown"


def test_an_edge_ring_around_an_object_without_returns_is_not_read() -> None:
    """An object beyond the sensor's reach returns nothing; a predicted mask spilling 2 px onto
    what surrounds it must not turn that surround into its distance."""
    obj = Panel(x=4.15, y0=-0.4, y1=0.4, top=1.5)
    panels = [obj, Panel(x=2.15, y0=-1.5, y1=1.5, top=0.3)]  # a low bench in front of its foot
    depth = render_depth(INTR, MOUNT, panels)
    m = panel_mask(panels, 0)
    depth[m] = np.nan  # the object's own pixels: no return
    spilled = cv2.dilate(m.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    r = estimate_distances(panel_box(INTR, MOUNT, obj)[None], ["person"], depth, INTR, MOUNT, masks=[spilled])
    assert r.method[0] == METHOD_NONE and "too few valid depth pixels in the mask" in r.reason[0]


@pytest.mark.parametrize("cls", ["person", "furniture", "staircase", "glass_door", "display_cabinet"])
@pytest.mark.parametrize("ahead", [0.25, 0.35, 0.5])
@pytest.mark.parametrize("spill", [0, 3])
def test_a_hazard_within_half_a_metre_is_never_green(cls: str, ahead: float, spill: int) -> None:
    """Safety invariant: whatever the class, with the true mask or one spilling onto the far
    room behind, a hazard whose near face is within 0.5 m of the camera is not green."""
    glassy = cls in ("glass_door", "display_cabinet")
    obj = Panel(x=MOUNT.forward + ahead, y0=-0.3, y1=0.3, top=1.2, glass=glassy)
    panels = [obj, Panel(x=6.0, y0=-5, y1=5, top=3.0)]
    depth = render_depth(INTR, MOUNT, panels)
    m = panel_mask(panels, 0)
    if spill:
        m = cv2.dilate(m.astype(np.uint8), np.ones((2 * spill + 1, 2 * spill + 1), np.uint8)).astype(bool)
    box = np.array([*np.argwhere(m.any(axis=0))[[0, -1]].ravel(), 0, 0], float)
    rows = np.flatnonzero(m.any(axis=1))
    box = np.array([box[0], rows[0], box[1] + 1, rows[-1] + 1], float)
    r = estimate_distances(box[None], [cls], depth, INTR, MOUNT, masks=[m])
    assert r.zone[0] != "green", (r.method[0], r.reason[0], r.distance_m[0])
    if r.method[0] != METHOD_NONE:
        assert r.distance_m[0] <= ahead + 0.1
