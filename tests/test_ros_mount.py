"""A real robot's camera mount reaches what uses it: `bag import --camera-height/--camera-pitch`
stores it with every frame (the distance job reads it from there), a bag replay hands it to the
pipeline with every frame, and a bad value is refused by option name before anything is
written."""

from __future__ import annotations

import math

import pytest

from app.cli.main import main
from app.jobs.kinds.perception import camera_mount_for
from inference.camera import CameraMount
from labeling.store import Store
from tests.bagmaker import BagSpec, write_bag


def test_bag_import_stores_the_mount_the_distance_job_reads(tmp_path) -> None:
    bag = write_bag(tmp_path / "m.bag", BagSpec(frames=3))
    db = tmp_path / "m.db"
    assert main(["--db", str(db), "bag", "import", str(bag), "--camera-height", "0.92",
                 "--camera-pitch", "12.5", "--camera-forward", "0.2"]) == 0
    store = Store.open(db, create=False)
    try:
        images = [store.image(r["id"]) for r in store.list_images()]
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
        img = store.image(store.list_images()[0]["id"])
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
            assert store.count_images() == 0
        finally:
            store.close()


def test_bag_replay_hands_the_mount_to_the_pipeline(tmp_path) -> None:
    from app.ui.livemap import BagReplay

    bag = write_bag(tmp_path / "r.bag", BagSpec(frames=3))
    mount = CameraMount(height=1.1, pitch=math.radians(20.0))
    res = BagReplay(str(bag), mount=mount).step()
    assert res.frame.mount == mount
    assert BagReplay(str(bag)).frame().mount == CameraMount()
