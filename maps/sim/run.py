"""A robot run: the robot drives a route through the world, frames come at a fixed rate.

The live source for the UI demo. The route is a list of (x, y) waypoints (the planner's path
once the app wires it in; `scripted_route` until then). The robot moves at constant speed with
a bounded turn rate (differential drive: it turns towards the next waypoint while driving,
on the spot when the heading error is large) and people keep walking their loops, so
consecutive frames show them moving.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from pathlib import Path

import cv2
import numpy as np

from inference.camera import CameraMount, Pose2D
from maps.sim.sim import DEFAULT_MOUNT, SimFrame, Simulator
from maps.sim.world import World


def _clear(world: World, clear: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    n = int(np.linalg.norm(b - a) / 0.05) + 2
    pts = a[None] + np.linspace(0, 1, n)[:, None] * (b - a)[None]
    r, c = world.grid.world_to_cell(pts[:, 0], pts[:, 1])
    ok = world.grid.inside(r, c)
    return bool(ok.all() and clear[r, c].all())


def scripted_route(world: World, seed: int = 0, n: int = 8, clearance: float = 0.45
                   ) -> list[tuple[float, float]]:
    """Waypoints joined by straight collision-free segments (a random walk on free space,
    preferring long legs), deterministic for the seed.

    The walk starts in the largest connected free region: a start in a closet (or a room whose
    doorway is narrower than the clearance) would give a route of one waypoint.
    """
    from scipy import ndimage

    rng = np.random.default_rng([seed, 77])
    clear = world.free_mask(clearance)
    labels, count = ndimage.label(clear)
    if count > 1:
        sizes = np.bincount(labels.ravel())
        sizes[0] = 0
        clear = labels == int(np.argmax(sizes))
    rr, cc = np.nonzero(clear)
    xy = np.column_stack(world.grid.cell_to_world(rr, cc))
    cur = xy[int(rng.integers(len(xy)))]
    route = [cur]
    for _ in range(n - 1):
        best = None
        for tries in (60, 600):
            for j in rng.integers(len(xy), size=tries):
                p = xy[j]
                d = float(np.linalg.norm(p - cur))
                if d > 2.0 and (best is None or d > best[0]) and _clear(world, clear, cur, p):
                    best = (d, p)
            if best is not None:
                break
        if best is None:
            break
        cur = best[1]
        route.append(cur)
    return [(float(p[0]), float(p[1])) for p in route]


class RobotRun:
    """Iterable of SimFrames along `route` at `fps`; stops at the last waypoint or after
    `max_frames` (loop=True drives the route again and again)."""

    def __init__(self, world: World, route: Sequence[tuple[float, float]], fps: float = 10.0,
                 *, speed: float = 0.6, turn_rate: float = 1.2,
                 mount: CameraMount = DEFAULT_MOUNT, max_frames: int | None = None,
                 loop: bool = False, sim: Simulator | None = None) -> None:
        if len(route) < 2:
            raise ValueError(f"a route needs at least two waypoints, got {len(route)}")
        if fps <= 0:
            raise ValueError(f"fps must be > 0, got {fps}")
        self.world = world
        self.sim = sim or Simulator(world)
        self.route = [np.asarray(p, float) for p in route]
        self.fps = fps
        self.speed = speed
        self.turn_rate = turn_rate
        self.mount = mount
        self.max_frames = max_frames
        self.loop = loop

    def poses(self) -> Iterator[tuple[float, Pose2D]]:
        dt = 1.0 / self.fps
        p = self.route[0].copy()
        d0 = self.route[1] - p
        yaw = float(np.arctan2(d0[1], d0[0]))
        i, t, k = 1, 0.0, 0
        while self.max_frames is None or k < self.max_frames:
            yield t, Pose2D(float(p[0]), float(p[1]), yaw)
            k += 1
            goal = self.route[i]
            d = goal - p
            dist = float(np.linalg.norm(d))
            if dist < 0.05:
                i += 1
                if i >= len(self.route):
                    if not self.loop:
                        return
                    self.route = self.route[::-1]
                    i = 1
                continue
            err = (float(np.arctan2(d[1], d[0])) - yaw + np.pi) % (2 * np.pi) - np.pi
            yaw += float(np.clip(err, -self.turn_rate * dt, self.turn_rate * dt))
            if abs(err) < 0.5:  # drive while roughly facing the waypoint
                step = min(dist, self.speed * dt)
                p = p + step * np.array([np.cos(yaw), np.sin(yaw)])
                if np.linalg.norm(self.route[i] - p) > dist:  # never overshoot sideways
                    p = p - step * np.array([np.cos(yaw), np.sin(yaw)]) + step * d / dist
            t += dt

    def __iter__(self) -> Iterator[SimFrame]:
        for k, (t, pose) in enumerate(self.poses()):
            people = self.world.people(t)
            states = [w.state(t) for w in self.world.walkers]
            yield self.sim.frame(pose, self.mount, extra=people, time=t, people=states,
                                 frame_key=k)

    def write(self, out_dir: str | Path) -> int:
        """Frames as rgb_NNNNN.png / depth_NNNNN.png (uint16 mm) and one frames.jsonl line
        each (time, pose, boxes, stixels, people)."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        n = 0
        with open(out / "frames.jsonl", "w") as f:
            for k, fr in enumerate(self):
                cv2.imwrite(str(out / f"rgb_{k:05d}.png"), cv2.cvtColor(fr.rgb, cv2.COLOR_RGB2BGR))
                cv2.imwrite(str(out / f"depth_{k:05d}.png"), fr.depth)
                f.write(json.dumps({
                    "index": k, "time": round(fr.time, 4),
                    "pose": [fr.pose.x, fr.pose.y, fr.pose.yaw],
                    "mount": [fr.mount.height, fr.mount.pitch],
                    "intrinsics": fr.intrinsics.to_dict(),
                    "objects": [o.to_json() for o in fr.objects], "stixels": fr.stixels,
                    "people": fr.people}) + "\n")
                n += 1
        return n
