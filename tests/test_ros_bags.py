"""Bags in: real ROS 1 / ROS 2 bags written with rosbags, then read, paired and imported."""

from __future__ import annotations

import numpy as np
import pytest

from app.ros.bag_import import import_bag
from app.ros.bagfile import BagError, bag_info
from app.ros.frames import FrameOptions, TopicMap, iter_frames
from app.ros.synthetic_bag import BagSpec, frame_depth_mm, frame_rgb, pose_at, write_bag
from tests.conftest import REALDATA, needs_shared


@pytest.mark.parametrize("ros2", [False, True])
@pytest.mark.parametrize("compressed", [False, True])
def test_frames_pair_depth_pose_and_intrinsics(tmp_path, ros2, compressed):
    spec = BagSpec(frames=5, compressed=compressed, depth="32FC1" if ros2 else "16UC1")
    bag = write_bag(tmp_path / ("b2" if ros2 else "b.bag"), spec, ros2=ros2)
    frames = list(iter_frames(bag))
    assert [f.index for f in frames] == list(range(5))
    for i, f in enumerate(frames):
        np.testing.assert_array_equal(f.rgb, frame_rgb(i, spec.width, spec.height))
        np.testing.assert_array_equal(f.depth_mm, frame_depth_mm(i, spec.width, spec.height))
        assert f.intrinsics is not None and f.intrinsics.fx == 60.0
        assert f.pose == pytest.approx(pose_at(i))
        assert f.time == pytest.approx(spec.t0 + i / spec.hz)
        assert (f.encoded is not None) == compressed


def test_pose_from_tf_when_no_odometry(tmp_path):
    bag = write_bag(tmp_path / "tf.bag", BagSpec(frames=4, odometry=False, tf=True))
    poses = [f.pose for f in iter_frames(bag)]
    assert poses == [pytest.approx(pose_at(i)) for i in range(4)]


def test_sparse_camera_info_uses_latest_before(tmp_path):
    bag = write_bag(tmp_path / "ci.bag", BagSpec(frames=6, camera_info_every=3))
    assert all(f.intrinsics is not None for f in iter_frames(bag))


def test_sampling_every_and_hz(tmp_path):
    # the bag starts with a CameraInfo 0.2 s before frame 0, so frame i is at 0.2 + 0.1 i s
    bag = write_bag(tmp_path / "s.bag", BagSpec(frames=10, hz=10.0))
    assert [f.index for f in iter_frames(bag, options=FrameOptions(every=3))] == [0, 3, 6, 9]
    assert [f.index for f in iter_frames(bag, options=FrameOptions(hz=4.0))] == [0, 3, 6, 9]
    assert [f.index for f in iter_frames(bag, options=FrameOptions(start=0.45, end=0.75))] == [3, 4, 5]


def test_info_lists_topics(tmp_path):
    bag = write_bag(tmp_path / "i.bag", BagSpec(frames=3, grid=True))
    info = bag_info(bag)
    topics = {t["topic"]: t for t in info["topics"]}
    assert topics["/camera/color/image_raw"]["count"] == 3
    assert topics["/map"]["type"] == "nav_msgs/msg/OccupancyGrid"
    assert info["duration_s"] > 0.2


def test_import_into_store_is_idempotent(tmp_path, store):
    bag = write_bag(tmp_path / "imp.bag", BagSpec(frames=4))
    counts = import_bag(store, bag)
    assert counts["frames"] == 4 and counts["new"] == 4 and counts["with_depth"] == 4
    again = import_bag(store, bag)
    assert again["frames"] == 4 and again["new"] == 0
    assert store.images.count() == 4
    img = store.images.find()[0]
    row = store.images.get(img["id"])
    assert row["source"] == "bag" and row["intrinsics"]["fx"] == 60.0
    depth = store.images.load_depth(img["id"])
    assert depth is not None and depth.dtype == np.uint16


def test_truncated_bag_imports_nothing(tmp_path, store):
    bag = write_bag(tmp_path / "t.bag", BagSpec(frames=6))
    data = bag.read_bytes()
    bad = tmp_path / "trunc.bag"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(BagError, match="trunc.bag"):
        import_bag(store, bad)
    assert store.images.count() == 0
    assert not [p for p in store.media_dir.glob("??/*")]


def test_unknown_topic_override_is_refused(tmp_path):
    bag = write_bag(tmp_path / "o.bag", BagSpec(frames=2))
    with pytest.raises(BagError, match="/nope"):
        list(iter_frames(bag, TopicMap(color="/nope")))


def test_not_a_bag_is_refused_naming_it(tmp_path):
    bogus = tmp_path / "notes.bag"
    bogus.write_text("this is not a bag")
    with pytest.raises(BagError, match="notes.bag"):
        bag_info(bogus)


@needs_shared
def test_real_raspicam_bag_imports_with_intrinsics(store):
    bag = REALDATA / "bags" / "fiducials" / "aruco_images.bag"
    counts = import_bag(store, bag)
    assert counts["frames"] == 1 and counts["with_intrinsics"] == 1
    row = store.images.get(store.images.find()[0]["id"])
    assert (row["width"], row["height"]) == (1280, 960)
    assert row["intrinsics"]["fx"] == pytest.approx(1014.3, abs=0.1)


@needs_shared
def test_real_bag_without_images_says_so():
    with pytest.raises(BagError, match="no colour image topic"):
        list(iter_frames(REALDATA / "bags" / "embag" / "test.bag"))


def test_export_results_writes_mcap_markers_and_zones(tmp_path, store):
    from rosbags.highlevel import AnyReader

    from app.ros.results_export import export_results

    img = store.images.add(frame_rgb(1, 64, 48), source="bag", capture_time=1234.5)
    run = store.runs.add(None, "detect", name="t")
    store.detections.add(run, img, [
        {"class_name": "person", "x1": 1, "y1": 2, "x2": 30, "y2": 40, "score": 0.9},
        {"class_name": "staircase", "x1": 5, "y1": 5, "x2": 20, "y2": 20, "score": 0.8},
    ])
    d0, d1 = store.detections.of_run(run)
    store.detections.update(d0["id"], distance_m=0.4, x=0.1, y=0.2, z=0.4, zone="red")
    store.detections.update(d1["id"], zone="green")  # no 3D position: no marker, zone still counts
    counts = export_results(store, run, tmp_path / "out")
    assert counts == {"images": 1, "detections": 2, "markers": 2, "path": str(tmp_path / "out")}
    assert list((tmp_path / "out").glob("*.mcap"))
    with AnyReader([tmp_path / "out"]) as r:
        msgs = {c.topic: r.deserialize(raw, c.msgtype) for c, _t, raw in r.messages()}
    markers = msgs["/hazardnav/hazards"].markers
    assert [m.type for m in markers] == [2, 9]
    assert markers[0].pose.position.z == pytest.approx(0.4)
    assert markers[1].text == "person 0.40 m"
    assert '"zone": "red"' in msgs["/hazardnav/zone"].data
    with pytest.raises(BagError, match="already exists"):
        export_results(store, run, tmp_path / "out")


def test_replay_drops_frames_when_behind_instead_of_queueing(tmp_path):
    import time

    from app.live.bag_replay import BagReplay

    bag = write_bag(tmp_path / "r.bag", BagSpec(frames=40, hz=30.0))
    replay = BagReplay(str(bag))
    first = replay.frame()
    time.sleep(0.25)  # the pipeline "took" 0.25 s: ~7 recorded frames are already past
    second = replay.frame()
    assert second.t - first.t >= 0.25 - 1 / 30
    assert replay.dropped >= 6
    res = replay.step()  # the full pipeline runs on a replayed frame
    assert res.frame.rgb.shape == (48, 64, 3)


def test_replay_draws_the_bags_own_occupancy_grid(tmp_path):
    from app.live.bag_replay import BagReplay
    from app.ros.frames import read_map

    bag = write_bag(tmp_path / "m.bag", BagSpec(frames=2, grid=True))
    grid = read_map(bag)
    assert (grid.width, grid.height) == (4, 3) and grid.resolution == pytest.approx(0.05)
    assert grid.origin[:2] == (-1.0, -2.0)
    assert grid.data[0].tolist() == [0, 0, 100, -1]  # row 0 = the origin side, as in the msg
    assert BagReplay(str(bag)).grid.data.shape == (3, 4)
    assert read_map(write_bag(tmp_path / "n.bag", BagSpec(frames=1))) is None


def test_colour_only_bag_without_camera_info_or_pose(tmp_path):
    """Only a colour topic: frames still come out, with no intrinsics, depth or pose."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    path = tmp_path / "colour_only.bag"
    with Writer(path) as w:
        c = w.add_connection("/cam/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        for i in range(3):
            stamp = T["builtin_interfaces/msg/Time"](sec=10 + i, nanosec=0)
            msg = T["sensor_msgs/msg/Image"](
                header=T["std_msgs/msg/Header"](seq=i, stamp=stamp, frame_id="cam"), height=4,
                width=5, encoding="bgr8", is_bigendian=0, step=15,
                data=np.full(60, i, np.uint8))
            w.write(c, (10 + i) * 10**9, ts.serialize_ros1(msg, c.msgtype))
    frames = list(iter_frames(path))
    assert [f.index for f in frames] == [0, 1, 2]
    assert all(f.intrinsics is None and f.depth_mm is None and f.pose is None for f in frames)
    assert frames[2].rgb.shape == (4, 5, 3) and int(frames[2].rgb[0, 0, 0]) == 2
