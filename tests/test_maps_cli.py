"""`hazardnav map info|compare|plan` on maps written in tmp_path, through the real CLI entry."""

from __future__ import annotations

import json

import numpy as np

from app.cli.main import main
from maps.grid import OccupancyGrid
from maps.mapserver import save_map


def _maps(tmp_path):
    d = np.full((80, 100), -1, np.int8)
    d[3:-3, 3:-3] = 0
    d[3, 3:-3] = d[-4, 3:-3] = d[3:-3, 3] = d[3:-3, -4] = 100  # walls inside the image: a shift loses none
    d[:60, 50] = 100
    g = OccupancyGrid(d, 0.05, (-1.0, -1.0, 0.0))
    shifted = np.full_like(d, -1)
    shifted[:, 2:] = d[:, :-2]
    return save_map(g, tmp_path / "gt.yaml"), save_map(g.with_data(shifted), tmp_path / "slam.yaml")


def test_info(tmp_path, capsys):
    gt, _ = _maps(tmp_path)
    assert main(["map", "info", str(gt)]) == 0
    out = capsys.readouterr().out
    assert "100 x 80" in out and "0.05" in out and "trinary" in out


def test_compare_prints_table_json_and_writes_diff(tmp_path, capsys):
    gt, slam = _maps(tmp_path)
    diff = tmp_path / "d.png"
    assert main(["map", "compare", str(gt), str(slam), "--diff", str(diff), "--json"]) == 0
    out = capsys.readouterr().out
    figures = json.loads(out.strip().splitlines()[-1])
    assert 0 < figures["rmse_gt_to_other_m"] <= 0.1 + 1e-9 and diff.is_file()
    assert main(["map", "compare", str(gt), str(slam), "--rigid", "--json"]) == 0
    rigid = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rigid["rmse_gt_to_other_m"] < 0.01 and abs(rigid["transform"][0] + 0.1) < 0.02


def test_plan_astar_and_rrt(tmp_path, capsys):
    gt, _ = _maps(tmp_path)
    for planner in ("astar", "rrt"):
        assert main(["map", "plan", str(gt), "--start", "0,0", "--goal", "2.5,0", "--planner", planner]) == 0
        out = capsys.readouterr().out
        pts = np.array([[float(v) for v in line.split(",")] for line in out.splitlines() if "," in line
                        and line[0] in "-0123456789"])
        assert np.allclose(pts[0], (0, 0)) and np.allclose(pts[-1], (2.5, 0))
        assert pts[:, 1].max() > 2.0 - 1.0  # over the wall's end at y = 2.0 - 1.0 (origin -1)


def test_missing_image_is_one_line_error(tmp_path, capsys):
    gt, _ = _maps(tmp_path)
    gt.with_suffix(".pgm").unlink()
    assert main(["map", "info", str(gt)]) == 1
    err = capsys.readouterr().err
    assert "gt.pgm" in err and "Traceback" not in err


def test_every_map_command_has_help(capsys):
    for cmd in ("info", "compare", "plan", "drive"):
        assert main(["map", cmd, "--help"]) == 0
        out = capsys.readouterr().out
        assert "Usage:" in out and len(out.splitlines()) > 3
