"""The distance estimator's stages one at a time (inference.distance.*): the flat public
settings project onto every stage's own settings and lose no field, each stage checks its
own fields, and on ray-cast panels the floor contact, the grid read, the layer choice with
its spill test, the verdict and the 3D point each do their one job; composed, they are
`estimate_distances`."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from inference.camera import floor_points
from inference.distance import DistanceError, DistanceSettings, estimate_distances
from inference.distance.choice import LayerSettings, choose_layer, spill_layers
from inference.distance.common import METHOD_DEPTH, METHOD_NONE, Reading
from inference.distance.contact import ContactSettings, floor_contact
from inference.distance.geometry import read_frame
from inference.distance.grid_read import GridSettings, read_grid
from inference.distance.near import NearPartSettings
from inference.distance.pipeline import read_contact
from inference.distance.point import place_points
from inference.distance.settings import Stages
from inference.distance.verdict import VerdictSettings, judge
from tests.test_geometry_scene import INTR, MOUNT, Panel, panel_box, render_depth

# the public settings' fields, in order: job params, the CLI and the fits set them by name
PUBLIC_FIELDS = (
    "inner_fraction", "statistic", "percentile", "layer_fraction", "layer_tol_m", "layer_tol_rel", "grid",
    "min_valid_pixels", "min_valid_fraction", "transparent_classes", "bottom_classes", "bottom_fraction",
    "contact_region", "contact_tol_rel", "contact_tol_m", "contact_q", "smooth_q", "contact_layer_fraction",
    "beyond_layer_fraction", "floor_height_m", "floor_height_rel", "glass_ratio", "glass_margin_m",
    "min_bottom_margin_px", "floor_max_m_per_px", "depth_max_m", "reach_empty_fraction", "floor_contact_classes",
    "above_empty_fraction", "spill_fraction", "spill_rows_px", "spill_rounds", "overhead_classes",
    "contact_min_samples", "support_min_height_m", "support_drop_m", "support_rise_m", "support_gap_px",
    "support_max_px", "refine_cells", "refine_half_px", "refine_max_px", "layer_weights", "layer_candidates",
    "ring_offset_px", "force_layer", "keep_layer_features", "refuse_unreliable", "refusal_weights",
    "refuse_sq_m2", "use_masks", "mask_erode_px", "mask_smooth_px", "mask_q", "mask_floor_classes",
    "mask_centre", "zones",
)
# read by the pipeline itself rather than by one stage
PIPELINE_FIELDS = {"statistic", "transparent_classes", "keep_layer_features", "use_masks", "zones"}


def test_public_settings_keep_their_fields_and_every_one_reaches_a_stage() -> None:
    names = tuple(f.name for f in dataclasses.fields(DistanceSettings))
    assert names == PUBLIC_FIELDS
    stage_fields: set[str] = set()
    for stage in DistanceSettings().stages:
        for f in dataclasses.fields(stage):
            assert f.name in names, f"{type(stage).__name__}.{f.name} is no public setting"
            stage_fields.add(f.name)
    assert set(names) - stage_fields <= PIPELINE_FIELDS


def test_a_public_setting_reaches_every_stage_that_reads_it() -> None:
    st = DistanceSettings(grid=8, layer_tol_m=0.2).stages
    assert isinstance(st, Stages)
    assert st.grid.grid == st.layers.grid == st.near.grid == st.verdict.grid == st.scorer.grid == 8
    assert st.layers.layer_tol_m == st.supports.layer_tol_m == st.near.layer_tol_m == 0.2
    # each stage's own defaults are the public defaults (the inner read alone has no
    # "contact" statistic of its own)
    defaults = DistanceSettings()
    for stage in defaults.stages:
        own = type(stage)()
        for f in dataclasses.fields(stage):
            if (type(stage).__name__, f.name) != ("InnerSettings", "statistic"):
                assert getattr(own, f.name) == getattr(defaults, f.name), f"{type(stage).__name__}.{f.name}"


def test_stages_check_their_own_fields() -> None:
    with pytest.raises(DistanceError, match="grid must be >= 1"):
        GridSettings(grid=0)
    with pytest.raises(DistanceError, match="spill_rounds"):
        LayerSettings(spill_rounds=-1)
    with pytest.raises(DistanceError, match="smooth_q"):
        NearPartSettings(smooth_q=101.0)
    with pytest.raises(DistanceError, match="above_empty_fraction"):
        VerdictSettings(above_empty_fraction=1.5)
    # and through the public settings, with the same messages
    with pytest.raises(DistanceError, match="spill_rounds must be >= 0"):
        DistanceSettings(spill_rounds=-1)
    with pytest.raises(DistanceError, match="statistic must be"):
        DistanceSettings(statistic="mean")


def _scene() -> tuple[np.ndarray, np.ndarray]:
    """A wall 4 m ahead and a panel on the floor 2 m ahead, with the panel's box."""
    panel = Panel(x=2.0, y0=-0.3, y1=0.3, top=0.8)
    depth = render_depth(INTR, MOUNT, [Panel(x=4.0, y0=-3, y1=3, top=2.5), panel])
    return depth, panel_box(INTR, MOUNT, panel)[None]


def test_floor_contact_of_a_box_on_the_floor_is_where_its_lower_edge_meets_it() -> None:
    depth, box = _scene()
    high = np.array([[300.0, 10.0, 340.0, 40.0]])  # above the horizon
    cut = np.array([[300.0, 300.0, 340.0, INTR.height]])  # cut by the image's bottom border
    f = read_frame(np.concatenate([box, high, cut]), ["furniture"] * 3, depth, INTR, MOUNT)
    c = floor_contact(f, ContactSettings())
    assert c.on_floor.tolist() == [True, False, False]
    assert c.above.tolist() == [False, True, False]
    assert c.cut.tolist() == [False, False, True]
    u, v = 0.5 * (box[0, 0] + box[0, 2]) - 0.5, box[0, 3] - 0.5
    p = MOUNT.optical_to_base(floor_points(INTR, MOUNT, np.array([u]), np.array([v])))
    cam = MOUNT.translation()
    assert c.r_floor[0] == pytest.approx(np.hypot(p[0, 0] - cam[0], p[0, 1] - cam[1]))
    assert c.r_floor[0] == pytest.approx(1.85, abs=0.1)  # the panel stands 2 m ahead of the base
    assert np.isnan(c.r_floor[1:]).all()


def test_grid_read_drops_the_floor_and_bounds_at_the_contact() -> None:
    depth, box = _scene()
    f = read_frame(box, ["furniture"], depth, INTR, MOUNT)
    c = floor_contact(f, ContactSettings())
    g = read_grid(f, c, GridSettings())
    assert g.obj_samples.shape == (1, 256)
    r = g.obj_samples[np.isfinite(g.obj_samples)]
    assert len(r) > 100 and np.allclose(r, r.min(), atol=0.05)  # only the panel: its floor is gone
    assert g.bound[0] > r.min() and not g.beyond[0]
    assert np.isnan(g.below).all()  # below an object on the floor is floor


def test_layer_choice_takes_the_farthest_large_layer_and_sets_aside_what_continues_below() -> None:
    s = LayerSettings()
    rng = np.random.default_rng(0)
    row = np.concatenate([2.0 + 0.01 * rng.standard_normal(80), 4.0 + 0.01 * rng.standard_normal(176)])
    samples = np.float32(row)[None]
    srt = np.sort(samples, axis=1)
    bound, far, frac = np.array([np.inf]), np.array([True]), np.array([0.1])
    nothing_below = np.full((1, 16), np.nan, np.float32)
    r, _, lo, hi, hidden = spill_layers(samples, srt, bound, far, frac, nothing_below, np.array([True]), s)
    assert 3.9 < lo[0] <= r[0] <= hi[0] < 4.1 and not hidden[0]
    # the 4 m surface continues below the box: it stands in front of the object, the 2 m one is left
    below = np.full((1, 16), 4.0, np.float32)
    r, _, lo, _, hidden = spill_layers(samples, srt, bound, far, frac, below, np.array([True]), s)
    assert 1.9 < r[0] < 2.1 and not hidden[0]
    # both continue below: hidden
    below[0, :8] = 2.0
    r, _, _, _, hidden = spill_layers(samples, srt, bound, far, frac, below, np.array([True]), s)
    assert hidden[0] and np.isnan(r[0])


def test_layer_choice_in_a_frame_reads_the_panel_not_the_wall_behind() -> None:
    depth, box = _scene()
    f = read_frame(box, ["furniture"], depth, INTR, MOUNT)
    c = floor_contact(f, ContactSettings())
    g = read_grid(f, c, GridSettings())
    ch = choose_layer(f, c, g, np.array([False]), LayerSettings())
    assert ch.r_depth[0] == pytest.approx(1.85, abs=0.1) and not ch.hidden[0]


def test_verdict_says_why_there_is_no_number() -> None:
    depth, box = _scene()
    f = read_frame(box, ["furniture"], depth, INTR, MOUNT)
    c = floor_contact(f, ContactSettings())
    empty = Reading(np.array([np.nan]), np.zeros(1, np.intp), np.zeros((1, 256), np.intp), np.array([400.0]),
                    np.array([3]), np.zeros(1, bool), np.zeros(1, bool))
    v = judge(f, c, empty, np.array([False]), VerdictSettings())
    assert v.method[0] == METHOD_NONE and v.reason[0] == "too few valid depth pixels (3 < 13)"  # 5 % of the 256 samples
    hidden = dataclasses.replace(empty, r_depth=np.array([1.8]), n_valid=np.array([200]),
                                 hidden=np.array([True]))
    v = judge(f, c, hidden, np.array([False]), VerdictSettings())
    assert v.method[0] == METHOD_NONE and "occluder" in v.reason[0]


def test_the_point_lies_at_the_read_range_on_its_pixel_ray() -> None:
    depth, box = _scene()
    f = read_frame(box, ["furniture"], depth, INTR, MOUNT)
    c = floor_contact(f, ContactSettings())
    r = read_contact(f, c, np.array([False]), False, DistanceSettings().stages)
    v = judge(f, c, r, np.array([False]), VerdictSettings())
    assert v.method[0] == METHOD_DEPTH
    p = place_points(f, c, r, v)
    assert p.distance_m[0] == pytest.approx(r.r_depth[0])
    assert p.point_base[0, 0] == pytest.approx(2.0, abs=0.02)  # the panel's face
    # composed, the stages are the estimator
    res = estimate_distances(box, ["furniture"], depth, INTR, MOUNT)
    np.testing.assert_array_equal(res.point_base, p.point_base)
