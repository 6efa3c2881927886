"""Tracker scenarios on scripted trajectories: people crossing under occlusion, dropping after
T unseen frames, tentative tracks, class gating and static obstacles."""

from __future__ import annotations

import numpy as np
import pytest

from inference.tracking import Tracker, TrackerSettings, TrackingError

DT = 1 / 15


def test_two_people_crossing_with_occlusion_keep_their_ids() -> None:
    """A walks (0, 0) -> (6, 6), B walks (0, 6) -> (6, 0) at 1.2 m/s (paths cross at (3, 3));
    A is occluded for 10 frames just before the crossing. Bound: every confirmed estimate within
    0.25 m of the truth when seen, within 0.35 m while predicted through the occlusion."""
    rng = np.random.default_rng(7)
    speed = 1.2
    n = int(6 * np.sqrt(2) / speed / DT)
    tr = Tracker(TrackerSettings(dt_s=DT))
    d = np.array([1.0, 1.0]) / np.sqrt(2)
    e = np.array([1.0, -1.0]) / np.sqrt(2)
    mid = n // 2
    occluded = range(mid - 8, mid + 2)
    ids_a, ids_b, err_seen, err_occ = set(), set(), [], []
    for k in range(n):
        a = d * speed * DT * k
        b = np.array([0.0, 6.0]) + e * speed * DT * k
        dets, truth = [], []
        if k not in occluded:
            dets.append(a + rng.normal(0, 0.05, 2))
            truth.append("a")
        dets.append(b + rng.normal(0, 0.05, 2))
        truth.append("b")
        res = tr.step(np.array(dets), ["person"] * len(dets))
        for tid, who in zip(res.det_track_ids, truth, strict=True):
            if k > 5:
                (ids_a if who == "a" else ids_b).add(int(tid))
        if k > 5:
            for t in tr.tracks():
                pos = np.array([t.x, t.y])
                ea, eb = np.linalg.norm(pos - a), np.linalg.norm(pos - b)
                if t.id in ids_a:
                    (err_occ if k in occluded else err_seen).append(ea)
                else:
                    err_seen.append(eb)
    assert len(ids_a) == 1 and len(ids_b) == 1 and ids_a != ids_b  # no identity switch
    assert max(err_seen) < 0.25
    assert len(err_occ) == len(occluded) and max(err_occ) < 0.35
    ta = next(t for t in tr.tracks() if t.id in ids_a)
    assert np.hypot(ta.vx, ta.vy) == pytest.approx(speed, abs=0.2)


def test_track_dropped_after_t_unseen_frames() -> None:
    tr = Tracker(TrackerSettings(max_unseen=60, confirm_hits=3))
    for _ in range(5):
        tr.step(np.array([[2.0, 1.0]]), ["staircase"])
    assert len(tr.tracks()) == 1
    for k in range(1, 61):
        tr.step(np.zeros((0, 2)), [])
        assert len(tr.tracks()) == (1 if k < 60 else 0), k


def test_tentative_until_k_hits_and_false_positive_dies_fast() -> None:
    tr = Tracker(TrackerSettings(confirm_hits=3, tentative_max_unseen=2))
    tr.step(np.array([[1.0, 1.0], [5.0, 5.0]]), ["person", "glass_door"])
    tr.step(np.array([[1.0, 1.0]]), ["person"])
    assert tr.tracks() == [] and len(tr.tracks(confirmed_only=False)) == 2
    tr.step(np.array([[1.0, 1.0]]), ["person"])
    assert [t.class_name for t in tr.tracks()] == ["person"]
    assert len(tr) == 1  # the glass door seen once was dropped after 2 misses


def test_class_gating_and_static_smoothing() -> None:
    rng = np.random.default_rng(3)
    tr = Tracker()
    truth = np.array([4.0, -2.0])
    raw_err = []
    for _ in range(50):
        z = truth + rng.normal(0, 0.05, 2)
        raw_err.append(np.linalg.norm(z - truth))
        res = tr.step(np.stack([z, z]), ["elevator", "person"])
        assert res.det_track_ids[0] != res.det_track_ids[1]  # same place, different classes

    assert sorted(t.class_name for t in tr.tracks()) == ["elevator", "person"]
    el = next(t for t in tr.tracks() if t.class_name == "elevator")
    assert (el.vx, el.vy) == (0.0, 0.0)  # static model has no velocity
    assert np.linalg.norm([el.x - truth[0], el.y - truth[1]]) < 0.5 * np.mean(raw_err)


def test_far_detection_starts_a_new_track() -> None:
    tr = Tracker(TrackerSettings(confirm_hits=1))
    r1 = tr.step(np.array([[0.0, 0.0]]), ["person"])
    r2 = tr.step(np.array([[3.0, 0.0]]), ["person"])  # 45 m/s would be needed: not the same one
    assert r1.det_track_ids[0] != r2.det_track_ids[0]
    with pytest.raises(TrackingError, match="2 detection positions but 1 class"):
        tr.step(np.zeros((2, 2)), ["person"])


def test_far_static_hazard_with_range_noise_stays_one_track() -> None:
    """A staircase 8 m away whose estimate wanders as the robot moves (its nearest part
    slides by +-0.5 m, depth noise 0.2 m, and one frame in three the estimate lands on another
    depth layer 1.3 m nearer, as seen in the simulated runs), and a near one 1.5 m away with
    0.05 m noise. Given the ranges, each stays one track; without them the far one fragments
    (the fixed gate is tuned for near detections)."""
    rng = np.random.default_rng(11)
    far, near = np.array([8.0, 1.0]), np.array([1.5, -0.5])
    runs = {}
    for with_ranges in (True, False):
        tr = Tracker(TrackerSettings(dt_s=0.1))
        ids: dict[str, set] = {"far": set(), "near": set()}
        for k in range(120):
            slide = 0.5 * np.sin(k / 15.0) * np.array([0.3, 1.0])
            flip = np.array([-1.3, 0.0]) if rng.random() < 1 / 3 else np.zeros(2)
            z = np.stack([far + slide + flip + rng.normal(0, 0.2, 2), near + rng.normal(0, 0.05, 2)])
            ranges = np.array([8.0, 1.5]) if with_ranges else None
            res = tr.step(z, ["staircase", "staircase"], ranges)
            ids["far"].add(int(res.det_track_ids[0]))
            ids["near"].add(int(res.det_track_ids[1]))
        runs[with_ranges] = ids
        if with_ranges:
            t_far = min((t for t in tr.tracks() if t.id in ids["far"]), key=lambda t: t.id)
            assert np.hypot(t_far.x - far[0], t_far.y - far[1]) < 1.0
    assert len(runs[True]["far"]) == 1 and len(runs[True]["near"]) == 1
    assert len(runs[False]["far"]) > 1  # what the range-blind gate does
    with pytest.raises(TrackingError, match="ranges"):
        Tracker().step(np.zeros((2, 2)), ["a", "b"], np.ones(3))
