"""The Live map's data side, headless: the simulated drive steps and yields frames, a bag
replay reads a small synthetic bag in order and loops, the live run steps a source in its
thread, and a pipeline result becomes a `LiveView` (hazards nearest first, the camera posed)."""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import pytest

from app.ros.synthetic_bag import BagSpec, frame_depth_mm, frame_rgb, pose_at, write_bag


# ---- the simulated drive ----------------------------------------------------------------------
def test_sim_drive_steps_and_moves_toward_its_goal():
    from app.live.sim_drive import SimDrive

    drive = SimDrive(seed=0, fps=10.0, camera=False)
    f = drive.frame()
    assert f.rgb is None and f.pose == drive.pose  # no camera: truth only
    assert {t["class_name"] for t in f.truth} >= {h["class_name"] for h in drive.static_hazards}
    start = np.array(drive.pose[:2])
    d0 = np.hypot(*(start - drive.goal))
    results = [drive.step() for _ in range(10)]
    assert all(not r.errors for r in results), [r.errors for r in results]
    assert drive.t == pytest.approx(10 * drive.dt)
    assert len(results[-1].path) >= 2 and results[-1].zone in ("green", "yellow", "red")
    assert np.hypot(*(np.array(drive.pose[:2]) - drive.goal)) < d0  # it drove toward the goal
    drive.set_goal(*start)
    assert drive.goal == tuple(start)


def test_sim_drive_camera_frame_has_the_picture_and_truth_boxes():
    from app.live.sim_drive import SimDrive

    drive = SimDrive(seed=0, fps=10.0, camera=True)
    f = drive.frame()
    assert f.rgb.shape == (480, 640, 3) and f.depth.shape == (480, 640)
    assert f.intrinsics is not None and f.mount is not None and f.stixels is not None
    assert drive.k == 1  # each rendered frame gets its own key
    boxes = [t["box"] for t in f.truth if t["box"] is not None]
    assert all(0 <= b[0] < b[2] and 0 <= b[1] < b[3] for b in boxes)


# ---- the bag replay ---------------------------------------------------------------------------
def test_bag_replay_reads_the_bag_in_order_and_loops(tmp_path):
    from app.live.bag_replay import BagReplay

    spec = BagSpec(frames=4, hz=10.0)
    replay = BagReplay(str(write_bag(tmp_path / "r.bag", spec)))
    assert replay.grid.data.shape == (400, 400) and not replay.grid.data.any()  # an empty floor
    replay.speed = 1e-3  # a slow playback clock: no frame is due to drop on a busy machine
    frames = [replay.frame() for _ in range(6)]
    for k, f in enumerate(frames):
        i = k % 4  # the 5th frame is the first again: the replay loops
        np.testing.assert_array_equal(f.rgb, frame_rgb(i, spec.width, spec.height))
        np.testing.assert_array_equal(f.depth, frame_depth_mm(i, spec.width, spec.height))
        assert f.pose == pytest.approx(pose_at(i))
        assert f.intrinsics is not None and f.intrinsics.width == spec.width
        assert not f.mount_known  # no /tf_static and no --camera-*: the default mount, said so
    assert frames[4].t == frames[0].t
    assert replay.frames_read == 6 and replay.dropped == 0
    assert 0.05 < replay.dt < 0.2  # follows the bag's own 10 Hz
    res = replay.step()
    assert not res.errors and res.detection_source != "ground truth"
    assert res.hazards == []  # no active model, and a bag has no ground truth


# ---- the live run -----------------------------------------------------------------------------
class _Recorder:
    """A LiveRun that keeps what a page would draw."""

    @staticmethod
    def make(store, **kw):
        from app.live.run import LiveRun

        class Run(LiveRun):
            def on_source(self, drive):
                self.sources.append(drive)

            def show(self, res):
                self.shown.append(res)

        r = Run(lambda: store, **kw)
        r.sources, r.shown = [], []
        return r


def _wait(cond, timeout=60.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.02)
    raise AssertionError("timed out")


def test_live_run_steps_a_bag_in_its_thread_and_sends_a_frame(tmp_path, store):
    bag = write_bag(tmp_path / "r.bag", BagSpec(frames=5, hz=50.0))
    run = _Recorder.make(store, bag=str(bag), fps=50.0)
    assert run.send_frame_to_dataset() is None  # nothing yet
    run.start()
    try:
        _wait(lambda: run.updates >= 3)
        run.playing.clear()
        time.sleep(0.2)
        n = run.updates
        time.sleep(0.3)
        assert run.updates <= n + 1  # paused
    finally:
        run.stop()
    assert run.sources == [run.drive] and len(run.shown) == run.updates
    assert len(run.trail) == run.updates and run.last is run.shown[-1]
    assert "source: ROS bag" in run.status and "Zone:" in run.status
    assert run.set_goal(1.0, 2.0) and run.drive.goal == (1.0, 2.0)
    iid = run.send_frame_to_dataset()
    row = store.images.get(iid)
    assert row["flagged"] and row["pose"] is not None


def test_live_run_says_why_its_source_did_not_start(tmp_path, store):
    run = _Recorder.make(store, bag=str(tmp_path / "missing.bag"))
    run.start()
    try:
        _wait(lambda: run.error != "")
    finally:
        run.stop()
    assert run.status.startswith("Live map unavailable") and run.drive is None
    assert not run.set_goal(0.0, 0.0)


# ---- the view ---------------------------------------------------------------------------------
def test_live_view_orders_hazards_and_carries_the_picture():
    from app.live.view import N_LABELS, live_view
    from app.pipeline import Frame, FrameResult
    from inference.camera import CameraMount, Intrinsics
    from maps.hazard_layer import Hazard

    src = SimpleNamespace(pose=(0.0, 0.0, 0.0), goal=(5.0, 5.0),
                          colours={"person": (1, 2, 3)})
    hz = [Hazard("person", float(d), 0.0, 0.0) for d in (9, 1, 5, 3, 7, 2, 8, 4, 6, 10)]
    intr = Intrinsics(fx=500.0, fy=500.0, cx=320.0, cy=240.0, width=640, height=480)
    rgb = np.zeros((480, 640, 3), np.uint8)
    det = {"class_name": "person", "box": [10.0, 20.0, 30.0, 40.0], "score": 0.9}
    res = FrameResult(frame=Frame(t=0.0, pose=src.pose, rgb=rgb, intrinsics=intr,
                                  mount=CameraMount()),
                      detections=[det, {**det, "class_name": "ghost"}], hazards=hz,
                      stixel_rows=[None, 100])
    v = live_view(src, [(0.0, 0.0), (0.1, 0.0)], res)
    assert v.hazard_xy[:, 0].tolist() == sorted(h.x for h in hz)
    assert v.hazard_labels == [f"person {d:.1f} m" for d in range(1, N_LABELS + 1)]
    assert v.hazard_colours.tolist() == [[1, 2, 3]] * len(hz)
    assert v.trail.shape == (2, 2) and v.goal == (5.0, 5.0)
    assert v.frame_rgb is rgb and v.stixel_rows == [None, 100]
    assert v.frame_boxes[0] == {"x1": 10.0, "y1": 20.0, "x2": 30.0, "y2": 40.0, "label": "person"}
    assert v.frame_box_colours == [(1, 2, 3), (255, 255, 255)]  # an unknown class: white
    assert v.camera_aspect == pytest.approx(4 / 3)
    assert v.camera_fov == pytest.approx(2 * np.arctan(240 / 500))


def _quat_matrix(q):
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def test_rotation_wxyz_round_trips_every_branch():
    from app.live.view import rotation_wxyz

    rng = np.random.default_rng(0)
    mats = [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0]),
            np.eye(3)]
    for _ in range(50):
        q = rng.normal(size=4)
        mats.append(_quat_matrix(q / np.linalg.norm(q)))
    for m in mats:
        q = rotation_wxyz(m)
        assert np.linalg.norm(q) == pytest.approx(1.0) and q[0] >= 0
        np.testing.assert_allclose(_quat_matrix(q), m, atol=1e-9)


def test_camera_pose_puts_the_optical_frame_on_the_robot():
    from app.live.view import camera_pose
    from inference.camera import CameraMount

    mount = CameraMount(height=0.5, pitch=0.0, forward=0.2)
    q, pos = camera_pose((1.0, 2.0, np.pi / 2), mount)
    assert pos == pytest.approx((1.0, 2.2, 0.5))  # 0.2 m ahead of a robot facing +y
    r = _quat_matrix(q)
    np.testing.assert_allclose(r[:, 2], [0.0, 1.0, 0.0], atol=1e-9)  # optical z: looking ahead
    np.testing.assert_allclose(r[:, 1], [0.0, 0.0, -1.0], atol=1e-9)  # optical y: down
