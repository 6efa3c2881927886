"""The learned layer choice (`score_layers`, DistanceSettings.layer_weights): background seen
through a gap in the object, which the rules take (the farthest large layer), is set aside
because it continues past the box's edges; the compiled kernel equals the plain Python one;
and the weights' fit (`fit_layer_scorer`) lowers the squared error it is fitted to; on a real
SUN RGB-D frame each box reads its own object's near part."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from inference.depth_layers import HAVE_NUMBA, LAYER_FEATURES, score_layers
from inference.distance import (
    LAYER_SCORER_WEIGHTS,
    METHOD_DEPTH,
    DistanceError,
    DistanceSettings,
    estimate_distances,
    range_factor,
    rise_factor,
)
from tests.conftest import REALDATA, needs_shared
from tests.test_geometry_scene import INTR, MOUNT, Panel, panel_box, render_depth

SUN = REALDATA / "rgbd/open3d_testdata/RGBD/other_formats"


def _gap_scene() -> tuple[np.ndarray, np.ndarray]:
    """An object 5 m away made of two panels with a 0.5 m gap (a balustrade's glass), a wide
    wall 8 m behind it seen through the gap and around it, and a low partition 1.5 m away that
    hides the object's foot (its box ends above the horizon: no floor contact to bound it)."""
    left = Panel(x=5.15, y0=0.25, y1=1.0, top=1.6)
    right = Panel(x=5.15, y0=-1.0, y1=-0.25, top=1.6)
    wall = Panel(x=8.15, y0=-6.0, y1=6.0, top=4.0)
    partition = Panel(x=1.65, y0=-4.0, y1=4.0, top=0.7)
    d = render_depth(INTR, MOUNT, [left, right, wall, partition])
    bl, br = panel_box(INTR, MOUNT, left), panel_box(INTR, MOUNT, right)
    top = min(bl[1], br[1])
    # the box outlines the object's visible pixels: down to where the partition hides it
    rng = d * range_factor(INTR, MOUNT)
    v = np.nonzero(np.abs(rng[:, int(bl[0]) + 2] - 5.0) < 0.1)[0]
    return d, np.array([bl[0], top, br[2], v.max() + 1.0])


def test_background_through_a_gap_is_set_aside_for_the_object() -> None:
    d, box = _gap_scene()
    rules = estimate_distances(box[None], ["staircase"], d, INTR, MOUNT, DistanceSettings(layer_weights=None))
    got = estimate_distances(box[None], ["staircase"], d, INTR, MOUNT)
    assert np.isnan(got.floor_range_m[0])  # above the horizon: no contact bounds the layers
    # the rules take the farthest large layer: the wall seen through the gap
    assert rules.distance_m[0] == pytest.approx(8.0, abs=0.1)
    # the scorer sees that layer continue past the box's top and sides: background
    assert got.method[0] == METHOD_DEPTH
    assert got.distance_m[0] == pytest.approx(5.0, abs=0.08)


def test_the_scorer_keeps_a_plain_box_as_the_rules_read_it() -> None:
    # one wall filling its box, floor below: one candidate, nothing to choose
    wall = Panel(x=4.15, y0=-0.8, y1=0.8, top=2.0)
    d = render_depth(INTR, MOUNT, [wall])
    box = panel_box(INTR, MOUNT, wall)
    a = estimate_distances(box[None], ["elevator"], d, INTR, MOUNT)
    b = estimate_distances(box[None], ["elevator"], d, INTR, MOUNT, DistanceSettings(layer_weights=None))
    assert a.distance_m[0] == pytest.approx(b.distance_m[0]) == pytest.approx(4.0, abs=0.05)


def test_features_are_kept_for_the_fit_and_forcing_takes_that_candidate() -> None:
    d, box = _gap_scene()
    s = DistanceSettings(keep_layer_features=True)
    r = estimate_distances(box[None], ["staircase"], d, INTR, MOUNT, s)
    assert r.layer_features is not None and r.layer_features.shape == (1, s.layer_candidates, len(LAYER_FEATURES))
    k = int(r.layer_count[0])
    assert k >= 2
    chosen = r.layer_features[0, :k, LAYER_FEATURES.index("chosen")]
    assert chosen.sum() >= 1 and np.all(r.layer_features[0, k:] == 0)
    # forcing each candidate in turn reads that layer (the wall's where the rules chose it)
    ranges = [estimate_distances(box[None], ["staircase"], d, INTR, MOUNT,
                                 DistanceSettings(force_layer=j)).distance_m[0] for j in range(k)]
    assert min(ranges) == pytest.approx(5.0, abs=0.08) and max(ranges) == pytest.approx(8.0, abs=0.1)


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba is not installed")
def test_compiled_scorer_equals_the_python_one() -> None:
    rng = np.random.default_rng(3)
    n, g = 40, 16
    base = rng.choice([1.5, 3.0, 6.0, 9.0], size=(n, 1))
    obj = (base + rng.choice([0.0, 2.0, 4.0], size=(n, g * g)) + 0.02 * rng.standard_normal((n, g * g)))
    obj[rng.random(obj.shape) < 0.2] = np.nan
    obj = obj.astype(np.float32)
    below = np.where(rng.random((n, g)) < 0.5, obj[:, :g], np.nan)
    depth = render_depth(INTR, MOUNT, [Panel(x=5.15, y0=-1.0, y1=1.0, top=1.5), Panel(x=8.15, y0=-6, y1=6, top=4)])
    x1, y1 = rng.uniform(-20, 600, n), rng.uniform(-20, 440, n)
    boxes = np.column_stack([x1, y1, x1 + rng.uniform(5, 200, n), y1 + rng.uniform(5, 200, n)])
    lo, hi = np.nanmin(obj, axis=1), np.nanmin(obj, axis=1) + 0.3
    bound = np.where(rng.random(n) < 0.5, 12.0, np.inf)
    r_floor = np.where(rng.random(n) < 0.7, rng.uniform(2, 12, n), np.nan)
    flags = rng.random((n, 5)) < 0.4
    w = np.asarray(LAYER_SCORER_WEIGHTS)
    rf, rs = range_factor(INTR, MOUNT), rise_factor(INTR, MOUNT)
    for force in (None, 1):
        a, b = (score_layers(obj, below, depth, rf, rs, MOUNT.height, boxes, lo, hi, bound, r_floor, flags, w, g,
                             0.15, 0.05, 0.03, 0.01, want_features=True, force=force, backend=be)
                for be in ("numba", "python"))
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)
    assert np.isfinite(a[0]).any()  # some rows switch layer
    ring = a[3][..., [LAYER_FEATURES.index(k) for k in ("rs_top", "rs_left", "rs_right")]]
    assert (ring > 0).any() and np.all((ring >= 0) & (ring <= 1))


def test_the_background_continues_past_the_box_and_the_object_does_not() -> None:
    d, box = _gap_scene()
    r = estimate_distances(box[None], ["staircase"], d, INTR, MOUNT, DistanceSettings(keep_layer_features=True))
    k = int(r.layer_count[0])
    f = r.layer_features[0, :k]
    med = np.exp(f[:, LAYER_FEATURES.index("logmed")])
    obj, wall = int(np.argmin(np.abs(med - 5.0))), int(np.argmin(np.abs(med - 8.0)))
    assert f[wall, LAYER_FEATURES.index("rs_max")] > 0.5  # the wall is there all round the box
    assert f[obj, LAYER_FEATURES.index("clean")] == 1.0  # the object's panels end at its edges


def test_layer_weights_need_one_per_feature() -> None:
    with pytest.raises(DistanceError, match="layer_weights"):
        DistanceSettings(layer_weights=(1.0, 2.0))
    with pytest.raises(DistanceError, match="layer_candidates"):
        DistanceSettings(layer_candidates=0)


def test_scorer_data_from_sim_frames_fit_deterministically(store) -> None:
    """Every box the scorer chooses for has the rules' layer among two or more candidates,
    with a cost per candidate; the fit on them reproduces, and never does worse than the
    rules on its own data (it starts from their choice)."""
    from app.experiments.distance_fit import fit_layer_scorer, scorer_cost, scorer_training_data
    from maps.sim.dataset import generate_dataset

    generate_dataset(store, 8, seed=4)
    feats, valid, costs = data = scorer_training_data(store)
    assert len(feats) > 0 and feats.shape[1:] == (DistanceSettings().layer_candidates, len(LAYER_FEATURES))
    assert valid[:, :2].all() and np.all(costs[valid] >= 0)
    # each box's candidates include the rules' own layer
    assert (feats[..., LAYER_FEATURES.index("chosen")] > 0).any(axis=1).all()
    w = fit_layer_scorer([data])
    assert np.array_equal(w, fit_layer_scorer([data]))  # deterministic: the weights reproduce
    fitted, rules = scorer_cost(w, data)
    assert fitted <= rules + 1e-9


def test_the_fit_learns_to_leave_a_costly_rules_choice() -> None:
    """Where the rules' layer costs much and another candidate with a telling feature costs
    nothing (and, in other boxes, the rules are right), the fitted weights take the other
    candidate exactly where that feature is set: the fit follows the costs, not the start."""
    from app.experiments.distance_fit import fit_layer_scorer, scorer_cost

    n, k, f = 40, 3, len(LAYER_FEATURES)
    chosen, tell = LAYER_FEATURES.index("chosen"), LAYER_FEATURES.index("share")
    rng = np.random.default_rng(0)
    feats = rng.normal(0, 0.1, (n, k, f))
    feats[..., chosen] = 0.0
    feats[:, 0, chosen] = 1.0  # the rules chose candidate 0 everywhere
    costs = np.ones((n, k)) * 4.0
    bad = np.arange(n) % 2 == 0  # in half the boxes the rules are wrong and candidate 2 is right
    feats[bad, 2, tell] = 3.0
    costs[bad, 0], costs[bad, 2] = 9.0, 0.0
    costs[~bad, 0] = 0.0
    valid = np.ones((n, k), bool)
    w = fit_layer_scorer([(feats, valid, costs)])
    fitted, rules = scorer_cost(w, (feats, valid, costs))
    assert rules == 9.0 * bad.sum() and fitted == 0.0
    pick = (feats @ w).argmax(axis=1)
    assert np.array_equal(pick, np.where(bad, 2, 0))


def test_distance_fit_command_prints_the_fit_of_its_stores(tmp_path, capsys) -> None:
    """`hazardnav experiment distance-fit STORE` prints the weights `fit_layer_scorer` gives on
    that store's frames, ready to paste, and per store what they and the rules cost."""
    import json

    from app.cli.main import main
    from app.experiments.distance_fit import fit_layer_scorer, scorer_cost, scorer_training_data
    from labeling.store import Store
    from maps.sim.dataset import generate_dataset

    path = tmp_path / "fit.db"
    s = Store.open(path)
    try:
        generate_dataset(s, 6, seed=5)
        data = scorer_training_data(s)
    finally:
        s.close()
    assert main(["experiment", "distance-fit", str(path)]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    got = json.loads(out[-1])
    want = fit_layer_scorer([data])
    assert got["weights"] == [round(float(x), 4) for x in want]
    assert out[-2] == "LAYER_SCORER_WEIGHTS: tuple[float, ...] = (" + ", ".join(f"{x:.4f}" for x in want) + ")"
    ours, rules = scorer_cost(want, data)
    assert got["stores"] == [{"store": str(path), "boxes": len(data[0]), "rules_sq_m2": rules, "scorer_sq_m2": ours}]
    assert main(["experiment", "distance-fit", str(tmp_path / "none.db")]) != 0  # a missing store is refused


def test_a_job_can_run_the_rules_alone() -> None:
    """`layer_scorer: false` in a distance job's params (`hazardnav distance --no-layer-scorer`)
    turns the scorer off; left out it is on; anything but a boolean is refused by name."""
    from app.jobs.context import JobFailed
    from app.jobs.kinds.perception import distance_settings_from

    assert distance_settings_from({}).layer_weights == LAYER_SCORER_WEIGHTS
    assert distance_settings_from({"layer_scorer": True}).layer_weights == LAYER_SCORER_WEIGHTS
    assert distance_settings_from({"layer_scorer": False}).layer_weights is None
    with pytest.raises(JobFailed, match="layer_scorer: 'no'"):
        distance_settings_from({"layer_scorer": "no"})


@needs_shared
def test_real_sun_rgbd_corridor_reads_each_object_at_its_own_near_part(tmp_path) -> None:
    """A real SUN RGB-D frame (an office corridor, registered depth): two filing cabinets,
    one 2.8 m away and one 5.3 m down the corridor seen past it, and a partition beside the
    camera. The two cabinets' boxes hold three candidate layers each (cabinet, floor-level
    corridor, the far wall), so the scorer chooses; each box reads within 0.1 m of the 5th
    percentile horizontal range of a patch of its own pixels (the object's near part), with
    the mount fitted from the frame. The frame's own intrinsics are not shipped: 520 px, the
    Kinect v1 focal length, is used for both the reading and its check."""
    import shutil

    from inference.camera import Intrinsics, backproject
    from inference.floor_fit import fit_floor
    from labeling.formats import read_dataset

    for f in SUN.glob("SUN_*"):
        shutil.copy(f, tmp_path / f.name)
    rec = read_dataset("rgbd", tmp_path).images[0]  # decodes SUN's bit-rotated millimetres
    mm = np.asarray(Image.open(io.BytesIO(rec.depth_data or rec.depth_file.read_bytes())), np.float32)
    z = np.where(mm > 0, mm / rec.depth_scale, np.nan)
    intr = Intrinsics(520.0, 520.0, 319.5, 239.5, 640, 480)
    mount = fit_floor(z, intr).mount
    assert 1.0 < mount.height < 1.3 and abs(np.degrees(mount.pitch)) < 10
    boxes = np.array([[368, 86, 506, 412], [330, 140, 372, 312], [505, 0, 640, 480]], float)
    res = estimate_distances(boxes, ["furniture"] * 3, z, intr, mount, DistanceSettings(keep_layer_features=True))
    assert res.layer_count[0] >= 2 and res.layer_count[1] >= 2  # the scorer chose
    own_patch = {0: (100, 400, 440, 500), 1: (150, 280, 335, 365), 2: (20, 460, 520, 600)}  # v0, v1, u0, u1
    for j, (v0, v1, u0, u1) in own_patch.items():
        vv, uu = np.mgrid[v0:v1, u0:u1]
        ok = np.isfinite(z[vv, uu])
        pb = mount.optical_to_base(backproject(intr, uu[ok].astype(float), vv[ok].astype(float), z[vv, uu][ok]))
        own = float(np.percentile(np.hypot(pb[:, 0], pb[:, 1]), 5))
        assert res.method[j] == METHOD_DEPTH, res.reason[j]
        assert res.distance_m[j] == pytest.approx(own, abs=0.1), (j, res.distance_m[j], own)
