"""`hazardnav experiment detector`: one command generates data, trains both arms on the same
budget (here in parallel processes), evaluates per occlusion level and prints the table."""

from __future__ import annotations

import json

from app.cli.main import main


def test_experiment_detector_parallel_arms_write_one_table(tmp_path, capsys):
    db, out = tmp_path / "ref.db", tmp_path / "ref.json"
    rc = main(["--db", str(db), "experiment", "detector", "--images", "12", "--budget-minutes",
               "0.05", "--epochs", "1", "--eval-limit", "3", "--parallel", "--threads", "1",
               "--out", str(out)])
    assert rc == 0
    table = capsys.readouterr().out
    assert "reference experiment: efficientnet_lite0 (ImageNet) 416px" in table
    assert table.count("\nbaseline") == 1 and table.count("\ncontext") == 1
    rows = json.loads(out.read_text())
    assert set(rows) == {"baseline", "context"}
    for arm in rows.values():
        m = arm["metrics"]
        assert arm["iterations"] >= 1
        assert 0.0 <= m["map50"] <= 1.0 and m["num_gt"] > 0
        assert set(m["by_occlusion"]) <= {"low", "medium", "high", "unknown"}
    logs = sorted(p.name for p in (tmp_path / "ref_media" / "experiment").glob("*.log"))
    assert logs == ["baseline.log", "context.log"]
