"""The Live map page without a browser: the scene nodes are typed handles moved by a view, the
frustum's picture is the camera picture with its boxes drawn, downscaled, and `LiveMap` runs
a bag in its thread, draws each result and turns a click on the map into a goal."""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import pytest

from app.ros.synthetic_bag import BagSpec, write_bag


@pytest.fixture
def server():
    import viser

    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


def _view(**kw):
    from app.live.view import LiveView

    base = dict(pose=(1.0, 2.0, 0.5), trail=np.array([[0.0, 0.0], [1.0, 2.0]]),
                segments=np.zeros((0, 2, 3)), segment_zones=np.zeros(0, np.int64),
                hazard_xy=np.array([[3.0, 3.0]]), hazard_colours=np.array([[9, 9, 9]], np.uint8),
                hazard_labels=["person 2.2 m"], goal=(4.0, 5.0))
    base.update(kw)
    return LiveView(**base)


def test_scene_handles_follow_the_view(server):
    import viser

    from app.ui.live_scene import LiveHandles, LiveScene

    scene = LiveScene(server.scene)
    assert scene.h is None
    rgb = np.zeros((480, 640, 3), np.uint8)
    scene.update(_view(frame_rgb=rgb, frame_boxes=[{"x1": 100, "y1": 100, "x2": 300, "y2": 300,
                                                     "label": "person"}],
                       frame_box_colours=[(0, 255, 0)], stixel_rows=[None, 50]))
    h = scene.h
    assert isinstance(h, LiveHandles) and isinstance(h.robot, viser.FrameHandle)
    assert h.robot.position == pytest.approx((1.0, 2.0, 0.0))
    assert h.goal.visible and h.goal.position == pytest.approx((4.0, 5.0, 0.2))
    assert h.labels[0].visible and h.labels[0].text == "person 2.2 m" and not h.labels[1].visible
    assert not h.path.visible and h.hazards.visible and not h.obstacles.visible
    assert h.frustum.visible
    scene.update(_view(hazard_xy=np.zeros((0, 2)), hazard_labels=[]))
    assert scene.h is h and not h.hazards.visible and not h.labels[0].visible


def test_frustum_picture_draws_boxes_then_downscales():
    from app.live.view import FRUSTUM_WIDTH
    from app.ui.live_scene import frustum_picture

    rgb = np.zeros((480, 640, 3), np.uint8)
    v = _view(frame_rgb=rgb, frame_boxes=[{"x1": 100, "y1": 100, "x2": 300, "y2": 300}],
              frame_box_colours=[(0, 255, 0)])
    img = frustum_picture(v)
    assert img.shape == (240, FRUSTUM_WIDTH, 3) and img.flags.c_contiguous
    assert img[:, :, 1].max() == 255 and not rgb.any()  # drawn on a copy
    small = np.zeros((120, 160, 3), np.uint8)
    assert frustum_picture(_view(frame_rgb=small)).shape == (120, 160, 3)


def test_rebuild_adds_the_nodes_again(server):
    from app.ui.live_scene import LiveScene
    from maps.grid import OccupancyGrid

    scene = LiveScene(server.scene)
    scene.set_map(OccupancyGrid(data=np.zeros((10, 10), np.int8), resolution=0.1,
                                origin=(0.0, 0.0, 0.0)))
    scene.update(_view())
    first = scene.h
    scene.rebuild(_view())
    assert scene.h is not first and scene.h.robot.position == pytest.approx((1.0, 2.0, 0.0))


def test_live_map_draws_a_bag_and_a_click_sets_the_goal(server, tmp_path):
    from app.ui.livemap import LiveMap
    from app.ui.state import AppState, StoreHub
    from labeling.store import Store

    db = tmp_path / "ui.db"
    Store.open(db).close()
    app = AppState(stores=StoreHub(db))
    bag = write_bag(tmp_path / "r.bag", BagSpec(frames=5, hz=50.0))
    live = LiveMap(server, app, fps=50.0, bag=str(bag))
    live.start()
    try:
        end = time.monotonic() + 60
        while live.updates < 3 and time.monotonic() < end:
            time.sleep(0.02)
        assert live.updates >= 3, live.status
        assert live.scene.map_handle is not None and live.scene.h.frustum.visible
        assert "source: ROS bag" in live.status
        sent = []
        event = SimpleNamespace(client=SimpleNamespace(add_notification=lambda **kw: sent.append(kw)),
                                ray_origin=(1.0, 1.0, 10.0), ray_direction=(0.1, 0.2, -1.0))
        live._on_map_click(event)
        assert live.drive.goal == pytest.approx((2.0, 3.0))
        assert sent and sent[0]["title"] == "New goal"
    finally:
        live.stop()
        app.stores.close()


def test_simulated_world_meshes_lie_on_the_map(server):
    """The Live map's 3D view shows the simulated world's walls and objects, in the map's
    metres: the glTF it sends holds the walls cut to 1.2 m, and their footprint is the map's."""
    import io

    import trimesh

    from app.live.sim_drive import SimDrive
    from app.ui.live_scene import LIVE_WORLD, LiveScene

    drive = SimDrive(seed=0)
    scene = LiveScene(server.scene)
    scene.set_map(drive.grid)
    scene.set_world(drive.world, drive.colours)
    assert scene.world_handle is not None and scene.world_handle.name == LIVE_WORLD
    loaded = trimesh.load(io.BytesIO(scene.world_glb), file_type="glb")
    names = set(loaded.geometry)
    assert any("wall" in n for n in names), names
    walls = next(g for n, g in loaded.geometry.items() if "wall" in n)
    assert walls.bounds[1][2] == pytest.approx(1.2, abs=1e-6)
    g = drive.grid
    occ = np.argwhere(g.data > 50)
    xs = g.origin[0] + (occ[:, 1] + 0.5) * g.resolution
    ys = g.origin[1] + (occ[:, 0] + 0.5) * g.resolution
    assert walls.bounds[0][0] == pytest.approx(xs.min(), abs=3 * g.resolution)
    assert walls.bounds[1][1] == pytest.approx(ys.max(), abs=3 * g.resolution)
