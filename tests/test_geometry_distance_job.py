"""The `distance` job kind and `hazardnav distance` on a real store: detections get distance,
method, 3D map position and zone; images without depth get a reason, never a number."""

from __future__ import annotations

import numpy as np

from app.jobs.worker import Worker
from inference.camera import Pose2D
from inference.depth import from_metres
from tests.test_geometry_scene import INTR, MOUNT, Panel, panel_box, render_depth

POSE = Pose2D(1.0, 2.0, np.pi / 2)


def _scene(store):
    wall = Panel(x=2.15, y0=0.3, y1=0.9, top=1.5)  # furniture, left of centre
    glass = Panel(x=1.05, y0=-0.9, y1=-0.1, top=2.0, glass=True)  # glass door, right
    back = Panel(x=6.0, y0=-5, y1=5, top=3.0)
    depth = render_depth(INTR, MOUNT, [wall, glass, back])
    rgb = np.full((480, 640, 3), 128, np.uint8)
    mount = MOUNT.to_dict()
    iid = store.images.add(rgb, split="test", source="synthetic", depth=from_metres(depth),
                          intrinsics=INTR, pose=(POSE.x, POSE.y, POSE.yaw), meta={"camera_mount": mount})
    bare = store.images.add(np.full((480, 640, 3), 7, np.uint8), split="test", intrinsics=INTR)
    run = store.runs.add(None, "detect")
    bw, bg = panel_box(INTR, MOUNT, wall), panel_box(INTR, MOUNT, glass)
    store.detections.add(run, iid, [
        {"class_name": "furniture", "x1": bw[0], "y1": max(bw[1], 0), "x2": bw[2], "y2": bw[3], "score": 0.9},
        {"class_name": "glass_door", "x1": bg[0], "y1": max(bg[1], 0), "x2": bg[2], "y2": bg[3], "score": 0.8},
    ])
    store.detections.add(run, bare, [{"class_name": "person", "x1": 10, "y1": 10, "x2": 50, "y2": 90, "score": 0.7}])
    return run


def test_distance_job_fills_detections(store) -> None:
    run = _scene(store)
    job = store.jobs.enqueue("distance", {"run_id": run})
    w = Worker(store.path, poll_s=0.05)
    try:
        w.run_until_idle()
    finally:
        w.close()
    j = store.jobs.get(job)
    assert j["state"] == "done", j.get("error")
    dets = {d["class_name"]: d for d in store.detections.of_run(run)}
    f, g, p = dets["furniture"], dets["glass_door"], dets["person"]
    # map position: robot at (1, 2) facing +y, so base (bx, by) -> map (1 - by, 2 + bx)
    assert f["distance_method"] == "depth" and abs(f["y"] - (2.0 + 2.15)) < 0.03
    assert 0.3 < 1.0 - f["x"] < 0.9 and abs(f["z"]) < 1.5  # on the wall, within its width
    assert abs(f["distance_m"] - np.hypot(f["y"] - 2.0 - 0.15, 1.0 - f["x"])) < 1e-6 and f["zone"] == "green"
    assert g["distance_method"] == "floor_plane" and abs(g["y"] - (2.0 + 1.05)) < 0.03
    assert abs(g["z"]) < 1e-6 and "glass" in g["distance_reason"]
    by = 1.0 - g["x"]
    assert g["zone"] == "yellow" and 0.5 <= np.hypot(1.05, by) - 0.3 < 1.0
    assert g["bearing"] < 0 < f["bearing"]
    assert p["distance_m"] is None and p["distance_method"] == "none" and "no depth" in p["distance_reason"]
    assert j["result"]["methods"] == {"depth": 1, "floor_plane": 1, "none": 1}


def test_distance_cli(store) -> None:
    from app.cli.main import main

    run = _scene(store)
    path = store.path
    store.close()
    assert main(["--db", str(path), "distance", str(run), "--statistic", "median"]) == 0
    assert main(["--db", str(path), "distance", str(run), "--no-layer-scorer"]) == 0  # the rules alone
    assert main(["--db", str(path), "distance", "999"]) == 1  # no such run: one line, exit 1


def test_distance_cli_camera_options_override_every_images_mount(store) -> None:
    """The glass door's floor-plane distance is the camera's height and pitch at work: given
    the image's own mount as options it is unchanged, a camera said to be twice as high
    puts the door's foot about twice as far."""
    from app.cli.main import main

    run = _scene(store)
    path = store.path
    store.close()

    def glass_y(*extra: str) -> float:
        assert main(["--db", str(path), "distance", str(run), *extra]) == 0
        from labeling.store import Store

        st = Store.open(path, create=False)
        try:
            return next(d for d in st.detections.of_run(run) if d["class_name"] == "glass_door")["y"]
        finally:
            st.close()

    own = glass_y()
    assert abs(own - (2.0 + 1.05)) < 0.03
    same = glass_y("--camera-height", str(MOUNT.height), "--camera-pitch", str(np.degrees(MOUNT.pitch)),
                   "--camera-forward", str(MOUNT.forward))
    assert abs(same - own) < 1e-6
    high = glass_y("--camera-height", str(2 * MOUNT.height), "--camera-pitch", str(np.degrees(MOUNT.pitch)),
                   "--camera-forward", str(MOUNT.forward))
    assert high - 2.0 > 1.7 * (own - 2.0)
    assert main(["--db", str(path), "distance", str(run), "--refuse-unreliable"]) == 0
    assert main(["--db", str(path), "distance", str(run), "--camera-height", "0"]) == 2  # refused by name
