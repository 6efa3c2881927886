"""The tracking experiment's refusal when the simulator cannot script a route: a real
generated world whose floor is closed off except for one small free patch."""

from __future__ import annotations

import numpy as np
import pytest


def test_a_world_without_a_free_leg_is_refused_as_no_route() -> None:
    """Where no collision-free leg of 2 m exists, the run is refused before any frame is
    rendered, with the world named and what to try, instead of a one-waypoint "route"."""
    from app.experiments.tracking import ExperimentError, run_tracking
    from maps.sim.run import scripted_route
    from maps.sim.world import build_world

    world = build_world(3)
    assert len(scripted_route(world, 3)) >= 2  # the world as generated has a route
    grid = world.grid
    free = np.argwhere(grid.data == 0)
    r, c = free[len(free) // 2]
    half = int(round(0.75 / grid.resolution))  # a 1.5 m square: room for the robot, no 2 m leg
    data = np.full_like(grid.data, 100)
    data[r - half:r + half + 1, c - half:c + half + 1] = 0
    grid.data = data
    assert world.free_mask().any()
    with pytest.raises(ExperimentError, match=r"world 3: no robot route .*try another --seed"):
        run_tracking(10, 3, 10.0, world=world)
