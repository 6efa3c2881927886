"""Multi-object tracking of hazards and people in the map frame (Macias-Garcia et al.'s filtering and
tracking scheme).

Each track has a Kalman filter: state (x, y, vx, vy) with constant velocity for moving classes
(people), (x, y) as a slow random walk for static obstacles (their noise is depth noise, not
motion). Per frame: every track is predicted; detections are associated with tracks by Hungarian
assignment (scipy's linear_sum_assignment) on the Gaussian negative log-likelihood of the
position (squared Mahalanobis distance + log det S), only within the same class and inside a
chi-square gate; matched tracks are updated, unmatched ones
are only predicted (occlusion), a track unseen for `max_unseen` frames is dropped, and an
unmatched detection starts a tentative track that is confirmed after `confirm_hits` hits.

The filters of one motion model are stored as batched arrays (N, n) and (N, n, n), so a frame
with hundreds of tracks costs a few array operations, not a Python loop per track.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from labeling.errors import HazardnavError

MOVING_CLASSES: tuple[str, ...] = ("person",)


class TrackingError(HazardnavError):
    """Bad input to the tracker (detections, settings)."""


@dataclass(frozen=True)
class MotionModel:
    """Linear-Gaussian model of one kind of track: x' = F x + w (cov Q), z = H x + v (cov R)."""

    F: np.ndarray  # noqa: N815 - Kalman filter notation
    H: np.ndarray  # noqa: N815
    Q: np.ndarray  # noqa: N815
    R: np.ndarray  # noqa: N815
    P0: np.ndarray  # noqa: N815 - covariance of a new track

    @property
    def dim(self) -> int:
        return self.F.shape[0]


def constant_velocity_model(
    dt: float, accel_std: float, meas_std: float, init_pos_std: float, init_vel_std: float
) -> MotionModel:
    """(x, y, vx, vy) with white-noise acceleration of `accel_std` m/s^2 (discrete model)."""
    f = np.eye(4)
    f[0, 2] = f[1, 3] = dt
    h = np.zeros((2, 4))
    h[0, 0] = h[1, 1] = 1.0
    q1 = accel_std**2 * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
    q = np.zeros((4, 4))
    q[np.ix_([0, 2], [0, 2])] = q1
    q[np.ix_([1, 3], [1, 3])] = q1
    p0 = np.diag([init_pos_std**2, init_pos_std**2, init_vel_std**2, init_vel_std**2])
    return MotionModel(f, h, q, np.eye(2) * meas_std**2, p0)


def static_model(drift_std: float, meas_std: float, init_pos_std: float) -> MotionModel:
    """(x, y) that may drift by `drift_std` metres per frame (absorbs slow map/pose error)."""
    return MotionModel(
        np.eye(2), np.eye(2), np.eye(2) * drift_std**2, np.eye(2) * meas_std**2,
        np.eye(2) * init_pos_std**2,
    )


class BatchKalman:
    """N independent Kalman filters sharing one MotionModel, stored as arrays.

    Numbers are those of the textbook filter (and of filterpy's KalmanFilter): predict
    x = F x, P = F P F' + Q; update with the Joseph form P = (I-KH) P (I-KH)' + K R K'.
    """

    def __init__(self, model: MotionModel) -> None:
        self.model = model
        n = model.dim
        self.x = np.zeros((0, n))
        self.P = np.zeros((0, n, n))

    def __len__(self) -> int:
        return len(self.x)

    def add(self, z: np.ndarray) -> None:
        """New filters at measured positions z (M, 2), zero velocity, covariance P0."""
        z = np.asarray(z, float).reshape(-1, 2)
        x = np.zeros((len(z), self.model.dim))
        x[:, :2] = z
        self.x = np.concatenate([self.x, x])
        self.P = np.concatenate([self.P, np.broadcast_to(self.model.P0, (len(z),) + self.model.P0.shape)])

    def keep(self, mask: np.ndarray) -> None:
        self.x = self.x[mask]
        self.P = self.P[mask]

    def predict(self) -> None:
        f, q = self.model.F, self.model.Q
        self.x = self.x @ f.T
        self.P = f @ self.P @ f.T + q

    def innovation_cov(self) -> np.ndarray:
        """S = H P H' + R for every filter, (N, 2, 2)."""
        h = self.model.H
        return h @ self.P @ h.T + self.model.R

    def positions(self) -> np.ndarray:
        return self.x @ self.model.H.T

    def update(self, idx: np.ndarray, z: np.ndarray, r: np.ndarray | None = None) -> None:
        """Update filters `idx` with measurements z (len(idx), 2); `r` (len(idx), 2, 2) is each
        measurement's own noise covariance (default: the model's R)."""
        if len(idx) == 0:
            return
        m = self.model
        r = m.R if r is None else r
        x, p = self.x[idx], self.P[idx]
        y = np.asarray(z, float) - x @ m.H.T
        s = m.H @ p @ m.H.T + r
        k = p @ m.H.T @ _inv2(s)
        self.x[idx] = x + np.einsum("nij,nj->ni", k, y)
        ikh = np.eye(m.dim) - k @ m.H
        self.P[idx] = ikh @ p @ np.swapaxes(ikh, 1, 2) + k @ r @ np.swapaxes(k, 1, 2)


def _inv2(s: np.ndarray) -> np.ndarray:
    """Inverse of a stack of 2x2 matrices, in closed form (faster than np.linalg.inv here)."""
    a, b, c, d = s[:, 0, 0], s[:, 0, 1], s[:, 1, 0], s[:, 1, 1]
    det = a * d - b * c
    out = np.empty_like(s)
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = d / det, -b / det, -c / det, a / det
    return out


@dataclass(frozen=True)
class TrackerSettings:
    """Tracker behaviour; lengths in metres, times in frames unless named `_s`.

    dt_s: frame period (Macias-Garcia et al. ran at 15 frames/s).
    max_unseen: a confirmed track unseen this many frames in a row is dropped (Macias-Garcia et al.: T = 60).
    confirm_hits: hits that turn a tentative track into a confirmed one.
    tentative_max_unseen: a tentative track missed this many frames in a row is dropped (false
        positives die quickly instead of lingering T frames).
    gate_chi2: gate on the squared Mahalanobis distance (9.21 = 99% for 2 degrees of freedom).
    max_gate_m: and never associate farther than this, however uncertain a track has become.
    meas_std: position noise of a person detection (depth noise, box jitter).
    static_meas_std: position noise of a static hazard's detection: larger, because the part of
        a big object (escalator, staircase) nearest the camera moves as the robot moves.
    range_noise_rel: with detection ranges given to `step`, each detection's noise grows by this
        share of its range (see `measurement_std`), and so do its gate and max_gate_m; ranges
        count up to range_noise_cap_m (a depth camera's reach: a far floor-plane estimate must
        not open a gate over half the map).
    """

    dt_s: float = 1.0 / 15.0
    max_unseen: int = 60
    confirm_hits: int = 3
    tentative_max_unseen: int = 3
    gate_chi2: float = 9.21
    max_gate_m: float = 1.5
    moving_classes: tuple[str, ...] = MOVING_CLASSES
    accel_std: float = 2.0
    drift_std: float = 0.02
    meas_std: float = 0.1
    static_meas_std: float = 0.35
    init_vel_std: float = 1.5
    range_noise_rel: float = 0.08
    range_noise_cap_m: float = 10.0

    def measurement_std(self, moving: np.ndarray, ranges: np.ndarray | None) -> np.ndarray:
        """Per detection position noise (metres, 1 sigma): the class's base noise plus
        range_noise_rel of its range from the camera, because depth noise, box jitter and the
        choice of depth layer all grow with distance. Unknown range (None / NaN): base only."""
        base = np.where(moving, self.meas_std, self.static_meas_std)
        if ranges is None:
            return base
        r = np.asarray(ranges, float).reshape(-1)
        r = np.clip(np.where(np.isfinite(r), r, 0.0), 0.0, self.range_noise_cap_m)
        return base + self.range_noise_rel * r

    def models(self) -> tuple[MotionModel, MotionModel]:
        """(moving, static) motion models."""
        mv = constant_velocity_model(self.dt_s, self.accel_std, self.meas_std, self.meas_std, self.init_vel_std)
        st = static_model(self.drift_std, self.static_meas_std, self.static_meas_std)
        return mv, st


@dataclass(frozen=True)
class Track:
    """A track as the map and UI see it (positions in the map frame, metres / metres per second)."""

    id: int
    class_name: str
    x: float
    y: float
    vx: float
    vy: float
    confirmed: bool
    hits: int
    unseen: int
    cov_xy: tuple[float, float, float, float]


class _Group:
    """The tracks of one motion model: a BatchKalman plus per-track bookkeeping arrays."""

    def __init__(self, model: MotionModel) -> None:
        self.kf = BatchKalman(model)
        self.ids = np.zeros(0, np.int64)
        self.cls = np.zeros(0, np.int64)
        self.hits = np.zeros(0, np.int64)
        self.unseen = np.zeros(0, np.int64)
        self.confirmed = np.zeros(0, bool)

    def __len__(self) -> int:
        return len(self.ids)

    def add(self, ids: np.ndarray, cls: np.ndarray, z: np.ndarray, confirmed: bool) -> None:
        self.kf.add(z)
        self.ids = np.concatenate([self.ids, ids])
        self.cls = np.concatenate([self.cls, cls])
        self.hits = np.concatenate([self.hits, np.ones(len(ids), np.int64)])
        self.unseen = np.concatenate([self.unseen, np.zeros(len(ids), np.int64)])
        self.confirmed = np.concatenate([self.confirmed, np.full(len(ids), confirmed)])

    def keep(self, mask: np.ndarray) -> None:
        self.kf.keep(mask)
        for name in ("ids", "cls", "hits", "unseen", "confirmed"):
            setattr(self, name, getattr(self, name)[mask])


@dataclass
class StepResult:
    """What one frame did: for each detection the track id it went to (new or existing)."""

    det_track_ids: np.ndarray
    matched: int
    started: int
    dropped: int


class Tracker:
    """Tracks hazards and people across frames in the map frame.

    `step(positions, classes)` takes one frame's detections (map-frame x, y and class names)
    and returns which track each detection joined; `tracks()` lists the current tracks.
    """

    def __init__(self, settings: TrackerSettings | None = None) -> None:
        self.settings = settings or TrackerSettings()
        mv, st = self.settings.models()
        self._groups = (_Group(mv), _Group(st))  # moving, static
        self._class_names: list[str] = []
        self._class_index: dict[str, int] = {}
        self._next_id = 1
        self.frame = 0

    def _cls_ids(self, classes: Sequence[str]) -> np.ndarray:
        out = np.empty(len(classes), np.int64)
        for i, c in enumerate(classes):
            j = self._class_index.get(c)
            if j is None:
                j = self._class_index[c] = len(self._class_names)
                self._class_names.append(c)
            out[i] = j
        return out

    def step(self, positions: np.ndarray, classes: Sequence[str], ranges: np.ndarray | None = None) -> StepResult:
        """Advance one frame with detections `positions` (M, 2) of `classes` (M names).

        `ranges` (M,), optional: each detection's distance from the camera (metres; NaN =
        unknown). A far detection is noisier; with ranges its measurement noise and gate grow
        with distance (TrackerSettings.measurement_std), so a far hazard's wandering estimate
        stays one track instead of fragmenting. Without ranges every detection has its
        class's fixed noise (the textbook filter, as filterpy computes it)."""
        s = self.settings
        z = np.asarray(positions, float).reshape(-1, 2) if np.size(positions) else np.zeros((0, 2))
        if len(classes) != len(z):
            raise TrackingError(f"{len(z)} detection positions but {len(classes)} class names")
        if not np.all(np.isfinite(z)):
            raise TrackingError("detection positions contain NaN or infinite values")
        if ranges is not None and np.size(ranges) != len(z):
            raise TrackingError(f"{len(z)} detection positions but {np.size(ranges)} ranges")
        self.frame += 1
        det_cls = self._cls_ids(classes)
        moving_cls = {self._class_index[c] for c in s.moving_classes if c in self._class_index}
        det_moving = np.isin(det_cls, list(moving_cls)) if moving_cls else np.zeros(len(z), bool)

        for g in self._groups:
            g.kf.predict()
        std = gate_m = None
        if ranges is not None:
            std = s.measurement_std(det_moving, ranges)
            gate_m = s.max_gate_m + 3 * (std - s.measurement_std(det_moving, None))

        det_track = np.zeros(len(z), np.int64)
        det_done = np.zeros(len(z), bool)
        matched = 0
        for gi, g in enumerate(self._groups):
            if len(g) == 0:
                continue
            want = det_moving if gi == 0 else ~det_moving
            didx = np.flatnonzero(want)
            t_hit = np.zeros(len(g), bool)
            if len(didx):
                ti, dj = self._associate(g, z[didx], det_cls[didx], None if std is None else std[didx],
                                         None if gate_m is None else gate_m[didx])
                dj = didx[dj]
                r = None if std is None else std[dj, None, None] ** 2 * np.eye(2)
                g.kf.update(ti, z[dj], r)
                t_hit[ti] = True
                det_track[dj] = g.ids[ti]
                det_done[dj] = True
                matched += len(ti)
            g.hits[t_hit] += 1
            g.unseen[t_hit] = 0
            g.unseen[~t_hit] += 1
            g.confirmed |= g.hits >= s.confirm_hits

        dropped = 0
        for g in self._groups:
            alive = np.where(g.confirmed, g.unseen < s.max_unseen, g.unseen < s.tentative_max_unseen)
            dropped += int((~alive).sum())
            if not alive.all():
                g.keep(alive)

        new = np.flatnonzero(~det_done)
        if len(new):
            ids = np.arange(self._next_id, self._next_id + len(new))
            self._next_id += len(new)
            det_track[new] = ids
            confirmed = s.confirm_hits <= 1
            for gi, g in enumerate(self._groups):
                sel = det_moving[new] if gi == 0 else ~det_moving[new]
                if sel.any():
                    g.add(ids[sel], det_cls[new][sel], z[new][sel], confirmed)
        return StepResult(det_track, matched, len(new), dropped)

    def _associate(self, g: _Group, z: np.ndarray, zc: np.ndarray, std: np.ndarray | None = None,
                   gate_m: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Gated Hungarian assignment of detections z (classes zc; optional per-detection noise
        std and distance gate gate_m) to group g's tracks, per class."""
        s = self.settings
        pos = g.kf.positions()
        dx = z[None, :, 0] - pos[:, 0, None]  # (T, D)
        dy = z[None, :, 1] - pos[:, 1, None]
        max_gate2 = s.max_gate_m**2
        if std is None:
            cov = g.kf.innovation_cov()
            s_inv = _inv2(cov)
            a, bc, d = s_inv[:, 0, 0, None], (s_inv[:, 0, 1] + s_inv[:, 1, 0])[:, None], s_inv[:, 1, 1, None]
            m2 = a * dx * dx + bc * dx * dy + d * dy * dy  # squared Mahalanobis, written out
            logdet = np.log(cov[:, 0, 0] * cov[:, 1, 1] - cov[:, 0, 1] * cov[:, 1, 0])[:, None]
        else:
            # S = H P H' + R_d differs per (track, detection) pair: closed-form 2x2 inverse
            hph = g.kf.innovation_cov() - g.kf.model.R
            r2 = (std**2)[None, :]
            a_, d_ = hph[:, 0, 0, None] + r2, hph[:, 1, 1, None] + r2
            b_ = 0.5 * (hph[:, 0, 1] + hph[:, 1, 0])[:, None]
            det = a_ * d_ - b_ * b_
            m2 = (d_ * dx * dx - 2 * b_ * dx * dy + a_ * dy * dy) / det
            logdet = np.log(det)
            max_gate2 = (np.asarray(gate_m, float) ** 2)[None, :]
        # Cost is the negative log-likelihood, not m2 alone: an uncertain track (long occluded)
        # would otherwise steal a certain track's detection just because its gate is wide.
        e2 = dx * dx + dy * dy
        ok = (m2 <= s.gate_chi2) & (e2 <= max_gate2) & (g.cls[:, None] == zc[None, :])
        t_out, d_out = [], []
        for c in np.unique(zc):
            ti = np.flatnonzero(g.cls == c)
            di = np.flatnonzero(zc == c)
            if len(ti) == 0:
                continue
            sub_ok = ok[np.ix_(ti, di)]
            if not sub_ok.any():
                continue
            # Only rows/columns with at least one feasible pair take part: fewer, smaller solves.
            rows = np.flatnonzero(sub_ok.any(axis=1))
            cols = np.flatnonzero(sub_ok.any(axis=0))
            ti, di, sub_ok = ti[rows], di[cols], sub_ok[np.ix_(rows, cols)]
            lg = logdet[ti] if logdet.shape[1] == 1 else logdet[np.ix_(ti, di)]
            cost = np.where(sub_ok, m2[np.ix_(ti, di)] + lg, 1e9)
            r, k = linear_sum_assignment(cost)
            good = sub_ok[r, k]
            t_out.append(ti[r[good]])
            d_out.append(di[k[good]])
        if not t_out:
            return np.zeros(0, np.intp), np.zeros(0, np.intp)
        return np.concatenate(t_out), np.concatenate(d_out)

    def tracks(self, confirmed_only: bool = True) -> list[Track]:
        """Current tracks (confirmed ones by default), as plain records."""
        out: list[Track] = []
        for gi, g in enumerate(self._groups):
            x, p = g.kf.x, g.kf.P
            for i in range(len(g)):
                if confirmed_only and not g.confirmed[i]:
                    continue
                vx, vy = (float(x[i, 2]), float(x[i, 3])) if gi == 0 else (0.0, 0.0)
                out.append(Track(
                    int(g.ids[i]), self._class_names[int(g.cls[i])], float(x[i, 0]), float(x[i, 1]),
                    vx, vy, bool(g.confirmed[i]), int(g.hits[i]), int(g.unseen[i]),
                    (float(p[i, 0, 0]), float(p[i, 0, 1]), float(p[i, 1, 0]), float(p[i, 1, 1])),
                ))
        out.sort(key=lambda t: t.id)
        return out

    def __len__(self) -> int:
        return sum(len(g) for g in self._groups)
