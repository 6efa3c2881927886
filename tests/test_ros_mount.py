"""A real robot's camera mount reaches what uses it: `bag import --camera-height/--camera-pitch`
stores it with every frame (the distance job reads it from there), a bag replay hands it to the
pipeline with every frame, and a bad value is refused by option name before anything is
written."""

from __future__ import annotations

import math

import pytest

from app.cli.main import main
from app.jobs.kinds.perception import camera_mount_for
from app.ros.synthetic_bag import BagSpec, write_bag
from inference.camera import CameraMount
from labeling.store import Store


def test_bag_import_stores_the_mount_the_distance_job_reads(tmp_path) -> None:
    bag = write_bag(tmp_path / "m.bag", BagSpec(frames=3))
    db = tmp_path / "m.db"
    assert main(["--db", str(db), "bag", "import", str(bag), "--camera-height", "0.92",
                 "--camera-pitch", "12.5", "--camera-forward", "0.2"]) == 0
    store = Store.open(db, create=False)
    try:
        images = [store.images.get(r["id"]) for r in store.images.find()]
        assert len(images) == 3
        for img in images:
            m = camera_mount_for(img)
            assert (m.height, m.forward) == (0.92, 0.2)
            assert m.pitch == pytest.approx(math.radians(12.5))
    finally:
        store.close()


def test_without_the_options_the_default_mount_stays(tmp_path) -> None:
    bag = write_bag(tmp_path / "d.bag", BagSpec(frames=1))
    db = tmp_path / "d.db"
    assert main(["--db", str(db), "bag", "import", str(bag)]) == 0
    store = Store.open(db, create=False)
    try:
        img = store.images.get(store.images.find()[0]["id"])
        assert "camera_mount" not in (img.get("meta") or {})
        assert camera_mount_for(img) == CameraMount()
    finally:
        store.close()


def test_a_bad_mount_is_refused_by_name_and_imports_nothing(tmp_path, capsys) -> None:
    bag = write_bag(tmp_path / "b.bag", BagSpec(frames=2))
    db = tmp_path / "b.db"
    rc = main(["--db", str(db), "bag", "import", str(bag), "--camera-height", "-0.5"])
    assert rc == 2 and "--camera-height" in capsys.readouterr().err
    rc = main(["--db", str(db), "bag", "import", str(bag), "--camera-pitch", "95"])
    assert rc == 2 and "--camera-pitch" in capsys.readouterr().err
    if db.exists():
        store = Store.open(db, create=False)
        try:
            assert store.images.count() == 0
        finally:
            store.close()


def test_bag_replay_hands_the_mount_to_the_pipeline(tmp_path) -> None:
    from app.live.bag_replay import BagReplay

    bag = write_bag(tmp_path / "r.bag", BagSpec(frames=3))
    mount = CameraMount(height=1.1, pitch=math.radians(20.0))
    res = BagReplay(str(bag), mount=mount).step()
    assert res.frame.mount == mount
    assert BagReplay(str(bag)).frame().mount == CameraMount()


@pytest.mark.parametrize("ros2", [False, True])
def test_the_mount_comes_from_the_bags_tf_static(tmp_path, ros2) -> None:
    """A RealSense-style chain base_link -> camera_link -> camera_color_optical_frame on
    /tf_static (the optical frame 1.5 cm to the side, as on a D435): its height, pitch and
    forward offset become every frame's mount, and the import says where it came from."""
    from app.ros.bag_import import import_bag
    from app.ros.frames import iter_frames

    bag = write_bag(tmp_path / ("s" if ros2 else "s.bag"), BagSpec(frames=2, camera_tf=(0.45, 12.0, 0.1, 0.0)),
                    ros2=ros2)
    frames = list(iter_frames(bag))
    m = frames[0].mount
    assert m.height == pytest.approx(0.45) and m.forward == pytest.approx(0.1)
    assert m.pitch == pytest.approx(math.radians(12.0))
    assert "camera_color_optical_frame" in frames[0].mount_note
    store = Store.open(tmp_path / "s.db")
    try:
        counts = import_bag(store, bag)
        assert "/tf_static" in counts["mount"]
        assert camera_mount_for(store.images.get(store.images.find()[0]["id"])) == m
    finally:
        store.close()
    # the user's options win over the bag's transforms
    db = tmp_path / "o.db"
    assert main(["--db", str(db), "bag", "import", str(bag), "--camera-height", "0.7"]) == 0
    store = Store.open(db, create=False)
    try:
        assert camera_mount_for(store.images.get(store.images.find()[0]["id"])).height == 0.7
    finally:
        store.close()


def test_a_camera_looking_sideways_is_not_taken_as_a_mount(tmp_path) -> None:
    from app.ros.frames import iter_frames

    bag = write_bag(tmp_path / "y.bag", BagSpec(frames=1, camera_tf=(0.45, 12.0, 0.1, 90.0)))
    frame = next(iter(iter_frames(bag)))
    assert frame.mount is None and "to the side" in frame.mount_note
    plain = next(iter(iter_frames(write_bag(tmp_path / "p.bag", BagSpec(frames=1)))))
    assert plain.mount is None and "no /tf_static chain" in plain.mount_note


def test_the_mount_height_is_above_base_footprint_when_the_tree_has_it() -> None:
    """robot_state_publisher trees often have base_footprint -> base_link (the wheel height)
    -> camera: the height the mount needs is above the floor, i.e. from base_footprint, and
    the chain may come in two /tf_static messages (two publishers)."""
    from app.ros.camera_tf import StaticTransforms, camera_mount_from_tf

    def tr(parent: str, child: str, z: float, q=(0.0, 0.0, 0.0, 1.0)) -> dict:
        return {"header": {"frame_id": parent}, "child_frame_id": child, "transform": {
            "translation": {"x": 0.0, "y": 0.0, "z": z}, "rotation": dict(zip("xyzw", q, strict=True))}}

    static = StaticTransforms()
    static.add({"transforms": [tr("base_link", "camera_link", 0.5),
                               tr("camera_link", "cam_optical", 0.0, (-0.5, 0.5, -0.5, 0.5))]})
    m, note = camera_mount_from_tf(static, "cam_optical")
    assert m.height == pytest.approx(0.5) and "base_link" in note  # only base_link known yet
    static.add({"transforms": [tr("base_footprint", "base_link", 0.1)]})
    m, note = camera_mount_from_tf(static, "cam_optical")
    assert m.height == pytest.approx(0.6) and m.pitch == pytest.approx(0.0, abs=1e-9)
    assert note.startswith("/tf_static base_footprint")
