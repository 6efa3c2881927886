"""The simulated live source: a `maps.sim` world driven frame by frame by the pipeline's planner.

`SimDrive` is the Live map's demo robot. Each `step()` renders the camera at the robot's pose
(the simulator also gives the ground truth: boxes, depth, stixels), runs the frame through the
`app.pipeline` stages (detect, distance, stixels, track, hazards, plan, zones) and moves the
robot by the planner's command; on arrival (or when no path is found for a while) it picks a
new far goal so the demo keeps driving. No viser here: the page only draws what it yields.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from app.live.view import class_colours

if TYPE_CHECKING:
    from app.pipeline import Frame, FrameResult


class SimDrive:
    """The demo's robot: a maps.sim world, driven frame by frame by the pipeline's planner."""

    def __init__(self, seed: int = 0, fps: float = 10.0, detect_stage: Any = None,
                 camera: bool = True, stixel_stage: Any = None) -> None:
        from app.pipeline import (
            Distances,
            FramePipeline,
            Hazards,
            Plan,
            Stixels,
            Track,
            TruthDetections,
            Zones,
        )
        from maps.navigate import Navigator, NavOptions
        from maps.sim.world import build_world

        self.world = build_world(seed)
        self.sim = None
        if camera:
            from maps.sim.sim import Simulator

            self.sim = Simulator(self.world)
        self.k = 0
        self.grid = self.world.grid
        self.fps = fps
        self.dt = 1.0 / fps
        self.rng = np.random.default_rng(seed)
        free = self.world.free_mask(0.35)
        self._free_cells = np.argwhere(free)
        sx, sy = self._random_free()
        self.pose = (sx, sy, 0.0)
        self.goal = self._far_goal()
        self.t = 0.0
        self._no_path = 0
        self.nav = Navigator(self.grid, self.goal, NavOptions(dt=self.dt))
        self.static_hazards = [self._hazard_dict(o) for o in self.world.hazards]
        self.colours = class_colours()
        self.pipeline = FramePipeline([
            ("detect", detect_stage or TruthDetections()),
            ("distance", Distances()),
            ("stixels", stixel_stage or Stixels()),
            ("track", Track()),
            ("hazards", Hazards()),
            ("plan", Plan(self.nav, lambda: self.goal)),
            ("zones", Zones()),
        ])

    def _random_free(self) -> tuple[float, float]:
        """A free cell well clear of every hazard's keep-out disc (so A* can end there)."""
        hz = [(float(o.pose[0]), float(o.pose[1]), 0.5 * max(o.extents[0], o.extents[1]))
              for o in self.world.hazards]
        for _ in range(200):
            r, c = self._free_cells[self.rng.integers(len(self._free_cells))]
            x, y = self.grid.cell_to_world(np.array([r]), np.array([c]))
            x, y = float(x[0]), float(y[0])
            if all(np.hypot(x - hx, y - hy) > hr + 1.2 for hx, hy, hr in hz):
                return x, y
        return x, y

    def _far_goal(self) -> tuple[float, float]:
        best, best_d = None, -1.0
        for _ in range(20):
            g = self._random_free()
            d = np.hypot(g[0] - self.pose[0], g[1] - self.pose[1])
            if d > best_d:
                best, best_d = g, d
        return best  # type: ignore[return-value]

    @staticmethod
    def _hazard_dict(o: Any) -> dict:
        ln, wd = o.extents[0], o.extents[1]
        return {"class_name": o.cls, "x": float(o.pose[0]), "y": float(o.pose[1]),
                "radius": float(0.5 * min(ln, wd)), "box": None, "id": o.id}

    def set_goal(self, x: float, y: float) -> None:
        self.goal = (float(x), float(y))

    def frame(self) -> Frame:
        """Sense: the simulator renders the camera at the robot's pose (when it has one)."""
        from app.pipeline import Frame

        people_objs = self.world.people(self.t)
        people = [{"class_name": "person", "x": float(p.pose[0]), "y": float(p.pose[1]),
                   "radius": 0.25, "box": None, "id": p.id} for p in people_objs]
        truth = [dict(h) for h in self.static_hazards] + people
        if self.sim is None:
            return Frame(t=self.t, pose=self.pose, truth=truth)
        from inference.camera import Pose2D

        sf = self.sim.frame(Pose2D(*self.pose), extra=people_objs, time=self.t,
                            people=[w.state(self.t) for w in self.world.walkers],
                            frame_key=self.k)
        self.k += 1
        by_id = {t["id"]: t for t in truth if "id" in t}
        for lab in sf.objects:
            t = by_id.get(lab.id)
            if t is not None:
                t["box"] = [float(v) for v in lab.box]
        return Frame(t=self.t, pose=self.pose, rgb=sf.rgb, depth=sf.depth,
                     intrinsics=sf.intrinsics, mount=sf.mount, truth=truth, stixels=sf.stixels)

    def step(self) -> FrameResult:
        """One frame: sense, run the pipeline, move the robot by its command."""
        from maps.dwa import RobotState, step

        res = self.pipeline(self.frame())
        if self.t == 0.0 and len(res.path) >= 2:  # start facing along the first plan
            d = res.path[min(8, len(res.path) - 1)] - res.path[0]
            self.pose = (self.pose[0], self.pose[1], float(np.arctan2(d[1], d[0])))
            res = self.pipeline(self.frame())
        v, w = res.command
        s = step(RobotState(*self.pose), v, w, self.dt)
        self.pose = (s.x, s.y, s.yaw)
        self.t += self.dt
        self._no_path = 0 if self.nav.path is not None else self._no_path + 1
        arrived = np.hypot(self.pose[0] - self.goal[0], self.pose[1] - self.goal[1]) < 0.3
        if arrived or self._no_path > 5:
            self.goal = self._far_goal()  # arrived (or unreachable): keep the demo going
            self._no_path = 0
        return res
