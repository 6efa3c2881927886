"""Planning benchmark: `hazardnav bench planning [--full]`.

1. A* (ours, numba kernel) vs pyastar2d (C++) on the same 1000 x 1000 inflated map and the same
   weights, in pyastar2d's cost model (diagonal step = 1 x weight, corner cutting) so both must
   return the same optimal cost; ratio = our median time / pyastar2d's. Also our time in the
   geometric octile model (diagonal sqrt 2), for reference.
2. RRT-Connect (ours, with shortcut smoothing) vs OMPL's RRTConnect + simplifySolution on the same
   maps, start/goal pairs, safety radius (0.2 m), 8 x 8 m area and validity rule; success rate,
   mean path length, mean time; ratio = our mean time / OMPL's.
"""

from __future__ import annotations

import gc
import math
import statistics
import time

import numpy as np

from maps.astar import HAVE_NUMBA, astar_grid
from maps.clearance import ClearanceField
from maps.costmap import InflationOptions, inflate, to_weights
from maps.grid import OccupancyGrid
from maps.rrt import RRTConnectPlanner, RRTOptions

SAFETY = 0.2
AREA = 8.0


def _astar_map(n: int = 1000, seed: int = 1) -> tuple[OccupancyGrid, np.ndarray]:
    rng = np.random.default_rng(seed)
    d = np.zeros((n, n), np.int8)
    for _ in range(int(0.3 * n)):
        r, c = rng.integers(0, n, 2)
        h, w = rng.integers(5, 60, 2)
        d[r : r + h, c : c + w] = 100
    d[:40, :40] = 0
    d[-40:, -40:] = 0
    g = OccupancyGrid(d, 0.05)
    costs = inflate(g, InflationOptions(robot_radius=0.2, inflation_radius=0.8, cost_scaling_factor=3.0))
    return g, to_weights(costs).astype(np.float32)


def bench_astar(repeats: int) -> dict:
    import pyastar2d

    _, w = _astar_map()
    start, goal = (5, 5), (w.shape[0] - 6, w.shape[1] - 6)
    t0 = time.perf_counter()
    astar_grid(w, start, goal, diagonal_cost=1.0, corner_cutting=True)  # compile / load the cache
    warmup = time.perf_counter() - t0
    ours, theirs, ours_oct = [], [], []
    for _ in range(repeats):
        t = time.perf_counter()
        ref = pyastar2d.astar_path(w, start, goal, allow_diagonal=True)
        theirs.append(time.perf_counter() - t)
        t = time.perf_counter()
        got = astar_grid(w, start, goal, diagonal_cost=1.0, corner_cutting=True)
        ours.append(time.perf_counter() - t)
        t = time.perf_counter()
        astar_grid(w, start, goal, diagonal_cost=math.sqrt(2.0))
        ours_oct.append(time.perf_counter() - t)
    ref_cost = float(w[ref[1:, 0], ref[1:, 1]].astype(np.float64).sum())
    return {
        "astar_map": f"{w.shape[0]}x{w.shape[1]}",
        "astar_backend": "numba" if HAVE_NUMBA else "python",
        "astar_ours_s": statistics.median(ours),
        "astar_pyastar2d_s": statistics.median(theirs),
        # runs are interleaved pairs: the median of per-pair ratios is robust to a shared, busy CPU
        "astar_ratio": statistics.median(a / b for a, b in zip(ours, theirs, strict=True)),
        "astar_ratio_best": min(ours) / min(theirs),
        "astar_ours_octile_s": statistics.median(ours_oct),
        "astar_first_call_s": warmup,
        "astar_cost_ours": got[1],
        "astar_cost_pyastar2d": ref_cost,
        "astar_same_cost": bool(abs(got[1] - ref_cost) <= 1e-4 * ref_cost),
    }


def bench_hazard_layer(frames: int) -> dict:
    """Per-frame cost of restamping 20 moving hazards on the 1000 x 1000 static costs."""
    from maps.hazard_layer import HazardLayer

    g, _ = _astar_map()
    layer = HazardLayer(g, base_costs=inflate(g))
    rng = np.random.default_rng(0)
    pos = rng.uniform(1.0, 49.0, (20, 2))
    classes = ["person", "staircase", "glass_door", "furniture"] * 5
    t = time.perf_counter()
    for _ in range(frames):
        pos += rng.normal(0, 0.05, pos.shape)
        layer.update([(c, x, y, 0.2) for c, (x, y) in zip(classes, pos, strict=True)])
    return {"hazard_layer_ms_per_frame": 1000 * (time.perf_counter() - t) / frames}


def _rrt_maps() -> list[tuple[str, OccupancyGrid, list[tuple[tuple[float, float], tuple[float, float]]]]]:
    zig = np.zeros((160, 160), np.int8)
    zig[0, :] = zig[-1, :] = zig[:, 0] = zig[:, -1] = 100
    zig[:120, 50] = 100
    zig[40:, 110] = 100
    maps = [("zigzag 8x8 m", OccupancyGrid(zig, 0.05), [((3.0, 1.0), (7.0, 4.5)), ((2.0, 4.0), (4.5, 7.5))])]
    rng = np.random.default_rng(5)
    clutter = np.zeros((160, 160), np.int8)
    for _ in range(30):
        r, c = rng.integers(10, 150, 2)
        clutter[r : r + rng.integers(4, 16), c : c + rng.integers(4, 16)] = 100
    for x, y in ((2.0, 2.0), (5.5, 5.5), (2.0, 6.0), (5.5, 2.5)):  # keep the ends free
        r, c = int(y / 0.05), int(x / 0.05)
        clutter[r - 8 : r + 9, c - 8 : c + 9] = 0
    maps.append(("clutter 8x8 m", OccupancyGrid(clutter, 0.05), [((2.0, 2.0), (5.5, 5.5)), ((2.0, 6.0), (5.5, 2.5))]))
    try:
        from inference.environment import realdata_dir
        from maps.mapserver import load_map

        realdata = realdata_dir()
        if realdata is None:
            return maps
        tb3 = load_map(realdata / "maps/turtlebot3/tb3_world_ros2_nav2/map.yaml")
        maps.append(("turtlebot3 world (real)", tb3, [((-2.0, -0.5), (1.5, 0.5)), ((-1.8, 0.0), (1.8, 0.0))]))
    except Exception:  # noqa: BLE001 - the shared data is optional
        pass
    return maps


class _ScalarCheck:
    """The same validity rule as ClearanceField, one state at a time, for OMPL's callback."""

    def __init__(self, field: ClearanceField, safety: float) -> None:
        g = field.grid
        self.ok = field.obstacle_distance - field.robot_radius >= safety
        self.ox, self.oy, yaw = g.origin
        self.c, self.s, self.res, self.h, self.w = math.cos(yaw), math.sin(yaw), g.resolution, g.height, g.width
        self.hz = [(h.x, h.y, field.keep_out(h) + field.robot_radius + safety) for h in field.hazards]

    def __call__(self, x: float, y: float) -> bool:
        dx, dy = x - self.ox, y - self.oy
        c = math.floor((self.c * dx + self.s * dy) / self.res)
        r = math.floor((-self.s * dx + self.c * dy) / self.res)
        if r < 0 or r >= self.h or c < 0 or c >= self.w or not self.ok[r, c]:
            return False
        return all((x - hx) ** 2 + (y - hy) ** 2 >= rr * rr for hx, hy, rr in self.hz)


def _ompl_plan(planner: RRTConnectPlanner, start, goal, time_limit: float):
    from ompl import base as ob
    from ompl import geometric as og

    x0, y0, x1, y1 = planner.area(np.asarray(start, float))
    space = ob.RealVectorStateSpace(2)
    b = ob.RealVectorBounds(2)
    b.setLow(0, x0)
    b.setLow(1, y0)
    b.setHigh(0, x1)
    b.setHigh(1, y1)
    space.setBounds(b)
    ss = og.SimpleSetup(space)
    check = _ScalarCheck(planner.field, planner.options.safety_radius)
    ss.setStateValidityChecker(lambda s: check(s[0], s[1]))
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(planner.check_step / space.getMaximumExtent())
    st, gl = space.allocState(), space.allocState()
    st[0], st[1], gl[0], gl[1] = start[0], start[1], goal[0], goal[1]
    ss.setStartAndGoalStates(st, gl)
    rrt = og.RRTConnect(si)
    rrt.setRange(planner.options.step)
    ss.setPlanner(rrt)
    t = time.perf_counter()
    solved = ss.solve(time_limit)
    ok = bool(solved) and str(solved) == "Exact solution"
    if ok:
        ss.simplifySolution()
    dt = time.perf_counter() - t
    if not ok:
        return None, dt
    p = ss.getSolutionPath()
    pts = np.array([[p.getState(i)[0], p.getState(i)[1]] for i in range(p.getStateCount())])
    return pts, dt


def _length(pts: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


def bench_rrt(seeds: int) -> dict:
    from ompl import util as ou

    ou.setLogLevel(ou.LOG_NONE)
    ou.RNG.setSeed(12345)
    rows = []
    totals = {"ours": [], "ompl": []}
    warm = _rrt_maps()[0]  # load the compiled segment check before timing
    RRTConnectPlanner(warm[1], RRTOptions(safety_radius=SAFETY, area_size=AREA)).plan(*warm[2][0])
    for name, grid, pairs in _rrt_maps():
        stats = {"ours": {"ok": 0, "len": [], "t": [], "invalid": 0}, "ompl": {"ok": 0, "len": [], "t": [], "invalid": 0}}
        hazards = []
        for start, goal in pairs:
            for seed in range(seeds):
                planner = RRTConnectPlanner(grid, RRTOptions(seed=seed, safety_radius=SAFETY, area_size=AREA),
                                            hazards=hazards)
                t = time.perf_counter()
                path = planner.plan(start, goal)
                dt = time.perf_counter() - t
                _record(stats["ours"], None if path is None else path.points, dt, planner)
                pts, dt = _ompl_plan(planner, start, goal, time_limit=2.0)
                _record(stats["ompl"], pts, dt, planner)
        n = len(pairs) * seeds
        row = {"map": name, "runs": n}
        for k in ("ours", "ompl"):
            s = stats[k]
            row[f"{k}_success"] = s["ok"] / n
            row[f"{k}_len_m"] = float(np.mean(s["len"])) if s["len"] else float("nan")
            row[f"{k}_time_ms"] = 1000 * float(np.mean(s["t"]))
            row[f"{k}_invalid"] = s["invalid"]
            totals[k].extend(s["t"])
        rows.append(row)
    gc.collect()  # drop OMPL objects before shutdown (nanobind reports leftovers as leaks)
    ours_t, ompl_t = float(np.mean(totals["ours"])), float(np.mean(totals["ompl"]))
    return {"rrt_rows": rows, "rrt_ours_mean_ms": 1000 * ours_t, "rrt_ompl_mean_ms": 1000 * ompl_t,
            "rrt_ratio": ours_t / ompl_t}


def _record(s: dict, pts: np.ndarray | None, dt: float, planner: RRTConnectPlanner) -> None:
    s["t"].append(dt)
    if pts is None:
        return
    s["ok"] += 1
    s["len"].append(_length(pts))
    # judge both planners' final paths by the same rule, sampled finely
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        if not planner.field.segment_clear(a, b, SAFETY - planner.grid.resolution, planner.check_step / 2):
            s["invalid"] += 1
            break


def run(full: bool = False) -> dict:
    out = bench_astar(repeats=9 if full else 5)
    print("A* on a 1000 x 1000 inflated map, same weights (pyastar2d cost model)")
    print(f"  backend            {out['astar_backend']}")
    print(f"  ours (median)      {out['astar_ours_s'] * 1000:8.1f} ms   first call {out['astar_first_call_s'] * 1000:.0f} ms")
    print(f"  pyastar2d (median) {out['astar_pyastar2d_s'] * 1000:8.1f} ms")
    print(f"  ratio ours/pyastar2d  {out['astar_ratio']:.2f} (median of paired runs; best-of {out['astar_ratio_best']:.2f})")
    print(f"  same cost          {out['astar_same_cost']} ({out['astar_cost_ours']:.3f} vs {out['astar_cost_pyastar2d']:.3f})")
    print(f"  ours, octile sqrt2 {out['astar_ours_octile_s'] * 1000:8.1f} ms")
    out.update(bench_hazard_layer(frames=50))
    print(f"  hazard layer: 20 hazards restamped on 1000x1000 costs {out['hazard_layer_ms_per_frame']:.2f} ms/frame")
    try:
        import ompl  # noqa: F401 - the RRT baseline
    except ImportError:
        print("\nRRT-Connect: OMPL (pip ompl 2.x) not installed: no baseline, comparison skipped")
        out["ratio"] = out["astar_ratio"]
        out["baseline"] = "pyastar2d (A*)"
        return out
    rrt = bench_rrt(seeds=20 if full else 6)
    print("\nRRT-Connect, safety radius 0.2 m, 8 x 8 m area: ours (+shortcuts) vs OMPL RRTConnect (+simplify)")
    hdr = f"  {'map':<26}{'runs':>5}  {'succ ours/ompl':>15}  {'length m ours/ompl':>19}  {'time ms ours/ompl':>18}  invalid"
    print(hdr)
    for r in rrt["rrt_rows"]:
        print(f"  {r['map']:<26}{r['runs']:>5}  {r['ours_success']:>7.2f}/{r['ompl_success']:<7.2f}  "
              f"{r['ours_len_m']:>9.2f}/{r['ompl_len_m']:<9.2f}  {r['ours_time_ms']:>8.1f}/{r['ompl_time_ms']:<9.1f}  "
              f"{r['ours_invalid']}/{r['ompl_invalid']}")
    print(f"  ratio ours/OMPL mean time {rrt['rrt_ratio']:.2f}")
    out.update(rrt)
    out["ratio"] = out["astar_ratio"]
    out["baseline"] = "pyastar2d (A*), OMPL RRTConnect (rrt_ratio)"
    return out
