"""Tracking benchmark: 200 tracks x 200 detections per frame.

Ours (inference.tracking.Tracker: batched Kalman filters, vectorised gated costs, Hungarian per
class) against the naive baseline in the same run: one Kalman filter object per track, the cost
matrix filled by a Python double loop over tracks and detections, the same
linear_sum_assignment, updates in a loop. Target: <= 5 ms per frame. `ratio` = ours / baseline.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import linear_sum_assignment

from inference.tracking import Tracker, TrackerSettings

CLASSES = ["person", "staircase", "glass_door", "elevator", "furniture"]


class _NaiveTrack:
    def __init__(self, model, z: np.ndarray, cls: str) -> None:
        self.m, self.cls = model, cls
        self.x = np.zeros(model.dim)
        self.x[:2] = z
        self.P = model.P0.copy()
        self.unseen = 0

    def predict(self) -> None:
        self.x = self.m.F @ self.x
        self.P = self.m.F @ self.P @ self.m.F.T + self.m.Q

    def update(self, z: np.ndarray) -> None:
        h, r = self.m.H, self.m.R
        s = h @ self.P @ h.T + r
        k = self.P @ h.T @ np.linalg.inv(s)
        self.x = self.x + k @ (z - h @ self.x)
        ikh = np.eye(self.m.dim) - k @ h
        self.P = ikh @ self.P @ ikh.T + k @ r @ k.T


class NaiveTracker:
    def __init__(self, settings: TrackerSettings) -> None:
        self.s = settings
        self.mv, self.st = settings.models()
        self.tracks: list[_NaiveTrack] = []

    def step(self, z: np.ndarray, classes: list[str]) -> None:
        for t in self.tracks:
            t.predict()
        cost = np.full((len(self.tracks), len(z)), 1e9)
        for i, t in enumerate(self.tracks):
            h = t.m.H
            s_inv = np.linalg.inv(h @ t.P @ h.T + t.m.R)
            p = h @ t.x
            for j in range(len(z)):
                if classes[j] != t.cls:
                    continue
                d = z[j] - p
                m2 = d @ s_inv @ d
                if m2 <= self.s.gate_chi2:
                    cost[i, j] = m2
        r, c = linear_sum_assignment(cost)
        hit = set()
        used = set()
        for i, j in zip(r, c, strict=True):
            if cost[i, j] < 1e9:
                self.tracks[i].update(z[j])
                self.tracks[i].unseen = 0
                hit.add(i)
                used.add(j)
        for i, t in enumerate(self.tracks):
            if i not in hit:
                t.unseen += 1
        self.tracks = [t for t in self.tracks if t.unseen < self.s.max_unseen]
        for j in range(len(z)):
            if j not in used:
                m = self.mv if classes[j] in self.s.moving_classes else self.st
                self.tracks.append(_NaiveTrack(m, z[j], classes[j]))


def _scene(rng: np.random.Generator, n: int):
    pos = rng.uniform(0, 60, (n, 2))
    vel = np.zeros((n, 2))
    classes = [CLASSES[i % len(CLASSES)] for i in range(n)]
    moving = np.array([c == "person" for c in classes])
    vel[moving] = rng.normal(0, 0.8, (moving.sum(), 2))
    return pos, vel, classes


def run(full: bool = False) -> dict:
    n = 200
    frames = 200 if full else 40
    warm = 5
    settings = TrackerSettings()
    out = {}
    arms = (("ours", lambda: Tracker(settings)), ("ours_ranges", lambda: Tracker(settings)),
            ("baseline", lambda: NaiveTracker(settings)))
    for name, make in arms:
        rng = np.random.default_rng(0)
        pos, vel, classes = _scene(rng, n)
        ranges = np.random.default_rng(1).uniform(0.5, 10.0, n)  # a depth camera's reach
        tr = make()
        times = []
        for f in range(frames + warm):
            pos = pos + vel * settings.dt_s
            z = pos + rng.normal(0, 0.05, pos.shape)
            t0 = time.perf_counter()
            if name == "ours_ranges":  # per-detection noise from range: pairwise innovation covariances
                tr.step(z, classes, ranges)
            else:
                tr.step(z, classes)
            if f >= warm:
                times.append(time.perf_counter() - t0)
        n_tracks = len(tr) if name != "baseline" else len(tr.tracks)
        out[name] = (float(np.median(times)) * 1e3, float(np.min(times)) * 1e3, n_tracks)
    ours, base = out["ours"], out["baseline"]
    print(f"tracking benchmark: {n} tracks x {n} detections per frame, {frames} frames")
    print(f"{'arm':48s} {'median ms':>10s} {'min ms':>8s} {'tracks':>7s}")
    print(f"{'ours: batched Kalman + vectorised gating':48s} {ours[0]:10.3f} {ours[1]:8.3f} {ours[2]:7d}")
    rg = out["ours_ranges"]
    print(f"{'ours, with detection ranges (noise per distance)':48s} {rg[0]:10.3f} {rg[1]:8.3f} {rg[2]:7d}")
    print(f"{'baseline: per-track filters, Python-loop costs':48s} {base[0]:10.3f} {base[1]:8.3f} {base[2]:7d}")
    worst = max(ours[0], rg[0])
    print(f"ratio ours/baseline: {ours[0] / base[0]:.3f}; target ours <= 5 ms: {'met' if worst <= 5 else 'NOT met'}")
    return {
        "tracks": n, "detections": n, "frames": frames,
        "ours_ms": ours[0], "ours_min_ms": ours[1], "ours_tracks_end": ours[2],
        "ours_ranges_ms": rg[0], "ours_ranges_tracks_end": rg[2],
        "baseline": "per-track filters with Python-loop association",
        "baseline_ms": base[0], "baseline_tracks_end": base[2],
        "ratio": ours[0] / base[0], "target_ms": 5.0,
    }
