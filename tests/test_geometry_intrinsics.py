"""Intrinsics from the store, ROS CameraInfo (dict, message-like, real bag) and JSON files."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from inference.camera import Intrinsics
from inference.intrinsics_io import (
    IntrinsicsError,
    from_camera_info,
    from_json_dict,
    from_store,
    load_intrinsics_json,
)
from tests.conftest import REALDATA, needs_shared

K = [615.2, 0.0, 321.5, 0.0, 614.8, 238.9, 0.0, 0.0, 1.0]


def test_store_round_trip_and_json_text() -> None:
    intr = Intrinsics(600.0, 601.0, 320.0, 240.0, 640, 480, (0.1, -0.2, 0.0, 0.0, 0.01))
    assert from_store(intr.to_dict()) == intr
    assert from_store(json.dumps(intr.to_dict())) == intr


def test_store_errors_name_the_field() -> None:
    d = Intrinsics.d435i().to_dict()
    del d["fy"]
    with pytest.raises(IntrinsicsError, match="'fy' missing"):
        from_store(d)
    with pytest.raises(IntrinsicsError, match="'fx' must be > 0"):
        from_store({**Intrinsics.d435i().to_dict(), "fx": 0})
    with pytest.raises(IntrinsicsError, match="no intrinsics"):
        from_store(None)


def test_camera_info_ros1_dict_and_ros2_object() -> None:
    ros1 = {"K": K, "D": [0.1, -0.25, 0.001, 0.0, 0.05], "width": 640, "height": 480}
    i1 = from_camera_info(ros1)
    assert (i1.fx, i1.fy, i1.cx, i1.cy, i1.width, i1.height) == (615.2, 614.8, 321.5, 238.9, 640, 480)
    assert i1.distortion == (0.1, -0.25, 0.001, 0.0, 0.05)
    ros2 = SimpleNamespace(k=K, d=[], width=640, height=480, distortion_model="plumb_bob")
    assert from_camera_info(ros2).fx == 615.2
    with pytest.raises(IntrinsicsError, match="all zeros"):
        from_camera_info({"K": [0.0] * 9, "width": 640, "height": 480})
    with pytest.raises(IntrinsicsError, match="9 values"):
        from_camera_info({"K": [1.0] * 4, "width": 640, "height": 480})


def test_realsense_and_open3d_json(tmp_path) -> None:
    rs = {"color": {"width": 640, "height": 480, "fx": 611.1, "fy": 610.9, "ppx": 318.0,
                    "ppy": 244.2, "model": "inverse_brown_conrady", "coeffs": [0, 0, 0, 0, 0]}}
    p = tmp_path / "rs.json"
    p.write_text(json.dumps(rs))
    i = load_intrinsics_json(p)
    assert (i.fx, i.cx, i.cy) == (611.1, 318.0, 244.2)
    o3d = {"width": 640, "height": 480, "intrinsic_matrix": [500, 0, 0, 0, 501, 0, 300, 200, 1]}
    j = from_json_dict(o3d)
    assert (j.fx, j.fy, j.cx, j.cy) == (500, 501, 300, 200)
    with pytest.raises(IntrinsicsError, match="ppy"):
        from_json_dict({"fx": 1, "fy": 1, "ppx": 1, "width": 2, "height": 2})
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(IntrinsicsError, match="bad.json: invalid JSON"):
        load_intrinsics_json(bad)


@needs_shared
def test_real_open3d_primesense_file() -> None:
    i = load_intrinsics_json(REALDATA / "rgbd/open3d_testdata/camera_primesense.json")
    assert (i.fx, i.fy, i.cx, i.cy, i.width, i.height) == (525.0, 525.0, 319.5, 239.5, 640, 480)


@needs_shared
def test_real_bag_camera_info() -> None:
    bag = REALDATA / "bags/fiducials/aruco_images.bag"
    if not bag.is_file():
        pytest.skip(f"{bag} not present")
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.msgtype.endswith("CameraInfo")]
        conn, _, raw = next(reader.messages(connections=conns))
        msg = reader.deserialize(raw, conn.msgtype)
    i = from_camera_info(msg)
    assert (i.width, i.height) == (1280, 960)
    assert abs(i.fx - 1014.3) < 0.1 and abs(i.cy - 469.6) < 0.1
    assert len(i.distortion) == 5 and abs(i.distortion[0] - 0.157) < 1e-3
