"""Dynamic Window Approach (Fox, Burgard & Thrun 1997) for a differential-drive robot, following a
global path (the navigation stack of Chien's thesis: A* global plan, DWA local control).

Each control period the reachable (v, w) window is what the acceleration limits allow from the
current velocities within one period, clipped to the velocity limits; a grid of samples in it is
rolled out for `predict_time` seconds (all at once, vectorised), trajectories whose footprint
comes closer than `min_clearance` to an obstacle or hazard are dropped, and the rest are scored:
heading to a lookahead point on the path, distance to it, clearance and speed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from maps.errors import PlanningError


@dataclass(frozen=True)
class RobotState:
    """Pose (m, m, rad) and velocities (m/s forward, rad/s counter-clockwise)."""

    x: float
    y: float
    yaw: float
    v: float = 0.0
    w: float = 0.0


@dataclass(frozen=True)
class DWAOptions:
    """Limits: speeds in m/s and rad/s, accelerations in m/s^2 and rad/s^2.
    dt (s): control period; predict_time (s): rollout horizon; v/w_samples: window grid size.
    Weights (dimensionless) of the cost terms; min_clearance (m): footprint clearance below which
    a trajectory counts as a collision; clearance_cap (m): clearance beyond which it scores no more;
    lookahead (m): how far along the global path the followed point is.
    """

    max_speed: float = 0.5
    min_speed: float = 0.0
    max_yaw_rate: float = 1.5
    max_accel: float = 0.8
    max_yaw_accel: float = 3.0
    dt: float = 0.1
    predict_time: float = 1.5
    v_samples: int = 7
    w_samples: int = 15
    heading_weight: float = 0.6
    distance_weight: float = 1.0
    clearance_weight: float = 0.4
    speed_weight: float = 0.3
    min_clearance: float = 0.03
    clearance_cap: float = 0.6
    lookahead: float = 0.8

    def __post_init__(self) -> None:
        if self.max_speed <= 0 or self.max_yaw_rate <= 0 or self.dt <= 0 or self.predict_time < self.dt:
            raise PlanningError("DWAOptions: max_speed, max_yaw_rate, dt must be > 0 and predict_time >= dt")
        if self.min_speed > self.max_speed:
            raise PlanningError(f"DWAOptions: min_speed {self.min_speed} > max_speed {self.max_speed}")


def wrap_angle(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def step(state: RobotState, v: float, w: float, dt: float) -> RobotState:
    """Unicycle motion for one period (exact arc when turning)."""
    if abs(w) < 1e-9:
        x, y = state.x + v * dt * np.cos(state.yaw), state.y + v * dt * np.sin(state.yaw)
    else:
        yaw1 = state.yaw + w * dt
        x = state.x + v / w * (np.sin(yaw1) - np.sin(state.yaw))
        y = state.y - v / w * (np.cos(yaw1) - np.cos(state.yaw))
    return RobotState(float(x), float(y), float(wrap_angle(state.yaw + w * dt)), float(v), float(w))


def lookahead_point(path: np.ndarray, position: np.ndarray, distance: float) -> np.ndarray:
    """The point `distance` metres along the path beyond the path point nearest to `position`."""
    p = np.asarray(path, float).reshape(-1, 2)
    if len(p) == 1:
        return p[0]
    seg = np.diff(p, axis=0)
    L2 = np.maximum((seg**2).sum(axis=1), 1e-12)
    t = np.clip(((position - p[:-1]) * seg).sum(axis=1) / L2, 0.0, 1.0)
    proj = p[:-1] + t[:, None] * seg
    i = int(np.argmin(np.hypot(*(proj - position).T)))
    lengths = np.sqrt(L2)
    s = np.concatenate([[0.0], np.cumsum(lengths)])
    target = s[i] + t[i] * lengths[i] + distance
    if target >= s[-1]:
        return p[-1]
    return np.array([np.interp(target, s, p[:, 0]), np.interp(target, s, p[:, 1])])


@dataclass(frozen=True)
class DWAResult:
    v: float
    w: float
    trajectory: np.ndarray  # (K, 2) the chosen rollout
    feasible: bool  # False: every rollout collided; the command turns in place


class DWAController:
    """clearance(x, y) -> metres from the footprint to the nearest obstacle/hazard (ClearanceField)."""

    def __init__(
        self,
        clearance: Callable[[np.ndarray, np.ndarray], np.ndarray],
        options: DWAOptions | None = None,
        *,
        hard_clearance: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    ) -> None:
        """hard_clearance: clearance to what must never be touched (walls); `clearance` may also
        hold soft keep-out discs that a hazard can push onto the robot, so the robot is allowed
        to move out of those but never into a wall."""
        self.clearance = clearance
        self.hard_clearance = hard_clearance
        self.options = options or DWAOptions()

    def window(self, state: RobotState) -> tuple[np.ndarray, np.ndarray]:
        o = self.options
        v = np.linspace(max(o.min_speed, state.v - o.max_accel * o.dt), min(o.max_speed, state.v + o.max_accel * o.dt), o.v_samples)
        w = np.linspace(max(-o.max_yaw_rate, state.w - o.max_yaw_accel * o.dt),
                        min(o.max_yaw_rate, state.w + o.max_yaw_accel * o.dt), o.w_samples)
        vv, ww = np.meshgrid(v, w, indexing="ij")
        return vv.ravel(), ww.ravel()

    def rollout(self, state: RobotState, v: np.ndarray, w: np.ndarray) -> np.ndarray:
        """(S, K, 3) poses for constant (v, w) over the horizon."""
        o = self.options
        k = int(round(o.predict_time / o.dt))
        t = np.arange(1, k + 1) * o.dt
        yaw = state.yaw + w[:, None] * t
        small = np.abs(w) < 1e-6
        ws = np.where(small, 1.0, w)[:, None]
        x_arc = state.x + v[:, None] / ws * (np.sin(yaw) - np.sin(state.yaw))
        y_arc = state.y - v[:, None] / ws * (np.cos(yaw) - np.cos(state.yaw))
        x_lin = state.x + v[:, None] * t * np.cos(state.yaw)
        y_lin = state.y + v[:, None] * t * np.sin(state.yaw)
        x = np.where(small[:, None], x_lin, x_arc)
        y = np.where(small[:, None], y_lin, y_arc)
        return np.stack([x, y, yaw], axis=-1)

    def control(self, state: RobotState, path: np.ndarray, *, allow_forward: bool = True) -> DWAResult:
        """Best (v, w) this period towards the lookahead point of `path` ((N, 2) world metres).
        allow_forward=False restricts the window to v = 0 (the red zone: stop, turn only)."""
        o = self.options
        carrot = lookahead_point(path, np.array([state.x, state.y]), o.lookahead)
        v, w = self.window(state)
        if not allow_forward:
            v = np.zeros_like(v)
        traj = self.rollout(state, v, w)
        clear = np.asarray(self.clearance(traj[..., 0], traj[..., 1])).min(axis=1)
        here = float(np.asarray(self.clearance(np.array([state.x]), np.array([state.y])))[0])
        # a rollout that starts in contact may still move away from it: judge it against here
        ok = clear >= min(o.min_clearance, here - 1e-6)
        if self.hard_clearance is not None:
            hard = np.asarray(self.hard_clearance(traj[..., 0], traj[..., 1])).min(axis=1)
            hard_here = float(np.asarray(self.hard_clearance(np.array([state.x]), np.array([state.y])))[0])
            ok &= hard >= min(o.min_clearance, hard_here - 1e-6)
        if not ok.any():
            turn = float(np.sign(wrap_angle(np.arctan2(carrot[1] - state.y, carrot[0] - state.x) - state.yaw)) or 1.0)
            wcmd = float(np.clip(turn * o.max_yaw_rate, state.w - o.max_yaw_accel * o.dt, state.w + o.max_yaw_accel * o.dt))
            return DWAResult(0.0, wcmd, traj[0, :, :2] * 0 + [state.x, state.y], False)
        end = traj[:, -1]
        to_carrot = carrot[None, :] - end[:, :2]
        dist = np.hypot(to_carrot[:, 0], to_carrot[:, 1])
        heading = np.abs(wrap_angle(np.arctan2(to_carrot[:, 1], to_carrot[:, 0]) - end[:, 2])) / np.pi
        heading = np.where(dist < 0.05, 0.0, heading)
        cost = (
            o.distance_weight * dist / max(o.lookahead, 1e-6)
            + o.heading_weight * heading
            + o.clearance_weight * (o.clearance_cap - np.minimum(clear, o.clearance_cap)) / o.clearance_cap
            + o.speed_weight * (o.max_speed - v) / o.max_speed
        )
        cost[~ok] = np.inf
        best = int(np.argmin(cost))
        return DWAResult(float(v[best]), float(w[best]), traj[best, :, :2], True)
