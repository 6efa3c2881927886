"""The robot run: frames at a fixed rate along a route, people moving between frames."""

from __future__ import annotations

import json

import numpy as np
import pytest

from maps.sim.run import RobotRun, scripted_route
from maps.sim.world import build_world


@pytest.fixture(scope="module")
def world():
    return build_world(8)


def test_run_follows_route_at_fixed_rate_with_people_moving(world):
    route = scripted_route(world, 1)
    assert len(route) >= 3
    frames = list(RobotRun(world, route, fps=10, max_frames=6))
    assert len(frames) == 6
    assert np.allclose([f.time for f in frames], np.arange(6) * 0.1)
    free = world.free_mask(0.3)
    for f in frames:
        r, c = world.grid.world_to_cell(f.pose.x, f.pose.y)
        assert free[r, c]
        assert f.rgb.shape == (480, 640, 3) and len(f.stixels) == 32
    a, b = frames[0].people, frames[-1].people
    assert len(a) == len(world.walkers) > 0
    moved = [np.hypot(p["x"] - q["x"], p["y"] - q["y"]) for p, q in zip(a, b, strict=True)]
    assert all(0.3 < d < 1.0 for d in moved)  # 0.5 s at 0.7-1.5 m/s (turning shortens it)
    steps = [np.hypot(f2.pose.x - f1.pose.x, f2.pose.y - f1.pose.y)
             for f1, f2 in zip(frames, frames[1:], strict=False)]
    assert max(steps) <= 0.06 + 1e-9


def test_run_reaches_the_end_and_writes(world, tmp_path):
    route = [(p[0], p[1]) for p in scripted_route(world, 2)[:2]]
    rr = RobotRun(world, route, fps=5, speed=2.0)
    poses = [p for _, p in rr.poses()]
    assert np.hypot(poses[-1].x - route[-1][0], poses[-1].y - route[-1][1]) < 0.06
    n = RobotRun(world, route, fps=5, max_frames=2).write(tmp_path)
    assert n == 2
    lines = [json.loads(x) for x in (tmp_path / "frames.jsonl").read_text().splitlines()]
    assert lines[1]["time"] == pytest.approx(0.2)
    assert (tmp_path / "depth_00001.png").is_file()


def test_bad_route_is_refused(world):
    with pytest.raises(ValueError, match="two waypoints"):
        RobotRun(world, [(1.0, 1.0)])


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_scripted_route_has_long_collision_free_legs_for_every_world(seed):
    """Seed 2 once started in a closet and gave a one-waypoint route (unusable for a run)."""
    w = build_world(seed)
    route = np.asarray(scripted_route(w, seed))
    assert len(route) >= 4
    legs = np.linalg.norm(np.diff(route, axis=0), axis=1)
    assert (legs > 2.0).all()
    free = w.free_mask(0.40)  # 0.45 asked, less one grid cell for the 5 cm segment sampling
    for a, b in zip(route, route[1:], strict=False):
        pts = a + np.linspace(0, 1, 400)[:, None] * (b - a)
        r, c = w.grid.world_to_cell(pts[:, 0], pts[:, 1])
        assert free[r, c].all()
