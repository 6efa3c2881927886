"""`map plan` errors say where in world metres (and the cell), not only (row, col) ([realdata] 9),
on a generated map and on the real TurtleBot3 world map."""

from __future__ import annotations

import numpy as np
import pytest

from app.cli.main import main
from maps.grid import OccupancyGrid
from maps.mapserver import save_map
from tests.conftest import REALDATA, needs_shared


def _room(tmp_path):
    d = np.zeros((40, 60), np.int8)
    d[:, 30] = 100  # a wall from bottom to top: no way across
    d[0, :] = d[-1, :] = d[:, 0] = d[:, -1] = 100
    return save_map(OccupancyGrid(d, 0.1, (-2.0, -1.0, 0.0)), tmp_path / "room.yaml")


@pytest.mark.parametrize("planner", ["astar", "rrt"])
def test_plan_errors_name_world_metres_and_the_cell(tmp_path, capsys, planner) -> None:
    room = _room(tmp_path)
    assert main(["map", "plan", str(room), "--start", "1.05,0.5", "--goal", "0,0", "--planner", planner]) == 1
    err = capsys.readouterr().err
    name = "A*" if planner == "astar" else "RRT-Connect"
    assert f"{name}: start (1.05, 0.50) m (cell row 15, col 30)" in err  # on the wall
    assert main(["map", "plan", str(room), "--start", "0,0", "--goal", "9,0.5", "--planner", planner]) == 1
    err = capsys.readouterr().err
    assert f"{name}: goal (9.00, 0.50) m (cell row 15, col 110) is outside the map, which spans " \
           "x -2.00 to 4.00 m, y -1.00 to 3.00 m" in err


def test_no_path_names_both_ends_in_metres(tmp_path, capsys) -> None:
    room = _room(tmp_path)
    assert main(["map", "plan", str(room), "--start", "-1,0.5", "--goal", "2,0.5"]) == 1
    err = capsys.readouterr().err
    assert "no path from (-1.00, 0.50) m (cell row 15, col 10) to (2.00, 0.50) m (cell row 15, col 40)" in err


@needs_shared
def test_real_turtlebot3_map_start_in_a_pillar(capsys) -> None:
    tb3 = REALDATA / "maps/turtlebot3/tb3_world_ros2_nav2/map.yaml"
    assert main(["map", "plan", str(tb3), "--start", "30,0", "--goal", "0,0"]) == 1
    err = capsys.readouterr().err
    assert "A*: start (30.00, 0.00) m (cell row 200, col 800) is outside the map, which spans x -10.00 to 9.20 m" in err
