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


def _frames(paths: tuple[Path, ...], intrinsics: Path | None, depth_scale: float | None,
            pose: Path | None, world_up: str, max_frames: int) -> list[tuple[str, Any, Any, Any]]:
    """(name, depth metres, Intrinsics, map-axes pose or None) of every frame to fit: depth
    files as given, or the frames of an RGB-D folder (any layout `import rgbd` reads, its
    intrinsics file and poses found as the import finds them), at most `max_frames` of them
    spread evenly over the sequence."""
    import numpy as np

    from inference.intrinsics_io import load_intrinsics
    from inference.mount_check import map_axes_pose
    from labeling.formats.rgbd import depth_metres, find_intrinsics_file, find_pairs
    from labeling.formats.rgbd_layouts import read_pose_matrix

    if len(paths) == 1 and paths[0].is_dir():
        root = paths[0]
        pairs = find_pairs(root)
        if not pairs:
            raise click.BadParameter(f"{root}: no colour + depth frames found (the layouts `import rgbd` reads)",
                                     param_hint="DEPTH")
        if len(pairs) > max_frames:
            pairs = [pairs[int(i)] for i in np.linspace(0, len(pairs) - 1, max_frames).round()]
        intr_file = intrinsics or find_intrinsics_file(root, pairs)
        if intr_file is None:
            raise click.BadParameter(f"{root}: no intrinsics file in the folder; give --intrinsics",
                                     param_hint="--intrinsics")
        out = []
        for p in pairs:
            z = depth_metres(p.depth, "auto", depth_scale, p.is_tum)
            cam = load_intrinsics(intr_file, z.shape[1], z.shape[0])
            m = map_axes_pose(read_pose_matrix(p.pose), world_up) if p.pose is not None else None
            out.append((p.depth.relative_to(root).as_posix(), z, cam, m))
        return out
    if intrinsics is None:
        raise click.BadParameter("needed with depth files (a folder may carry its own)", param_hint="--intrinsics")
    if pose is not None and len(paths) != 1:
        raise click.BadParameter("a pose file goes with one depth file", param_hint="--pose")
    out = []
    for d in paths:
        if d.is_dir():
            raise click.BadParameter(f"{d}: give one folder or depth files, not both", param_hint="DEPTH")
        z = depth_metres(d, "auto", depth_scale)  # as `import rgbd` reads it (pixel limit first)
        cam = load_intrinsics(intrinsics, z.shape[1], z.shape[0])
        m = map_axes_pose(read_pose_matrix(pose), world_up) if pose is not None else None
        out.append((str(d), z, cam, m))
    return out


def _print_estimate(est: Any, frames: list[tuple]) -> None:
    """The mount, how it was found, the options to pass, and every reason to doubt it."""
    import math

    m = est.mount
    if len(frames) == 1 and est.frames and "inliers" in est.frames[0]:
        f = est.frames[0]
        click.echo(f"floor plane from {f['inliers']} points ({100 * f['inlier_share']:.0f}% of the returns), "
                   f"{f['extent_m'][0]:.2f} m across x {f['extent_m'][1]:.2f} m ahead, rms {f['rms_m'] * 100:.1f} cm")
    click.echo(f"camera height {m.height:.3f} m, pitch {math.degrees(m.pitch):.2f} deg down"
               + (f", roll {est.frames[0]['roll_deg']:.2f} deg" if len(frames) == 1 and "roll_deg" in est.frames[0]
                  else "") + f"  (from {est.source})")
    if len(frames) > 1 and est.height_range_m is not None:
        lo, hi = est.height_range_m
        plo, phi = est.pitch_range_deg
        click.echo(f"over {len(frames)} frames: height {lo:.3f}-{hi:.3f} m, pitch {plo:.2f} to {phi:.2f} deg")
    click.echo(f"options: --camera-height {m.height:.3f} --camera-pitch {math.degrees(m.pitch):.2f}")
    for w in est.warnings:
        click.echo(f"warning: {w}", err=True)
    if not est.warnings:
        click.echo("confidence: no warnings (plane large, level, nothing below it, mount plausible)")


def register(cli: click.Group) -> None:
    @cli.command("mount")
    @click.argument("depth", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
    @click.option("--intrinsics", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
                  help="Intrinsics of the depth images, in any form `import rgbd` takes (JSON fx/fy/cx/cy, "
                       "K or intrinsic_matrix, CameraInfo YAML, a 3x3 matrix as text). A folder's own is found.")
    @click.option("--depth-scale", type=float, default=None,
                  help="Depth units per metre of a 16-bit PNG (default 1000; a TUM folder 5000).")
    @click.option("--max-frames", type=click.IntRange(min=1), default=20, show_default=True,
                  help="Of a folder's frames, fit at most this many, spread over the sequence.")
    @click.option("--pose", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
                  help="The depth file's camera-to-world pose (4x4 text); a folder's own poses are found.")
    @click.option("--world-up", type=click.Choice(["-y", "y", "z", "-z", "x", "-x"]), default="-y",
                  show_default=True, help="Which axis of the poses' world is up (7-Scenes: -y; motion capture: z).")
    @click.option("--floor-level", type=float, default=None,
                  help="The floor's level along the world's up axis, when known (with poses): the height "
                       "then comes from the poses, the depth only checks it.")
    @click.option("--strict", is_flag=True, help="Exit with an error when there is any warning.")
    @click.option("--seed", type=int, default=0, show_default=True, help="RANSAC seed (the fit is deterministic).")
    @click.option("--json", "as_json", is_flag=True, help="Only the JSON line.")
    def mount(depth: tuple[Path, ...], intrinsics: Path | None, depth_scale: float | None, max_frames: int,
              pose: Path | None, world_up: str, floor_level: float | None, strict: bool, seed: int,
              as_json: bool) -> None:
        """Camera height and pitch from depth frames that see the floor, and how sure they are.

        DEPTH is one or more 16-bit depth PNGs, or an RGB-D folder (any layout `import rgbd`
        reads; its poses are used). Point the camera so that some floor is in the lower half
        of the image. With several frames the mount is their consensus (the lowest plane that
        a quarter of them agree on: a table top is never below the floor); with poses each
        frame's plane is put into the world first, so a moving camera works too. Prints the
        mount, the options to pass to `bag import`, `bag replay`, `live` and `serve --bag`,
        warnings when the plane is small, has returns below it, or frames disagree, and a
        JSON line. --strict makes any warning an error (exit 1)."""
        from inference.floor_fit import FloorFitError, fit_floor
        from inference.mount_check import FrameInput, consensus

        frames = _frames(depth, intrinsics, depth_scale, pose, world_up, max_frames)
        inputs = []
        for name, z, cam, m in frames:
            try:
                inputs.append(FrameInput(name, fit_floor(z, cam, seed=seed), pose=m))
            except FloorFitError as e:
                inputs.append(FrameInput(name, error=str(e), pose=m))
        if len(inputs) == 1 and inputs[0].fit is None and floor_level is None:
            raise FloorFitError(f"{inputs[0].name}: {inputs[0].error}")
        try:
            est = consensus(inputs, floor_level=floor_level)
        except ValueError as e:
            raise FloorFitError(str(e)) from None
        out = {"depth": str(depth[0]) if len(depth) == 1 else [str(d) for d in depth], **est.to_dict()}
        if len(inputs) == 1 and inputs[0].fit is not None:
            out = {**inputs[0].fit.to_dict(), **out}
        if not as_json:
            _print_estimate(est, frames)
        click.echo(json.dumps(out))
        if strict and est.warnings:
            raise click.ClickException(f"the mount estimate has {len(est.warnings)} warning(s) (--strict)")
