"""The camera mount of a real robot: measure it from a depth frame (`hazardnav mount`), and
the `--camera-height / --camera-pitch / --camera-forward` options every command that reads a
real camera takes (bag import, bag replay, live, serve --bag). The simulator knows its mount;
for a real robot the default (0.6 m, level) is only a guess, and the floor-plane distances
and map positions are only as right as the mount."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

MOUNT_HELP = ("Camera mount of the real robot (default 0.6 m up, level, at the base origin); "
              "`hazardnav mount DEPTH --intrinsics FILE` measures height and pitch from a depth frame.")


def camera_mount_options(f: Callable) -> Callable:
    """--camera-height (m), --camera-pitch (degrees down) and --camera-forward (m)."""
    f = click.option("--camera-forward", type=float, default=None,
                     help="Camera ahead of the base origin, metres (default 0).")(f)
    f = click.option("--camera-pitch", type=float, default=None,
                     help="Camera pitch in degrees, positive looking down (default 0).")(f)
    return click.option("--camera-height", type=float, default=None,
                        help="Camera height above the floor, metres. " + MOUNT_HELP)(f)


def mount_from_options(camera_height: float | None, camera_pitch: float | None,
                       camera_forward: float | None) -> Any:
    """The CameraMount the options give, or None when none was given (the source's default)."""
    from inference.camera import CameraMount

    if camera_height is None and camera_pitch is None and camera_forward is None:
        return None
    d = CameraMount()
    if camera_height is not None and not 0.0 < camera_height < 10.0:
        raise click.BadParameter(f"{camera_height} is not a height in metres above the floor (0-10)",
                                 param_hint="--camera-height")
    if camera_pitch is not None and not -90.0 < camera_pitch < 90.0:
        raise click.BadParameter(f"{camera_pitch} is not a pitch in degrees (-90 to 90)", param_hint="--camera-pitch")
    return CameraMount(height=d.height if camera_height is None else float(camera_height),
                       pitch=d.pitch if camera_pitch is None else math.radians(camera_pitch),
                       forward=d.forward if camera_forward is None else float(camera_forward))


def mount_meta(mount: Any) -> dict | None:
    """A mount as stored in an image's meta (`camera_mount`, radians), which the distance job reads."""
    if mount is None:
        return None
    return mount.to_dict()


def register(cli: click.Group) -> None:
    @cli.command("mount")
    @click.argument("depth", type=click.Path(exists=True, dir_okay=False, path_type=Path))
    @click.option("--intrinsics", type=click.Path(exists=True, dir_okay=False, path_type=Path), required=True,
                  help="Camera intrinsics JSON (RealSense, Open3D or hazardnav form) of the depth image.")
    @click.option("--depth-scale", type=float, default=1000.0, show_default=True,
                  help="Depth units per metre of a 16-bit PNG (TUM RGB-D: 5000).")
    @click.option("--seed", type=int, default=0, show_default=True, help="RANSAC seed (the fit is deterministic).")
    @click.option("--json", "as_json", is_flag=True, help="Only the JSON line.")
    def mount(depth: Path, intrinsics: Path, depth_scale: float, seed: int, as_json: bool) -> None:
        """Camera height and pitch from a depth frame (16-bit PNG) that sees the floor.

        Point the camera so that some floor is in the lower half of the image. Prints the
        fitted mount, the options to pass to `bag import`, `bag replay`, `live` and
        `serve --bag`, and a JSON line."""
        import math

        from inference.depth import read_depth_png
        from inference.floor_fit import fit_floor
        from inference.intrinsics_io import load_intrinsics_json

        intr = load_intrinsics_json(intrinsics)
        fit = fit_floor(read_depth_png(depth, scale=depth_scale), intr, seed=seed)
        out = {"depth": str(depth), **fit.to_dict()}
        if not as_json:
            m = fit.mount
            click.echo(f"floor plane from {fit.inliers} points, rms {fit.rms_m * 100:.1f} cm")
            click.echo(f"camera height {m.height:.3f} m, pitch {math.degrees(m.pitch):.2f} deg down, "
                       f"roll {fit.roll_deg:.2f} deg")
            if abs(fit.roll_deg) > 3.0:
                click.echo(f"warning: the camera is rolled {fit.roll_deg:.1f} deg; the mount model has no roll, "
                           "so positions to the side will be off", err=True)
            click.echo(f"options: --camera-height {m.height:.3f} --camera-pitch {math.degrees(m.pitch):.2f}")
        click.echo(json.dumps(out))
