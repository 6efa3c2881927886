"""Pinhole camera geometry shared by the simulator, the depth/distance code and the hazard map.

Conventions (ROS REP-103 / REP-105):
- optical frame: x right, y down, z forward (what pixels and depth images live in);
- robot base frame: x forward, y left, z up, origin on the floor under the robot centre;
- map frame: x, y on the floor, z up; a robot pose is (x, y, yaw) in it.
The camera is mounted `height` metres above the floor, `forward` metres ahead of the base
origin, pitched down by `pitch` radians (positive = looking at the floor).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

# optical -> base rotation for a level camera: z_opt -> x_base, x_opt -> -y_base, y_opt -> -z_base
_R_BASE_OPTICAL_LEVEL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels; `distortion` is OpenCV's (k1, k2, p1, p2, k3) when known."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    distortion: tuple[float, ...] = field(default=())

    @classmethod
    def d435i(cls, width: int = 640, height: int = 480) -> Intrinsics:
        """Defaults like an Intel RealSense D435i colour stream at 640x480 (fx = fy ~ 615)."""
        scale = width / 640.0
        return cls(615.0 * scale, 615.0 * scale, width / 2.0, height / 2.0, width, height)

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the conventional name
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_dict(self) -> dict:
        """The form stored in the `images.intrinsics` JSON column."""
        return {
            "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
            "width": self.width, "height": self.height, "distortion": list(self.distortion),
        }

    @classmethod
    def from_dict(cls, d: dict) -> Intrinsics:
        return cls(
            float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]),
            int(d["width"]), int(d["height"]), tuple(float(x) for x in d.get("distortion") or ()),
        )

    def scaled(self, sx: float, sy: float | None = None) -> Intrinsics:
        """Intrinsics of the same camera after resizing the image by (sx, sy)."""
        sy = sx if sy is None else sy
        return Intrinsics(self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy,
                          round(self.width * sx), round(self.height * sy), self.distortion)


def backproject(intr: Intrinsics, u: np.ndarray, v: np.ndarray, z: np.ndarray | float) -> np.ndarray:
    """Pixels (u, v) with depth z (metres along the optical axis) to optical-frame points (N, 3).

    [x, y, z] = z K^-1 [u, v, 1], vectorised; u, v, z broadcast together.
    """
    u, v, z = np.asarray(u, float), np.asarray(v, float), np.asarray(z, float)
    # written into one array (no broadcast views and stack): the per-frame distance pass calls
    # this on a few hundred pixels, where the wrappers cost more than the arithmetic
    out = np.empty(np.broadcast_shapes(u.shape, v.shape, z.shape) + (3,))
    out[..., 0] = (u - intr.cx) / intr.fx * z
    out[..., 1] = (v - intr.cy) / intr.fy * z
    out[..., 2] = z
    return out


def project(intr: Intrinsics, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Optical-frame points (..., 3) to pixel coordinates (u, v) and depth z."""
    p = np.asarray(points, float)
    z = p[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intr.fx * p[..., 0] / z + intr.cx
        v = intr.fy * p[..., 1] / z + intr.cy
    return u, v, z


@dataclass(frozen=True)
class CameraMount:
    """Where the camera sits on the robot: height above the floor (m), pitch down (rad), and
    forward offset from the base origin (m)."""

    height: float = 0.6
    pitch: float = 0.0
    forward: float = 0.0

    def rotation_base_optical(self) -> np.ndarray:
        """R such that p_base = R @ p_optical + t."""
        c, s = np.cos(self.pitch), np.sin(self.pitch)
        r_pitch = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        return r_pitch @ _R_BASE_OPTICAL_LEVEL

    def translation(self) -> np.ndarray:
        return np.array([self.forward, 0.0, self.height])

    def to_dict(self) -> dict:
        """The form stored in an image's meta (`camera_mount`, metres and radians), which
        `recorded_mount` and `from_dict` read back."""
        return {"height": self.height, "pitch": self.pitch, "forward": self.forward}

    @classmethod
    def from_dict(cls, src: object, *, need_height: bool = False) -> CameraMount:
        """A mount from its stored form; a missing pitch or forward offset is the default
        (a level camera over the base origin), and so is a missing height unless
        `need_height` (the floor-ratio stixel channel: a guessed height gives a wrong floor).
        ValueError with the value when it is not {height, pitch, forward} numbers."""
        d = cls()
        try:
            if need_height and "height" not in src:  # type: ignore[operator]
                raise KeyError("height")
            get = src.get  # type: ignore[attr-defined]
            return cls(height=float(get("height", d.height)), pitch=float(get("pitch", d.pitch)),
                       forward=float(get("forward", d.forward)))
        except (KeyError, TypeError, ValueError, AttributeError):
            raise ValueError(f"camera mount {src!r} is not {{height, pitch, forward}} numbers") from None

    def optical_to_base(self, points: np.ndarray) -> np.ndarray:
        return np.asarray(points, float) @ self.rotation_base_optical().T + self.translation()

    def base_to_optical(self, points: np.ndarray) -> np.ndarray:
        return (np.asarray(points, float) - self.translation()) @ self.rotation_base_optical()


def recorded_mount(meta: dict | None) -> dict | None:
    """The camera mount an image's meta records, in the forms stores have held: `camera_mount`
    (what imports write now), `mount`, or the older flat `camera_height` / `camera_pitch`.
    None when it records none, so each reader decides whether a default is acceptable."""
    meta = meta or {}
    src = meta.get("camera_mount") or meta.get("mount")
    if not src and ("camera_height" in meta or "camera_pitch" in meta):
        src = {k: meta[f"camera_{k}"] for k in ("height", "pitch") if f"camera_{k}" in meta}
    return src or None


@dataclass(frozen=True)
class Pose2D:
    """A robot pose in the map frame: position (m) and heading yaw (rad, CCW from +x)."""

    x: float
    y: float
    yaw: float

    def base_to_map(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, float)
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        out = p.copy()
        out[..., 0] = c * p[..., 0] - s * p[..., 1] + self.x
        out[..., 1] = s * p[..., 0] + c * p[..., 1] + self.y
        return out

    def map_to_base(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, float)
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        dx, dy = p[..., 0] - self.x, p[..., 1] - self.y
        out = p.copy()
        out[..., 0] = c * dx + s * dy
        out[..., 1] = -s * dx + c * dy
        return out


def optical_to_map(points: np.ndarray, mount: CameraMount, pose: Pose2D) -> np.ndarray:
    """Optical-frame points to the map frame through the robot base."""
    return pose.base_to_map(mount.optical_to_base(points))


def map_to_optical(points: np.ndarray, mount: CameraMount, pose: Pose2D) -> np.ndarray:
    return mount.base_to_optical(pose.map_to_base(points))


def pixel_rays(intr: Intrinsics, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Optical-frame ray directions (..., 3) through pixels (u, v), scaled so that z = 1.

    A point at depth z along that ray is `z * ray`, which is what `backproject` computes.
    """
    return backproject(intr, u, v, 1.0)


@lru_cache(maxsize=8)
def mount_frame(mount: CameraMount) -> tuple[np.ndarray, np.ndarray]:
    """The mount's rotation R and translation t (p_base = R p_optical + t), made once per
    mount and read-only (shared between callers): per frame, building them costs more than
    transforming a few hundred points."""
    r, t = mount.rotation_base_optical(), mount.translation()
    r.flags.writeable = t.flags.writeable = False
    return r, t


def floor_points(
    intr: Intrinsics, mount: CameraMount, u: np.ndarray, v: np.ndarray
) -> np.ndarray:
    """Where the rays through pixels (u, v) meet the floor (base z = 0), in the optical frame.

    Used when depth cannot be trusted (glass, dropouts) but the pixel is known to touch the
    floor: the camera's height and pitch alone then fix the point. Rays at or above the horizon
    never reach the floor; their rows are NaN.
    """
    rays = pixel_rays(intr, u, v)
    r_base = rays @ mount_frame(mount)[0].T  # ray directions in the base frame
    down = r_base[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(down < -1e-9, -mount.height / down, np.nan)
    return rays * s[..., None]
