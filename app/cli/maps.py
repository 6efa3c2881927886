"""`hazardnav map ...`: inspect ROS maps, compare a SLAM map with ground truth, plan a path.

Thin commands: each loads files, calls one maps/ function and prints a table; library errors
(MapError, PlanningError) become one line in main.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import click
import numpy as np


def _point(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError as e:
        raise click.BadParameter(f"expected x,y in metres, got {text!r}") from e
    return x, y


def _table(rows: list[tuple[str, str]]) -> str:
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def register(cli: click.Group) -> None:
    @cli.group("map")
    def map_group() -> None:
        """ROS map_server maps: info, SLAM comparison, path planning."""

    @map_group.command("info")
    @click.argument("yaml_path", type=click.Path(dir_okay=False, path_type=Path))
    def info(yaml_path: Path) -> None:
        """Size, resolution, origin, thresholds and cell counts of a map."""
        from maps.mapserver import load_map

        g = load_map(yaml_path)
        x0, y0, x1, y1 = g.world_bounds()
        counts = {int(k): int(v) for k, v in zip(*np.unique(g.data, return_counts=True), strict=True)}
        rows = [
            ("image", str(g.meta.image)),
            ("size (cells)", f"{g.width} x {g.height}"),
            ("resolution (m/cell)", f"{g.resolution:g}"),
            ("origin (x, y, yaw)", ", ".join(f"{v:g}" for v in g.origin)),
            ("extent (m)", f"x {x0:.2f}..{x1:.2f}, y {y0:.2f}..{y1:.2f}"),
            ("mode / negate", f"{g.meta.mode} / {int(g.meta.negate)}"),
            ("thresholds (free, occupied)", f"{g.meta.free_thresh:g}, {g.meta.occupied_thresh:g}"),
            ("free / occupied / unknown", f"{int((g.free_mask()).sum())} / {int(g.occupied_mask().sum())} / "
                                          f"{counts.get(-1, 0)}"),
            ("distinct values", str(len(counts))),
        ]
        click.echo(_table(rows))

    @map_group.command("compare")
    @click.argument("gt_yaml", type=click.Path(dir_okay=False, path_type=Path))
    @click.argument("slam_yaml", type=click.Path(dir_okay=False, path_type=Path))
    @click.option("--rigid", is_flag=True, help="Fit a rigid transform (shift + small rotation) first.")
    @click.option("--max-shift", default=0.5, show_default=True, help="Rigid search range in metres.")
    @click.option("--diff", "diff_png", type=click.Path(dir_okay=False, path_type=Path), default=None,
                  help="Write the difference image (PNG) here.")
    @click.option("--json", "as_json", is_flag=True, help="Print the figures as one JSON object too.")
    def compare(gt_yaml: Path, slam_yaml: Path, rigid: bool, max_shift: float, diff_png: Path | None,
                as_json: bool) -> None:
        """RMSE (m) and IoU of SLAM_YAML against the ground truth GT_YAML."""
        from maps.compare import CompareOptions, compare_maps, write_difference_png
        from maps.mapserver import load_map

        gt, other = load_map(gt_yaml), load_map(slam_yaml)
        c = compare_maps(gt, other, CompareOptions(rigid=rigid, max_shift=max_shift))
        dx, dy, dyaw = c.transform
        rows = [
            ("ground truth", f"{gt_yaml} ({gt.width}x{gt.height} @ {gt.resolution:g} m)"),
            ("other", f"{slam_yaml} ({other.width}x{other.height} @ {other.resolution:g} m)"),
            ("rigid transform", f"dx {dx:+.3f} m, dy {dy:+.3f} m, yaw {np.degrees(dyaw):+.2f} deg"),
            ("RMSE gt -> other (m)", f"{c.rmse_gt_to_other:.4f}"),
            ("RMSE other -> gt (m)", f"{c.rmse_other_to_gt:.4f}"),
            ("RMSE symmetric (m)", f"{c.rmse:.4f}"),
            ("occupied IoU", f"{c.occupied_iou:.4f}"),
            ("free IoU", f"{c.free_iou:.4f}"),
            ("occupied cells gt / other", f"{c.gt_occupied} / {c.other_occupied}"),
        ]
        if diff_png is not None:
            rows.append(("difference image", str(write_difference_png(diff_png, gt, c.aligned))))
        click.echo(_table(rows))
        if as_json:
            click.echo(json.dumps(c.as_dict()))

    @map_group.command("plan")
    @click.argument("yaml_path", type=click.Path(dir_okay=False, path_type=Path))
    @click.option("--start", required=True, help="x,y in metres (map frame).")
    @click.option("--goal", required=True, help="x,y in metres (map frame).")
    @click.option("--planner", type=click.Choice(["astar", "rrt"]), default="astar", show_default=True,
                  help="A* on the inflated grid, or RRT-Connect.")
    @click.option("--robot-radius", default=0.2, show_default=True, help="Metres (A* inflation).")
    @click.option("--safety-radius", default=0.2, show_default=True, help="Metres (RRT-Connect).")
    @click.option("--area", default=8.0, show_default=True, help="RRT sampling square side in metres.")
    @click.option("--seed", default=0, show_default=True,
                  help="RRT sampling seed (same seed, same path).")
    @click.option("--unknown-free", is_flag=True, help="Plan through unknown cells.")
    def plan(yaml_path: Path, start: str, goal: str, planner: str, robot_radius: float, safety_radius: float,
             area: float, seed: int, unknown_free: bool) -> None:
        """Plan START -> GOAL on a map; prints length, cost, time and the waypoints."""
        from maps.astar import AStarOptions, AStarPlanner
        from maps.costmap import InflationOptions, inflate
        from maps.mapserver import load_map
        from maps.rrt import RRTConnectPlanner, RRTOptions

        g = load_map(yaml_path)
        s, e = _point(start), _point(goal)
        t0 = time.perf_counter()
        if planner == "astar":
            costs = inflate(g, InflationOptions(robot_radius=robot_radius,
                                                inflation_radius=max(0.55, robot_radius)))
            p = AStarPlanner(g, costs, AStarOptions(unknown_is_obstacle=not unknown_free)).plan(s, e)
        else:
            p = RRTConnectPlanner(g, RRTOptions(safety_radius=safety_radius, area_size=area, seed=seed),
                                  unknown_is_obstacle=not unknown_free).plan(s, e)
        dt = time.perf_counter() - t0
        if p is None:
            (sr, sc), (gr, gc) = ((int(v) for v in g.world_to_cell(*q)) for q in (s, e))
            raise click.ClickException(
                f"no path from ({s[0]:.2f}, {s[1]:.2f}) m (cell row {sr}, col {sc}) to ({e[0]:.2f}, {e[1]:.2f}) m "
                f"(cell row {gr}, col {gc}) on {yaml_path} ({planner}"
                + (", unknown cells are obstacles: --unknown-free plans through them" if not unknown_free else "")
                + ")")
        keep = np.unique(np.r_[np.arange(0, len(p.points), max(1, len(p.points) // 20)), len(p.points) - 1])
        pts = p.points[keep]  # at most ~20 waypoints, always both ends
        click.echo(_table([("planner", planner), ("length (m)", f"{p.length:.3f}"), ("cost", f"{p.cost:.3f}"),
                           ("time (ms)", f"{dt * 1000:.1f}"), ("points", str(len(p.points)))]))
        for x, y in pts:
            click.echo(f"{x:.3f},{y:.3f}")

    @map_group.command("drive")
    @click.option("--world-seed", default=0, show_default=True, help="maps.sim world to drive through.")
    @click.option("--start", default=None, help="x,y in metres (default: beside a walking person's route).")
    @click.option("--goal", default=None, help="x,y in metres (default: across that route).")
    @click.option("--max-time", default=60.0, show_default=True, help="Seconds of simulated time.")
    @click.option("--out", "out_json", type=click.Path(dir_okay=False, path_type=Path), default=None,
                  help="Write the full record (frames, zone history, coloured paths) as JSON.")
    def drive(world_seed: int, start: str | None, goal: str | None, max_time: float, out_json: Path | None) -> None:
        """Simulated drive start -> goal through a procedural world with hazards and people."""
        from maps.costmap import InflationOptions
        from maps.navigate import NavOptions, navigate, sim_crossing, sim_hazards
        from maps.sim.world import ROBOT_RADIUS, build_world

        world = build_world(world_seed)
        opts = NavOptions(robot_radius=ROBOT_RADIUS, max_time=max_time,
                          inflation=InflationOptions(robot_radius=ROBOT_RADIUS, inflation_radius=ROBOT_RADIUS + 0.4))
        if start is None or goal is None:
            ends = sim_crossing(world, opts)
            if ends is None:
                raise click.ClickException(f"world {world_seed} has no free crossing of a walking route: "
                                           "give --start and --goal")
            s_xy, g_xy = (float(ends[0][0]), float(ends[0][1])), (float(ends[1][0]), float(ends[1][1]))
        else:
            s_xy, g_xy = _point(start), _point(goal)
        r = navigate(world.grid, (s_xy[0], s_xy[1], 0.0), g_xy, lambda t: sim_hazards(world, t), opts)
        s = r.summary()
        click.echo(_table([
            ("world seed", str(world_seed)),
            ("start -> goal", f"({s_xy[0]:.2f}, {s_xy[1]:.2f}) -> ({g_xy[0]:.2f}, {g_xy[1]:.2f})"),
            ("reached / collided", f"{s['reached']} / {s['collided']}"),
            ("time (s)", f"{s['time_s']:.1f}"),
            ("replans", str(s["replans"])),
            ("zones", " > ".join(s["zone_changes"])),
            ("min clearance hazard / wall (m)", f"{s['min_hazard_clearance_m']:.2f} / {s['min_obstacle_clearance_m']:.2f}"),
            ("failure", s["failure"] or "-"),
        ]))
        if out_json is not None:
            out_json.parent.mkdir(parents=True, exist_ok=True)
            out_json.write_text(json.dumps(r.to_json()))
            click.echo(f"record written to {out_json}")
        if not s["reached"]:
            raise click.ClickException(f"goal not reached: {s['failure']}")
