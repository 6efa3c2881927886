"""How sure a measured camera mount is, and one mount from many frames (`hazardnav mount`).

A floor fit (inference/floor_fit.py) on a frame where the floor is barely visible can take a
table top for the floor: 0.59 m camera height where the recorded poses say 1.3 m, and every
distance after it places points below the floor. So every estimate says how sure it is:

- one frame (`assess`): warnings when the fitted plane holds under `MIN_SHARE` of the returns
  in the lower half of the frame, when its patch spans less than `MIN_EXTENT_M` across or
  ahead, when more than `MAX_BELOW_SHARE` of the returns lie 10 cm or more below it (nothing
  real is under the floor: the plane is a table or a shelf), when the camera is rolled more
  than `MAX_ROLL_DEG`, or when the height or pitch falls outside `PLAUSIBLE_HEIGHT_M` /
  `PLAUSIBLE_PITCH_DEG` (a robot's or a hand-held camera's);
- many frames (`consensus`): planes are grouped by level (within `AGREE_M`); the floor is the
  LOWEST group that at least a quarter of the fitted frames support (a table only ever makes
  the plane higher), frames in other groups are named as disagreeing, and a pitch spread over
  `AGREE_PITCH_DEG` is reported. Without poses the frames are assumed to share one mount (a
  robot's fixed camera) and the group's median height and pitch are the mount;
- with poses (camera-to-world, 7-Scenes / 3DMatch / a robot's odometry) each frame's plane is
  put into the world, so the groups are world floor levels and the camera may move (hand-held):
  each frame's mount is its pose's height above that floor and its pose's pitch, and the
  result is their median. With a known world floor level (`floor_level`) no plane is needed
  for the height at all; the fits only check it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from inference.camera import CameraMount
from inference.floor_fit import FloorFit

PLAUSIBLE_HEIGHT_M = (0.10, 2.20)
PLAUSIBLE_PITCH_DEG = (-15.0, 60.0)
MIN_SHARE = 0.15
MIN_EXTENT_M = 0.5
MAX_BELOW_SHARE = 0.02
MAX_ROLL_DEG = 3.0
AGREE_M = 0.05
AGREE_PITCH_DEG = 2.0
POSE_PITCH_TOL_DEG = 3.0
LEVEL_TOL_DEG = 5.0


def assess(fit: FloorFit) -> list[str]:
    """Warnings on one frame's fit (empty when nothing looks wrong); see the module docstring."""
    out = []
    if fit.share < MIN_SHARE:
        out.append(f"the plane holds only {100 * fit.share:.0f}% of the returns in the lower half "
                   f"of the frame (under {100 * MIN_SHARE:.0f}%)")
    across, ahead = fit.extent_m
    if min(across, ahead) < MIN_EXTENT_M:
        out.append(f"the plane's patch is small: {across:.2f} m across, {ahead:.2f} m ahead "
                   f"(under {MIN_EXTENT_M} m)")
    if fit.below_share > MAX_BELOW_SHARE:
        out.append(f"{100 * fit.below_share:.0f}% of the returns lie more than 10 cm below the plane: "
                   "it may be a table or a shelf, not the floor")
    out += _plausible(fit.mount)
    if abs(fit.roll_deg) > MAX_ROLL_DEG:
        out.append(f"the camera is rolled {fit.roll_deg:.1f} deg; the mount model has no roll, so "
                   "positions to the side will be off")
    return out


def _plausible(m: CameraMount) -> list[str]:
    out = []
    lo, hi = PLAUSIBLE_HEIGHT_M
    if not lo <= m.height <= hi:
        out.append(f"camera height {m.height:.2f} m is outside the plausible {lo}-{hi} m")
    lo, hi = PLAUSIBLE_PITCH_DEG
    p = math.degrees(m.pitch)
    if not lo <= p <= hi:
        out.append(f"camera pitch {p:.1f} deg is outside the plausible {lo:g} to {hi:g} deg")
    return out


@dataclass
class FrameInput:
    """One frame for `consensus`: its fit (None with `error` when it found no floor) and its
    camera-to-world pose in the map frame's axes (4x4, None when unknown)."""

    name: str
    fit: FloorFit | None = None
    error: str | None = None
    pose: np.ndarray | None = None  # map_from_camera: rotation to map axes (z up) applied


@dataclass
class MountEstimate:
    """The mount to use, where it came from, and every reason to doubt it."""

    mount: CameraMount
    source: str
    warnings: list[str] = field(default_factory=list)
    frames: list[dict] = field(default_factory=list)
    floor_level_m: float | None = None
    height_range_m: tuple[float, float] | None = None
    pitch_range_deg: tuple[float, float] | None = None

    def to_dict(self) -> dict:
        d = {"height_m": round(self.mount.height, 4), "pitch_deg": round(math.degrees(self.mount.pitch), 3),
             "source": self.source, "warnings": list(self.warnings), "frames": self.frames}
        if self.floor_level_m is not None:
            d["floor_level_m"] = round(self.floor_level_m, 4)
        if self.height_range_m is not None:
            d["height_range_m"] = [round(v, 4) for v in self.height_range_m]
        if self.pitch_range_deg is not None:
            d["pitch_range_deg"] = [round(v, 3) for v in self.pitch_range_deg]
        return d


def consensus(frames: list[FrameInput], floor_level: float | None = None) -> MountEstimate:
    """One mount from the frames' fits and, where known, their poses (module docstring).
    Raises ValueError when no frame gives anything to go on."""
    fitted = [f for f in frames if f.fit is not None]
    posed = [f for f in frames if f.pose is not None]
    warnings: list[str] = []
    failed = [f for f in frames if f.fit is None]
    if failed and floor_level is None:
        warnings.append(f"{len(failed)} of {len(frames)} frames found no floor"
                        + (f" ({failed[0].name}: {failed[0].error})" if failed[0].error else ""))
    if floor_level is not None and posed:
        return _from_poses(frames, floor_level, "the poses and the given floor level", warnings)
    if not fitted:
        raise ValueError(f"no frame found a floor ({frames[0].name}: {frames[0].error})" if frames
                         else "no frames")
    if posed and len(posed) == len(frames):
        levels = {id(f): _world_level(f, warnings) for f in fitted}
        keep, others = _lowest_group(fitted, lambda f: levels[id(f)])
        _disagree(keep, others, lambda f: levels[id(f)] - levels[id(keep[0])], len(fitted), warnings)
        level = float(np.median([levels[id(f)] for f in keep]))
        return _from_poses(frames, level, f"the poses and the floor level {len(keep)} of "
                           f"{len(fitted)} frames agree on", warnings, keep=keep)
    keep, others = _lowest_group(fitted, lambda f: -_fit(f).mount.height)
    _disagree(keep, others, lambda f: _fit(keep[0]).mount.height - _fit(f).mount.height, len(fitted), warnings)
    heights = [_fit(f).mount.height for f in keep]
    pitches = [math.degrees(_fit(f).mount.pitch) for f in keep]
    mount = CameraMount(height=float(np.median(heights)), pitch=math.radians(float(np.median(pitches))))
    if np.ptp(heights) > 2 * AGREE_M:
        warnings.append(f"the agreeing frames' height varies by {np.ptp(heights):.2f} m: the camera "
                        "moves (hand-held?); without poses one mount does not fit them all")
    if np.ptp(pitches) > AGREE_PITCH_DEG:
        warnings.append(f"the agreeing frames' pitch varies by {np.ptp(pitches):.1f} deg: the camera "
                        "moves (hand-held?); without poses one mount does not fit them all")
    if len(keep) == 1:
        warnings += assess(_fit(keep[0]))
    else:
        weak = [assess(_fit(f)) for f in keep]
        if all(weak):
            warnings.append(f"all {len(keep)} agreeing frames have a weak fit ({keep[0].name}: {weak[0][0]})")
        warnings += _plausible(mount)
    source = "the floor fit" if len(frames) == 1 else f"the median of {len(keep)} of {len(fitted)} frames that agree"
    return MountEstimate(mount, source, _unique(warnings), _frame_rows(frames, keep),
                         height_range_m=(min(heights), max(heights)),
                         pitch_range_deg=(min(pitches), max(pitches)))


def _fit(f: FrameInput) -> FloorFit:
    """The fit of a frame that found the floor (only those are weighed)."""
    if f.fit is None:
        raise ValueError(f"{f.name}: found no floor")
    return f.fit


def _unique(lines: list[str]) -> list[str]:
    return list(dict.fromkeys(lines))


def _lowest_group(fitted: list[FrameInput], level) -> tuple[list[FrameInput], list[FrameInput]]:
    """The frames whose plane lies in the lowest group (levels within AGREE_M of their
    neighbours) that at least a quarter of the frames support, and the rest."""
    order = sorted(fitted, key=level)
    groups: list[list[FrameInput]] = [[order[0]]]
    for f in order[1:]:
        if level(f) - level(groups[-1][-1]) > AGREE_M:
            groups.append([])
        groups[-1].append(f)
    need = max(1, math.ceil(0.25 * len(fitted)))
    keep = next((g for g in groups if len(g) >= need), max(groups, key=len))
    return keep, [f for f in fitted if all(f is not k for k in keep)]


def _disagree(keep: list[FrameInput], others: list[FrameInput], above, n: int, warnings: list[str]) -> None:
    if not others:
        return
    ups = [above(f) for f in others]
    names = ", ".join(f.name for f in others[:3]) + (" ..." if len(others) > 3 else "")
    higher = [u for u in ups if u > 0]
    lower = [u for u in ups if u <= 0]
    if higher:
        warnings.append(f"{len(higher)} of {n} frames disagree: their plane lies {min(higher):.2f} to "
                        f"{max(higher):.2f} m above the floor the others agree on (a table?): {names}")
    if lower:
        warnings.append(f"{len(lower)} of {n} frames disagree: their plane lies {-max(lower):.2f} to "
                        f"{-min(lower):.2f} m below the floor the others agree on, too few of them to be "
                        f"the floor (another camera, or a lower level?): {names}")
    if len(keep) < len(others):
        warnings.append(f"the floor rests on {len(keep)} frames against {len(others)} that saw a higher "
                        "plane; check that those frames really see the floor")


def _world_level(f: FrameInput, warnings: list[str]) -> float:
    """The level (map z) of the plane frame `f` fitted, through its pose."""
    assert f.pose is not None  # only posed frames get here
    r, t = f.pose[:3, :3], f.pose[:3, 3]
    up = r @ np.asarray(_fit(f).normal)
    tilt = math.degrees(math.acos(min(1.0, max(-1.0, float(up[2])))))
    if tilt > LEVEL_TOL_DEG:
        warnings.append(f"{f.name}: the fitted plane is {tilt:.0f} deg off level in the poses' world "
                        "(is --world-up right?)")
    return float(t[2] - _fit(f).mount.height)


def map_axes_pose(camera_to_world: np.ndarray | list, world_up: str = "-y") -> np.ndarray:
    """A camera-to-world pose (optical camera frame) with the world turned to the map's axes
    (z up), by which world axis is up (labeling/formats/rgbd_layouts.WORLD_UP)."""
    from labeling.formats.rgbd_layouts import WORLD_UP

    r = np.asarray(WORLD_UP[world_up], float)
    m = np.asarray(camera_to_world, float)
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = r @ m[:3, :3], r @ m[:3, 3]
    return out


def pose_pitch(pose: np.ndarray) -> float:
    """Radians the optical axis points below the horizontal, from a map-axes camera pose."""
    fwd = pose[:3, 2]
    return float(math.atan2(-fwd[2], math.hypot(fwd[0], fwd[1])))


def _from_poses(frames: list[FrameInput], level: float, source: str, warnings: list[str],
                keep: list[FrameInput] | None = None) -> MountEstimate:
    heights, pitches = [], []
    rows = []
    for f in frames:
        if f.pose is None:
            continue
        h, p = float(f.pose[2, 3] - level), math.degrees(pose_pitch(f.pose))
        heights.append(h)
        pitches.append(p)
        row = {"name": f.name, "height_m": round(h, 4), "pitch_deg": round(p, 3)}
        if f.fit is not None:
            row["fit"] = f.fit.to_dict()
            dp = math.degrees(f.fit.mount.pitch) - p
            agrees = keep is None or any(f is k for k in keep)
            row["agrees"] = bool(agrees and abs(f.fit.mount.height - h) <= AGREE_M)
            if agrees and abs(dp) > POSE_PITCH_TOL_DEG:
                warnings.append(f"{f.name}: the depth and the pose disagree on the pitch by {dp:+.1f} deg")
        elif f.error:
            row["error"] = f.error
        rows.append(row)
    mount = CameraMount(height=float(np.median(heights)), pitch=math.radians(float(np.median(pitches))))
    warnings += _plausible(mount)
    return MountEstimate(mount, source, _unique(warnings), rows, floor_level_m=level,
                         height_range_m=(min(heights), max(heights)),
                         pitch_range_deg=(min(pitches), max(pitches)))


def _frame_rows(frames: list[FrameInput], keep: list[FrameInput]) -> list[dict]:
    rows = []
    for f in frames:
        row: dict = {"name": f.name}
        if f.fit is not None:
            row.update(f.fit.to_dict())
            row["agrees"] = any(f is k for k in keep)
            row["warnings"] = assess(f.fit)
        else:
            row["error"] = f.error
        rows.append(row)
    return rows
