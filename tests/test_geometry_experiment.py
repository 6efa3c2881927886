"""`hazardnav experiment distance` on a few simulated frames: the frames are re-rendered
exactly for the ground truth, the geometry agrees with it for unoccluded objects, and the
report (per class, occlusion, method, range; worst cases) is produced."""

from __future__ import annotations

import json

import numpy as np


def test_experiment_distance_on_sim_frames(store, capsys) -> None:
    from app.cli.main import main
    from maps.sim.dataset import generate_dataset

    generate_dataset(store, 4, seed=3)
    path = store.path
    store.close()
    assert main(["--db", str(path), "experiment", "distance"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    per = res["per_class"]
    assert res["not_reproducible"] == 0  # every stored frame re-rendered to the same labels
    assert sum(v["n"] for k, v in per.items() if not k.startswith("occlusion")) == res["boxes"] > 0
    # the typical unoccluded object is measured to within centimetres of its nearest visible
    # point (seven boxes here, one of them beyond the depth reach and read on the floor plane)
    low = per.get("occlusion low")
    assert low and low["n"] >= 5 and low["median_abs_err_m"] is not None
    assert low["median_abs_err_m"] < 0.2
    assert np.isfinite(res["median_abs_err_m"]) and np.isfinite(res["position_mse_m2"])
    assert res["position_mse_without_worst5pct_m2"] <= res["position_mse_m2"]
    assert sum(v["n"] for v in res["per_method"].values()) == res["boxes"]
    assert res["worst"] and res["worst"][0]["sq_m2"] >= res["worst"][-1]["sq_m2"]


def test_ground_truth_is_thenearest_visible_point(store) -> None:
    """The re-rendered frame's nearest pixel of an object, back-projected, lies on the object
    (within its footprint, seen from above) and no pixel of the object is nearer."""
    from app.experiments.distance_truth import nearest_visible_point, rerender_frame
    from app.experiments.tracking import footprint_distance
    from app.jobs.kinds.perception import pose_for
    from inference.distance import range_factor
    from maps.sim.dataset import generate_dataset
    from maps.sim.world import build_world

    generate_dataset(store, 2, seed=5)
    checked = 0
    for iid in store.images.ids(source="synthetic"):
        img = store.images.get(iid)
        meta = img["meta"]
        frame = rerender_frame(meta, {})
        assert frame is not None
        world = build_world(int(meta["world_seed"]))
        rf = range_factor(frame.intrinsics, frame.mount)
        pose = pose_for(img)
        for o in meta["objects"]:
            try:
                so = world.object(int(o["id"]))
            except KeyError:
                continue
            if so.has_glass or not so.footprints:
                continue
            xy, r = nearest_visible_point(frame, int(o["id"]), so.footprints, pose, rf)
            mask = frame.surface_ids == o["id"]
            assert r == float((frame.depth_m * rf)[mask].min())
            assert footprint_distance(xy, so.footprints) < 0.05
            checked += 1
    assert checked > 0


def test_experiment_tracking_on_a_short_run(capsys) -> None:
    """`hazardnav experiment tracking` on 40 frames of world 3 (its route meets the walkers):
    people are seen and tracked, static hazards mostly keep one track, and a confirmed
    person track sits within a metre of the walker's true centre."""
    from app.cli.main import main

    assert main(["experiment", "tracking", "--frames", "40"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["frames"] == 40 and out["people_seen"] >= 2 and out["person_detections"] > 20
    assert out["person_id_switches"] <= out["people_seen"]
    assert out["static_tracks_per_object"] is not None and out["static_tracks_per_object"] <= 1.5
    assert out["person_position_err_median_m"] < 1.0
    assert out["static_footprint_dist_median_m"] < 0.2


def test_experiment_tracking_refuses_bad_settings_by_name(capsys) -> None:
    """A rate or length that cannot make a run is one readable line naming the option (it
    used to be reported as "no robot run in this world")."""
    from app.cli.main import main

    assert main(["experiment", "tracking", "--frames", "40", "--fps", "0"]) == 1
    err = capsys.readouterr().err
    assert "--fps must be > 0" in err and "Traceback" not in err and "route" not in err
    assert main(["experiment", "tracking", "--frames", "0"]) == 1
    assert "--frames must be >= 1" in capsys.readouterr().err



def test_oracle_is_read_from_the_rerender(store) -> None:
    """The perfect-layer-choice oracle reads the depth it is given at the re-rendered object's
    own pixels: on the renderer's exact depth the truth's own pixel gives the truth (error 0),
    on the stored noisy depth its error is the simulated sensor's (sigma = k z^2), and the
    dense and grid readers' errors come from that same depth (not from a table)."""
    from app.experiments.distance import (
        MIN_VISIBLE_PX,
        object_truth,
        oracle_errors,
        rerender_frame,
    )
    from app.jobs.kinds.perception import camera_mount_for, pose_for
    from inference.depth import to_metres
    from inference.distance import DistanceSettings, range_factor
    from maps.sim.dataset import generate_dataset
    from maps.sim.render import RenderOptions
    from maps.sim.world import build_world

    generate_dataset(store, 6, seed=5)
    k = RenderOptions().depth_noise_k
    ratios, exact_grid, noisy_grid = [], [], []
    for iid in store.images.ids(source="synthetic"):
        img = store.images.get(iid)
        meta = img["meta"]
        frame = rerender_frame(meta, {})
        world = build_world(int(meta["world_seed"]))
        pose, rf = pose_for(img), range_factor(frame.intrinsics, camera_mount_for(img))
        exact = np.where(frame.depth_m > 0, frame.depth_m, np.nan).astype(np.float32)
        noisy = to_metres(store.images.load_depth(iid), scale=float(img["depth_scale"] or 1000.0))
        for o in meta["objects"]:
            if o.get("visible_px", 0) < MIN_VISIBLE_PX:
                continue
            gt = object_truth(frame, world, int(o["id"]), pose, rf)
            if gt is None:
                continue
            box = np.array(o["box"], float) + [0, 0, 1, 1]
            a = oracle_errors(frame, int(o["id"]), box, exact, gt, pose, rf, DistanceSettings())
            b = oracle_errors(frame, int(o["id"]), box, noisy, gt, pose, rf, DistanceSettings())
            if a["true_pixel"] is not None:
                assert a["true_pixel"] < 1e-8
            if b["true_pixel"] is not None and gt[1] > 1.0:
                ratios.append(b["true_pixel"] / (k * gt[1] ** 2) ** 2)
            if a["object_grid"] is not None and b["object_grid"] is not None:
                exact_grid.append(a["object_grid"])
                noisy_grid.append(b["object_grid"])
                assert b["object_reader"] is not None  # the dense re-read follows the grid's
    assert len(ratios) >= 10, len(ratios)
    # squared noise over its variance: mean 1 for the renderer's model (range ~ optical depth
    # times a factor near 1 here; mm rounding is negligible)
    assert 0.3 < float(np.mean(ratios)) < 3.0
    # the grid reader on noisy depth is worse than on exact depth (it reads what it is given)
    assert len(noisy_grid) >= 8 and np.mean(noisy_grid) > np.mean(exact_grid)


def test_experiment_distance_held_out_compares_box_and_mask_rows(tmp_path, capsys) -> None:
    """`experiment distance --held-out --seeds 3 --images 3`: the seed's store beside --db,
    then one JSON line with box, mask_predicted (null without --model, with the reason) and
    mask_true, by occlusion and by class."""
    from app.cli.main import main

    db = tmp_path / "h.db"
    assert main(["--db", str(db), "experiment", "distance", "--held-out", "--seeds", "3", "--images", "3"]) == 0
    assert (tmp_path / "h-seed3.db").exists()
    out = capsys.readouterr().out.strip().splitlines()
    res = json.loads(out[-1])
    assert res["seeds"] == [3] and res["boxes"] > 0
    for v in ("box", "mask_true"):
        assert res[v]["n"] == res["boxes"] and res[v]["mse_m2"] is not None
        assert 0 <= res[v]["within_0_1_share"] <= 1
    assert res["mask_predicted"] is None and "--model" in res["mask_predicted_reason"]
    assert res["by_occlusion"] and res["by_class"] and "3" in res["per_seed"]
    assert any(line.startswith("occlusion ") for line in out)
