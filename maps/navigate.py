"""A simulated drive from a start to a goal among moving hazards: the whole navigation stack in one
loop, so it can be tested and replayed without a robot.

Every frame: hazards -> hazard layer over the inflated static costs -> zone of the robot (with
hysteresis) -> replanning rule (Macias-Garcia et al.) or a zone change asks for a new A* path -> DWA follows
it; in the red zone forward motion stops and the robot turns away from the hazard, then backs off
along its new heading until it leaves red (Jia et al.). The record keeps poses, zones, every path
with its coloured segments, and why each replan happened.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy import ndimage

from maps.astar import AStarOptions, AStarPlanner
from maps.clearance import ClearanceField
from maps.costmap import INSCRIBED, InflationOptions, inflate
from maps.dwa import DWAController, DWAOptions, RobotState, step, wrap_angle
from maps.errors import GoalInCollision, PlanningError, StartInCollision
from maps.grid import OccupancyGrid
from maps.hazard_layer import Hazard, HazardLayer, as_hazards
from maps.obstacle_layer import ObstacleMemory
from maps.path import Path
from maps.replan import ReplanOptions, ReplanRule
from maps.zones import (
    GREEN,
    RED,
    YELLOW,
    ZONE_NAMES,
    ColouredPath,
    ZoneSettings,
    ZoneTracker,
    colour_path,
    point_clearance,
)

HazardSource = Callable[[float], Iterable[Any]] | Iterable[Any]


@dataclass(frozen=True)
class NavOptions:
    """robot_radius (m), dt (s) control period, max_time (s) before giving up, goal_tolerance (m),
    yellow_margin (m): extra keep-out when replanning because the robot entered the yellow zone,
    red_turn_tolerance (rad): how well it must face away before it backs off in red,
    red_speed (m/s): its speed while leaving red. obstacle_decay_s (s): how long a camera-seen
    obstacle point (stixels) stays in the costmap without being seen again
    (maps.obstacle_layer). Sub-options as their modules document."""

    robot_radius: float = 0.2
    dt: float = 0.1
    max_time: float = 90.0
    goal_tolerance: float = 0.2
    yellow_margin: float = 0.4
    red_turn_tolerance: float = 0.5
    red_speed: float = 0.2
    obstacle_decay_s: float = 3.0
    danger_radius_by_class: Mapping[str, float] | None = None
    inflation: InflationOptions = field(default_factory=lambda: InflationOptions(robot_radius=0.2, inflation_radius=0.6))
    astar: AStarOptions = field(default_factory=AStarOptions)
    dwa: DWAOptions = field(default_factory=DWAOptions)
    replan: ReplanOptions = field(default_factory=lambda: ReplanOptions(safety_margin=0.0))
    zones: ZoneSettings = field(default_factory=ZoneSettings)


@dataclass(frozen=True)
class NavFrame:
    t: float
    x: float
    y: float
    yaw: float
    v: float
    w: float
    zone: int  # GREEN / YELLOW / RED (robot state, with hysteresis)
    hazard_clearance: float  # m, footprint edge to nearest hazard edge
    obstacle_clearance: float  # m, footprint edge to nearest obstacle cell edge
    replan: str  # reason a new path was made this frame, "" if kept


@dataclass
class NavResult:
    reached: bool
    collided: bool
    frames: list[NavFrame]
    paths: list[tuple[float, Path, ColouredPath]]  # (time, path, its coloured segments at that time)
    failure: str = ""

    @property
    def positions(self) -> np.ndarray:
        return np.array([[f.x, f.y] for f in self.frames]).reshape(-1, 2)

    @property
    def zones(self) -> np.ndarray:
        return np.array([f.zone for f in self.frames], np.int8)

    @property
    def zone_history(self) -> list[tuple[float, str]]:
        """(time, zone name) at every zone change, starting with the first frame."""
        out: list[tuple[float, str]] = []
        for f in self.frames:
            if not out or out[-1][1] != ZONE_NAMES[f.zone]:
                out.append((f.t, ZONE_NAMES[f.zone]))
        return out

    @property
    def replans(self) -> list[tuple[float, str]]:
        return [(f.t, f.replan) for f in self.frames if f.replan]

    def to_json(self) -> dict[str, Any]:
        """The whole record (for the UI's replay and for files): frames, zone history, and every
        path with its coloured segments ((N, 2, 3) points, (N, 3) RGB in [0, 1])."""
        return {
            "summary": self.summary(),
            "zone_history": [{"t": t, "zone": z} for t, z in self.zone_history],
            "frames": [
                {"t": f.t, "x": f.x, "y": f.y, "yaw": f.yaw, "v": f.v, "w": f.w, "zone": ZONE_NAMES[f.zone],
                 "hazard_clearance": f.hazard_clearance if np.isfinite(f.hazard_clearance) else None,
                 "obstacle_clearance": f.obstacle_clearance, "replan": f.replan}
                for f in self.frames
            ],
            "paths": [
                {"t": t, "points": p.points.tolist(), "cost": p.cost,
                 "segments": cp.segments.tolist(), "colours": cp.colours.tolist(),
                 "zones": [ZONE_NAMES[z] for z in cp.zones]}
                for t, p, cp in self.paths
            ],
        }

    def summary(self) -> dict[str, Any]:
        return {
            "reached": self.reached,
            "collided": self.collided,
            "time_s": self.frames[-1].t if self.frames else 0.0,
            "replans": len(self.replans),
            "zone_changes": [z for _, z in self.zone_history],
            "min_hazard_clearance_m": min((f.hazard_clearance for f in self.frames), default=float("inf")),
            "min_obstacle_clearance_m": min((f.obstacle_clearance for f in self.frames), default=float("inf")),
            "failure": self.failure,
        }


def _hazards_at(source: HazardSource, t: float) -> list[Hazard]:
    return as_hazards(source(t) if callable(source) else source)


def _nearest_free_cell(costs: np.ndarray, r: int, c: int) -> tuple[int, int] | None:
    blocked = costs >= INSCRIBED
    if blocked.all():
        return None
    _, (ri, ci) = ndimage.distance_transform_edt(blocked, return_indices=True)
    return int(ri[r, c]), int(ci[r, c])


class Navigator:
    """The loop's state between frames (so a UI can drive it frame by frame, too)."""

    def __init__(self, grid: OccupancyGrid, goal: tuple[float, float], options: NavOptions | None = None) -> None:
        self.grid = grid
        self.goal = (float(goal[0]), float(goal[1]))
        self.o = o = options or NavOptions()
        # inflation measures centre-to-centre; the footprint must clear the obstacle cell's EDGE
        # (as the clearance field measures it): grow the inscribed radius by half a cell
        inscribed = max(o.inflation.robot_radius, o.robot_radius) + grid.resolution / 2
        self.inflation = replace(o.inflation, robot_radius=inscribed,
                                 inflation_radius=max(o.inflation.inflation_radius, inscribed))
        self.static_costs = inflate(grid, self.inflation)
        self.layer = HazardLayer(grid, o.danger_radius_by_class, base_costs=self.static_costs, robot_radius=o.robot_radius)
        self.field = ClearanceField(grid, robot_radius=o.robot_radius, keep_out=self.layer.keep_out_radius,
                                    unknown_is_obstacle=o.astar.unknown_is_obstacle)
        self.physical = ClearanceField(grid, robot_radius=o.robot_radius, unknown_is_obstacle=False)
        self.planner = AStarPlanner(grid, self.static_costs, o.astar)
        # camera-seen floor obstacles (stixels): inflated by the robot radius, decaying
        self.obstacles = ObstacleMemory(grid, robot_radius=o.robot_radius, decay_s=o.obstacle_decay_s)
        self.dwa = DWAController(self._soft_clearance, o.dwa, hard_clearance=self.physical.obstacle_clearance)
        self.rule = ReplanRule(o.replan)
        self._planned_around: set[tuple[int, int]] = set()
        self.tracker = ZoneTracker(o.zones)
        self.path: Path | None = None
        self.hazards: list[Hazard] = []
        self.last_error = ""

    def _plan(self, start: tuple[float, float], extra_margin: float) -> Path | None:
        costs = self.obstacles.stamp(self.layer.update(self.hazards, extra_margin=extra_margin))
        self._planned_around = set(self.obstacles.seen)
        self.planner.set_costs(costs)
        try:
            return self.planner.plan(start, self.goal)
        except StartInCollision:
            r, c = self.grid.world_to_cell(*start)
            if not self.grid.inside(r, c):
                return None
            cell = _nearest_free_cell(costs, int(r), int(c))
            if cell is None:
                return None
            x, y = self.grid.cell_to_world(*cell)
            try:
                p = self.planner.plan((float(x), float(y)), self.goal)
            except GoalInCollision as e:
                self.last_error = str(e)
                return None
            if p is None:
                return None
            return Path(points=np.vstack([start, p.points]), cost=p.cost, cells=None)
        except GoalInCollision as e:
            if extra_margin > 0:
                return self._plan(start, 0.0)
            self.last_error = str(e)
            return None

    def _soft_clearance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """DWA's clearance: walls, hazard discs and seen obstacles."""
        return np.minimum(self.field(x, y), self.obstacles.clearance(x, y))

    def clearance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """What the replanning rule and DWA keep clear of: hazard discs and seen obstacles."""
        return np.minimum(self.field.hazard_clearance(x, y), self.obstacles.clearance(x, y))

    def frame(self, t: float, state: RobotState, hazards: Iterable[Any], goal: tuple[float, float] | None = None,
              obstacles: np.ndarray | None = None) -> tuple[float, float, NavFrame]:
        """One control period: returns the command (v, w) and the frame record. `hazards`: this
        frame's hazards as Hazard, (class, x, y[, radius]) tuples or track objects; `obstacles`:
        this frame's camera-seen floor-obstacle points ((K, 2) or (K, 3) map metres, e.g. the
        stixels'), remembered for `obstacle_decay_s`."""
        o = self.o
        hazards = as_hazards(hazards)
        self.obstacles.observe(t, obstacles)
        if goal is not None:
            self.goal = (float(goal[0]), float(goal[1]))
        self.hazards = hazards
        self.field.set_hazards(hazards)
        here = np.array([state.x, state.y])
        hz_clear = float(point_clearance(here, hazards, o.robot_radius)[0])
        obs_clear = float(self.physical.obstacle_clearance(here[:1], here[1:])[0])
        before = self.tracker.zone
        zone = self.tracker.update(hz_clear)
        reason = ""
        # the static map does not change during a drive: only hazards and seen obstacles can
        # enter the path, and an obstacle the path went around can expire (the way is open again)
        decision = self.rule.check(self.path, self.goal, self.clearance, from_point=(state.x, state.y))
        if decision.replan:
            reason = decision.reason
        elif self.path is not None and not self._planned_around <= set(self.obstacles.seen):
            reason = "obstacle cleared"
        elif zone == YELLOW and before == GREEN:
            reason = "yellow zone"
        elif zone == GREEN and before == RED:
            reason = "left red zone"
        if reason:
            extra = o.yellow_margin if zone >= YELLOW else 0.0
            new = self._plan((state.x, state.y), extra)
            if new is not None or self.path is None or decision.reason == "goal moved":
                self.path = new
        if zone == RED:
            v, w = self._leave_red(state, hazards)
        elif self.path is None:
            v, w = 0.0, 0.0
        else:
            cmd = self.dwa.control(state, self.path.points)
            v, w = cmd.v, cmd.w
        rec = NavFrame(t, state.x, state.y, state.yaw, v, w, zone, hz_clear, obs_clear, reason)
        return v, w, rec

    def _leave_red(self, state: RobotState, hazards: list[Hazard]) -> tuple[float, float]:
        """Stop forward motion towards the hazard; turn to face away from it, then move off."""
        o = self.o
        if not hazards:
            return 0.0, 0.0
        pts = np.array([[h.x, h.y] for h in hazards])
        near = pts[int(np.argmin(np.hypot(*(pts - [state.x, state.y]).T)))]
        away = np.arctan2(state.y - near[1], state.x - near[0])
        err = float(wrap_angle(away - state.yaw))
        w = float(np.clip(2.0 * err, -o.dwa.max_yaw_rate, o.dwa.max_yaw_rate))
        if abs(err) > o.red_turn_tolerance:
            return 0.0, w
        nxt = step(state, o.red_speed, w, o.dt)
        ok = float(self.physical.obstacle_clearance(np.array([nxt.x]), np.array([nxt.y]))[0]) > 0.0
        return (o.red_speed if ok else 0.0), w


def navigate(
    grid: OccupancyGrid,
    start: tuple[float, float, float],
    goal: tuple[float, float] | Callable[[float], tuple[float, float]],
    hazards: HazardSource = (),
    options: NavOptions | None = None,
) -> NavResult:
    """Drive start (x, y, yaw) -> goal; `hazards` is a list or a function of time (s) giving this
    frame's hazards ((class, x, y[, radius]) tuples, Hazard or track objects); `goal` may move too."""
    o = options or NavOptions()
    goal_fn = goal if callable(goal) else (lambda _t: goal)
    nav = Navigator(grid, goal_fn(0.0), o)
    state = RobotState(float(start[0]), float(start[1]), float(start[2]))
    frames: list[NavFrame] = []
    paths: list[tuple[float, Path, ColouredPath]] = []
    collided, reached, failure = False, False, ""
    n = int(round(o.max_time / o.dt))
    for k in range(n + 1):
        t = k * o.dt
        hz = _hazards_at(hazards, t)
        g = goal_fn(t)
        if np.hypot(state.x - g[0], state.y - g[1]) <= o.goal_tolerance:
            reached = True
            frames.append(NavFrame(t, state.x, state.y, state.yaw, 0.0, 0.0, nav.tracker.update(
                float(point_clearance(np.array([state.x, state.y]), hz, o.robot_radius)[0])),
                float(point_clearance(np.array([state.x, state.y]), hz, o.robot_radius)[0]),
                float(nav.physical.obstacle_clearance(np.array([state.x]), np.array([state.y]))[0]), ""))
            break
        try:
            v, w, rec = nav.frame(t, state, hz, g)
        except PlanningError as e:
            failure = str(e)
            break
        frames.append(rec)
        if rec.replan and nav.path is not None:
            paths.append((t, nav.path, colour_path(nav.path.points, hz, o.zones)))
        if rec.obstacle_clearance < 0 or rec.hazard_clearance < 0:
            collided = True
        state = step(state, v, w, o.dt)
    else:
        failure = failure or f"goal not reached in {o.max_time} s" + (f" ({nav.last_error})" if nav.last_error else "")
    return NavResult(reached=reached, collided=collided, frames=frames, paths=paths, failure=failure)


def sim_hazards(world: Any, t: float, person_radius: float = 0.25) -> list[Hazard]:
    """The hazards of a maps.sim World at time t: its walking people (moving discs) and its
    hazard objects (discs of half their smaller floor extent: their footprints are already
    occupied in world.grid, the disc carries the class's danger margin around them)."""
    out = [Hazard("person", s["x"], s["y"], person_radius) for s in (w.state(t) for w in world.walkers)]
    for o in world.hazards:
        out.append(Hazard(o.cls, float(o.pose[0]), float(o.pose[1]), 0.5 * float(min(o.extents[0], o.extents[1]))))
    return out


def sim_crossing(world: Any, options: NavOptions | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """A start and goal 1.5-3 m either side of the first of a sim world's walking routes (by
    walker id) whose two ends are free of walls, hazard margins and people at t = 0: a drive
    that must cross where a person walks. None if the world has no such place."""
    o = options or NavOptions()
    nav = Navigator(world.grid, (0.0, 0.0), o)
    hazards = sim_hazards(world, 0.0)
    costs = nav.layer.update(hazards)
    for walker in sorted(world.walkers, key=lambda w: w.id):
        p0, p1 = np.asarray(walker.waypoints[0], float), np.asarray(walker.waypoints[1], float)
        d = (p1 - p0) / max(float(np.linalg.norm(p1 - p0)), 1e-9)
        n, mid = np.array([-d[1], d[0]]), (p0 + p1) / 2
        for off in (1.5, 2.0, 2.5, 3.0):
            ends = [mid - off * n, mid + off * n]
            cells = [world.grid.world_to_cell(*e) for e in ends]
            if all(world.grid.inside(*c) and costs[c] < INSCRIBED for c in cells) and \
                    (point_clearance(np.array(ends), hazards, o.robot_radius) > 0.2).all():
                return ends[0], ends[1]
    return None
