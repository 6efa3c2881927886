"""Live robot over rosbridge: a protocol-level test against a local rosbridge v2 server."""

from __future__ import annotations

import base64
import json

import cv2
import numpy as np
import pytest

from app.ros.live import RosbridgeSource, parse_url
from tests.rosbridge_server import RosbridgeTestServer


def _stamp(t: float) -> dict:
    return {"header": {"stamp": {"secs": int(t), "nsecs": int((t % 1) * 1e9)}, "frame_id": "cam"}}


def test_bad_url_is_refused():
    with pytest.raises(Exception, match="ws://HOST:9090"):
        parse_url("http://robot")


def test_subscribe_frames_publish_and_reconnect():
    server = RosbridgeTestServer()
    frames = []
    src = RosbridgeSource(f"ws://127.0.0.1:{server.port}", frames.append)
    try:
        src.start(timeout=10)
        t = src.topics
        assert server.wait_for(lambda: {t.color, t.depth, t.camera_info, t.odometry}
                               <= set(server.subscriptions))
        server.publish(t.camera_info, {**_stamp(1.0), "width": 32, "height": 24,
                                       "K": [50, 0, 16, 0, 50, 12, 0, 0, 1], "D": [0] * 5})
        server.publish(t.odometry, {**_stamp(1.0), "pose": {"pose": {
            "position": {"x": 1.5, "y": -2.0, "z": 0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}}})
        depth = np.full((24, 32), 1234, np.uint16)
        server.publish(t.depth, {**_stamp(1.0), "height": 24, "width": 32, "encoding": "16UC1",
                                 "is_bigendian": 0, "step": 64,
                                 "data": base64.b64encode(depth.tobytes()).decode()})
        rgb = np.zeros((24, 32, 3), np.uint8)
        rgb[:, :16] = (255, 0, 0)
        ok, png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        assert server.wait_for(lambda: src._pose is not None and src._depth is not None
                               and src._intrinsics is not None)
        server.publish(t.color, {**_stamp(1.02), "format": "png",
                                 "data": base64.b64encode(png.tobytes()).decode()})
        assert server.wait_for(lambda: len(frames) == 1)
        f = frames[0]
        np.testing.assert_array_equal(f.rgb, rgb)
        assert f.depth_mm is not None and int(f.depth_mm[0, 0]) == 1234
        assert f.intrinsics.fx == 50 and f.pose == pytest.approx((1.5, -2.0, 0.0))

        src.publish_zone("yellow", {"hazards": 1})
        src.publish_hazards([{"x": 1.0, "y": 2.0, "label": "staircase", "zone": "yellow"}])
        assert server.wait_for(lambda: any(m.get("op") == "publish" and m["topic"] == t.zone_out
                                           for m in server.received))
        zone = next(m for m in server.received if m.get("op") == "publish" and m["topic"] == t.zone_out)
        assert json.loads(zone["msg"]["data"]) == {"zone": "yellow", "hazards": 1}
        assert server.wait_for(lambda: any(m.get("op") == "publish" and m["topic"] == t.hazards_out
                                           for m in server.received))
        adv = {m["topic"] for m in server.received if m.get("op") == "advertise"}
        assert {t.zone_out, t.hazards_out} <= adv

        # Drop the connection: the client reconnects, re-subscribes, and keeps its state.
        n_before = server.connections
        server.drop_clients()
        assert server.wait_for(lambda: server.connections > n_before and server.subscriptions.get(t.color),
                               timeout=20)
        server.publish(t.color, {**_stamp(1.05), "format": "png",
                                 "data": base64.b64encode(png.tobytes()).decode()})
        assert server.wait_for(lambda: len(frames) == 2)
        assert frames[1].intrinsics.fx == 50 and frames[1].pose == pytest.approx((1.5, -2.0, 0.0))
    finally:
        src.stop()
        server.close()


def test_live_robot_source_feeds_the_pipeline_and_publishes_back():
    from app.live.robot import LiveRobot

    server = RosbridgeTestServer()
    robot = LiveRobot(f"ws://127.0.0.1:{server.port}")
    try:
        t = robot.source.topics
        assert server.wait_for(lambda: server.subscriptions.get(t.color))
        server.publish(t.camera_info, {**_stamp(2.0), "width": 32, "height": 24,
                                       "K": [50, 0, 16, 0, 50, 12, 0, 0, 1], "D": [0] * 5})
        server.publish(t.odometry, {**_stamp(2.0), "pose": {"pose": {
            "position": {"x": 0.5, "y": 0.25, "z": 0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}}})
        assert server.wait_for(lambda: robot.source._pose is not None
                               and robot.source._intrinsics is not None)
        ok, png = cv2.imencode(".png", np.zeros((24, 32, 3), np.uint8))
        for k in range(3):  # three frames before the pipeline looks: only the newest is used
            server.publish(t.color, {**_stamp(2.0 + 0.1 * k), "format": "png",
                                     "data": base64.b64encode(png.tobytes()).decode()})
        assert server.wait_for(lambda: robot.source._index == 3)
        res = robot.step()
        assert res.frame.t == pytest.approx(2.2) and robot.dropped == 2
        assert robot.pose == pytest.approx((0.5, 0.25, 0.0))
        assert server.wait_for(lambda: any(m.get("op") == "publish" and m["topic"] == t.zone_out
                                           for m in server.received))
        zone = [m for m in server.received if m.get("op") == "publish" and m["topic"] == t.zone_out][-1]
        assert json.loads(zone["msg"]["data"])["zone"] == res.zone
    finally:
        robot.close()
        server.close()


def _tf_static(height: float, pitch_deg: float, forward: float) -> dict:
    """base_link -> camera_link (pitched down) -> cam (optical), as a RealSense launch has it."""
    import math

    p = math.radians(pitch_deg) / 2

    def tr(parent: str, child: str, xyz, q) -> dict:
        return {"header": {"frame_id": parent}, "child_frame_id": child, "transform": {
            "translation": dict(zip("xyz", xyz, strict=True)), "rotation": dict(zip("xyzw", q, strict=True))}}

    return {"transforms": [tr("base_link", "camera_link", (forward, 0.0, height), (0.0, math.sin(p), 0.0, math.cos(p))),
                           tr("camera_link", "cam", (0.0, 0.015, 0.0), (-0.5, 0.5, -0.5, 0.5))]}


def test_live_camera_mount_comes_from_tf_static_and_the_options_win():
    """A live robot's frames carry the mount /tf_static gives (base_link -> the images'
    frame_id), a note says when none arrived; the Live map's --camera-* mount wins over it."""
    import math

    from app.live.robot import LiveRobot
    from inference.camera import CameraMount

    server = RosbridgeTestServer()
    robot = LiveRobot(f"ws://127.0.0.1:{server.port}")
    ok, png = cv2.imencode(".png", np.zeros((24, 32, 3), np.uint8))
    colour = {"format": "png", "data": base64.b64encode(png.tobytes()).decode()}
    try:
        t = robot.source.topics
        assert server.wait_for(lambda: {t.color, t.tf_static} <= set(server.subscriptions))
        server.publish(t.camera_info, {**_stamp(3.0), "width": 32, "height": 24,
                                       "K": [50, 0, 16, 0, 50, 12, 0, 0, 1], "D": [0] * 5})
        assert server.wait_for(lambda: robot.source._intrinsics is not None)
        server.publish(t.color, {**_stamp(3.0), **colour})
        assert server.wait_for(lambda: robot.source._index == 1)
        res = robot.step()
        assert res.frame.mount == CameraMount()  # the default until /tf_static arrives
        server.publish(t.tf_static, _tf_static(0.83, 17.0, 0.12))
        assert server.wait_for(lambda: robot.source._static.edges)
        server.publish(t.color, {**_stamp(3.1), **colour})
        assert server.wait_for(lambda: robot.source._index == 2)
        res = robot.step()
        m = res.frame.mount
        assert m.height == pytest.approx(0.83) and m.forward == pytest.approx(0.12)
        assert math.degrees(m.pitch) == pytest.approx(17.0, abs=1e-6)
    finally:
        robot.close()
        server.close()
    server = RosbridgeTestServer()
    mine = CameraMount(height=1.1, pitch=math.radians(5.0))
    robot = LiveRobot(f"ws://127.0.0.1:{server.port}", mount=mine)
    try:
        t = robot.source.topics
        assert server.wait_for(lambda: {t.color, t.tf_static} <= set(server.subscriptions))
        server.publish(t.tf_static, _tf_static(0.83, 17.0, 0.12))
        assert server.wait_for(lambda: robot.source._static.edges)
        server.publish(t.color, {**_stamp(4.0), **colour})
        assert server.wait_for(lambda: robot.source._index == 1)
        assert robot.step().frame.mount == mine
    finally:
        robot.close()
        server.close()


def test_source_frames_say_where_their_mount_came_from():
    server = RosbridgeTestServer()
    frames = []
    src = RosbridgeSource(f"ws://127.0.0.1:{server.port}", frames.append)
    ok, png = cv2.imencode(".png", np.zeros((24, 32, 3), np.uint8))
    colour = {"format": "png", "data": base64.b64encode(png.tobytes()).decode()}
    try:
        src.start(timeout=10)
        t = src.topics
        assert server.wait_for(lambda: {t.color, t.tf_static} <= set(server.subscriptions))
        server.publish(t.color, {**_stamp(1.0), **colour})
        assert server.wait_for(lambda: len(frames) == 1)
        assert frames[0].mount is None and "no /tf_static received" in frames[0].mount_note
        tf = _tf_static(0.5, 10.0, 0.0)
        tf["transforms"][0]["transform"]["rotation"] = {"x": 0.0, "y": 0.0, "z": 0.7071068, "w": 0.7071068}
        server.publish(t.tf_static, tf)  # a camera looking 90 degrees to the side: refused, with why
        assert server.wait_for(lambda: src._static.edges)
        server.publish(t.color, {**_stamp(1.1), **colour})
        assert server.wait_for(lambda: len(frames) == 2)
        assert frames[1].mount is None and "to the side" in frames[1].mount_note
        server.publish(t.tf_static, _tf_static(0.5, 10.0, 0.0))  # a new /tf_static replaces it
        assert server.wait_for(lambda: src._static.edges["camera_link"][1][2, 3] == 0.5
                               and src._static.edges["camera_link"][1][0, 1] == 0)
        server.publish(t.color, {**_stamp(1.2), **colour})
        assert server.wait_for(lambda: len(frames) == 3)
        assert frames[2].mount.height == pytest.approx(0.5) and "/tf_static base_link -> cam" in frames[2].mount_note
    finally:
        src.stop()
        server.close()
