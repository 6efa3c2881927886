"""`hazardnav experiment distance` on a few simulated frames: the geometry agrees with the
simulator's ground truth for unoccluded objects, and the report is produced."""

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
    assert sum(v["n"] for k, v in per.items() if not k.startswith("occlusion")) > 0
    # the typical unoccluded object is measured to within a few decimetres
    low = per.get("occlusion low")
    if low and low["median_abs_err_m"] is not None:
        assert low["median_abs_err_m"] < 0.5
    assert np.isfinite(res["median_abs_err_m"])
