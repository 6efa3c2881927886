"""The camera mount from a bag's /tf_static: where the camera's optical frame sits on the robot.

A robot with robot_state_publisher (or a RealSense launch file) publishes base_link ->
camera_link -> camera_color_optical_frame once, on /tf_static. Composing that chain in 3D gives
the camera's height above the base (the floor, for base_link / base_footprint on the floor),
its pitch and its offset ahead of the base: the CameraMount every distance and map position
needs, without the user measuring it. The mount model has no yaw, roll or sideways offset; a
camera that looks sideways or is rolled is refused with the reason, and the user passes
--camera-* options (or measures with `hazardnav mount`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from app.ros.decode import msg_field
from inference.camera import CameraMount

BASE_FRAMES = ("base_footprint", "base_link")
MAX_YAW_DEG = 5.0
MAX_ROLL_DEG = 5.0
MAX_SIDEWAYS_M = 0.10


def _matrix(tr: Any) -> np.ndarray:
    """4x4 parent_T_child of a geometry_msgs/TransformStamped."""
    from scipy.spatial.transform import Rotation

    t = msg_field(msg_field(tr, "transform"), "translation")
    q = msg_field(msg_field(tr, "transform"), "rotation")
    xyzw = [float(msg_field(q, k, default=0.0)) for k in ("x", "y", "z", "w")]
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(xyzw if any(xyzw) else [0.0, 0.0, 0.0, 1.0]).as_matrix()
    m[:3, 3] = [float(msg_field(t, k, default=0.0)) for k in ("x", "y", "z")]
    return m


class StaticTransforms:
    """child frame -> (parent frame, 4x4 parent_T_child) from /tf_static messages."""

    def __init__(self) -> None:
        self.edges: dict[str, tuple[str, np.ndarray]] = {}

    def add(self, msg: Any) -> None:
        for tr in msg_field(msg, "transforms", default=None) or []:
            parent = str(msg_field(msg_field(tr, "header"), "frame_id")).lstrip("/")
            child = str(msg_field(tr, "child_frame_id")).lstrip("/")
            self.edges[child] = (parent, _matrix(tr))

    def base_from(self, frame: str) -> tuple[str, np.ndarray] | None:
        """(base frame, base_T_frame) by walking parents up to a base frame, or None. The walk
        goes on past base_link to base_footprint when the tree has both (base_footprint ->
        base_link is the wheel height): the mount's height is above the floor, where
        base_footprint lies."""
        m = np.eye(4)
        cur = frame.lstrip("/")
        found = None
        for _ in range(32):
            if cur in BASE_FRAMES:
                found = (cur, m)
                if cur == BASE_FRAMES[0]:  # base_footprint: on the floor
                    return found
            edge = self.edges.get(cur)
            if edge is None:
                return found
            cur, m = edge[0], edge[1] @ m
        return found


def camera_mount_from_tf(static: StaticTransforms, camera_frame: str | None) -> tuple[CameraMount | None, str]:
    """The mount of the optical frame `camera_frame` (the images' header frame_id), with a
    note saying where it came from or why there is none."""
    if not camera_frame:
        return None, "the images carry no frame_id"
    found = static.base_from(camera_frame)
    if found is None:
        return None, f"no /tf_static chain from {camera_frame} to {' or '.join(BASE_FRAMES)}"
    base, m = found
    r, t = m[:3, :3], m[:3, 3]
    # optical z (the viewing direction) and x (image right) in the base frame
    z, x = r[:, 2], r[:, 0]
    pitch = math.asin(float(np.clip(-z[2], -1.0, 1.0)))
    yaw = math.degrees(math.atan2(z[1], z[0]))
    roll = math.degrees(math.asin(float(np.clip(-x[2], -1.0, 1.0))))
    why = f"{base} -> {camera_frame}"
    if abs(yaw) > MAX_YAW_DEG:
        return None, f"{why}: the camera looks {yaw:.0f} deg to the side (the mount model looks ahead)"
    if abs(roll) > MAX_ROLL_DEG:
        return None, f"{why}: the camera is rolled {roll:.0f} deg (the mount model has no roll)"
    if abs(t[1]) > MAX_SIDEWAYS_M:
        return None, f"{why}: the camera sits {t[1]:.2f} m to the side (the mount model has it on the axis)"
    if not 0.0 < t[2] < 10.0:
        return None, f"{why}: height {t[2]:.2f} m is not above the floor"
    return CameraMount(height=float(t[2]), pitch=pitch, forward=float(t[0])), f"/tf_static {why}"
