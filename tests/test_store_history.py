"""Several operators in the store: box edit history (add / update / delete / set_review, with
author and before/after), the migration that adds it to a version-2 file, and image claims."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest

from labeling import schema
from labeling.errors import VersionConflict
from labeling.store import Store


def _image(store: Store, seed: int = 0) -> int:
    rgb = np.random.default_rng(seed).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    return store.images.add(rgb, name=f"im{seed}.png")


def test_history_rows_for_add_update_delete(tmp_path) -> None:
    with Store.open(tmp_path / "s.db") as store:
        im = _image(store)
        b = store.boxes.add(im, "person", 1, 2, 30, 40, author="ann")
        box = store.boxes.update(b, 1, x2=50, author="bob")
        store.boxes.set_review([b], "accepted", author="cat")
        with pytest.raises(VersionConflict):
            store.boxes.update(b, 1, x2=20, author="dan")  # stale: no history row
        store.boxes.delete(b, box["version"] + 1, author="eve")
        h = store.boxes.history(im)
    assert [(r["action"], r["author"]) for r in h] == [
        ("add", "ann"), ("update", "bob"), ("update", "cat"), ("delete", "eve")]
    add, upd, rev, dele = h
    assert add["before"] is None and add["after"]["x2"] == 30
    assert upd["before"]["x2"] == 30 and upd["after"]["x2"] == 50
    assert rev["before"]["review"] == "unreviewed" and rev["after"]["review"] == "accepted"
    assert dele["before"]["id"] == b and dele["after"] is None
    assert all(r["box_id"] == b and r["image_name"] == "im0.png" and "T" in r["at"] for r in h)


def test_history_rolls_back_with_the_edit() -> None:
    with Store.memory() as store:
        im = _image(store)
        with pytest.raises(RuntimeError), store.atomic():
            store.boxes.add(im, "person", 1, 2, 30, 40, author="ann")
            raise RuntimeError
        assert store.boxes.history(im) == [] and store.boxes.history() == []


def test_delete_without_author_names_the_box_author() -> None:
    with Store.memory() as store:
        im = _image(store)
        b = store.boxes.add(im, "person", 1, 2, 30, 40, author="ann")
        store.boxes.delete(b, 1)
        assert store.boxes.history(im)[-1]["author"] == "ann"


def test_migration_from_version_2_keeps_boxes(tmp_path) -> None:
    p = tmp_path / "old.db"
    conn = sqlite3.connect(p, isolation_level=None)
    assert schema.migrate(conn, p, schema.MIGRATIONS[:2]) == 2
    conn.execute("INSERT INTO images (id, sha256, file, width, height, created) "
                 "VALUES (1, 'x', 'f.png', 64, 48, 0)")
    conn.execute("INSERT INTO boxes (image_id, class_id, x1, y1, x2, y2, created, updated) "
                 "VALUES (1, 1, 0, 0, 5, 5, 0, 0)")
    conn.close()
    with Store.open(p) as store:
        assert store.schema_version == 3 == schema.SCHEMA_VERSION
        assert store.boxes.history(1) == []
        b = store.boxes.of_image(1)[0]
        store.boxes.update(b["id"], b["version"], x2=9, author="ann")
        assert [r["action"] for r in store.boxes.history(1)] == ["update"]
        assert store.images.claimed_by(1) is None


def test_claims_are_exclusive_between_operators(tmp_path) -> None:
    with Store.open(tmp_path / "s.db") as a, Store.open(tmp_path / "s.db") as b:
        ids = [_image(a, i) for i in range(5)]
        assert a.images.claim(ids[:3], "ann") == ids[:3]
        assert b.images.claim(ids[1:4], "bob") == [ids[3]]  # 1, 2 are ann's
        assert a.images.claim(ids[:1], "ann") == ids[:1]  # her own again: fine
        assert b.images.claimed_by(ids[1]) == "ann" and b.images.claimed_by(ids[4]) is None
        assert b.images.claim_next("bob", 20) == [ids[4]]
        assert b.images.claim_next("cat", 20) == []
        assert b.images.release(ids[:3], "bob") == 0  # not his
        assert a.images.release(ids[:2], "ann") == 2
        assert b.images.claim_next("bob", 1) == [ids[0]]
        a.images.delete(ids[0])
        assert b.images.claimed_by(ids[0]) is None


def test_free_for_leaves_out_images_another_operator_holds(tmp_path) -> None:
    """What Annotate's Next walks (Skip others' claims): unclaimed and own images, not others'."""
    with Store.open(tmp_path / "s.db") as s:
        ids = [_image(s, i) for i in range(4)]
        s.images.claim([ids[1]], "ann")
        s.images.claim([ids[2]], "bob")
        s.boxes.add(ids[2], s.classes.names()[0], 1, 1, 9, 9)
        assert s.images.ids(free_for="bob") == [ids[0], ids[2], ids[3]]
        assert s.images.count(free_for="ann") == 3
        assert s.images.next(ids[0], free_for="bob")["id"] == ids[2]
        assert s.images.next(ids[0], free_for="cat")["id"] == ids[3]
        assert s.images.prev(ids[3], free_for="ann")["id"] == ids[1]
        name = s.classes.names()[0]
        assert s.images.next(None, class_name=name, free_for="ann") is None  # bob's box image
        assert s.images.count(class_name=name, free_for="bob") == 1  # the class-driven query
        assert s.images.ids(class_name=name, free_for="bob") == [ids[2]]
        assert [r["id"] for r in s.images.find(free_for="ann", limit=1)] == [ids[0]]
        assert s.images.claims_of("ann") == [ids[1]] and s.images.claims_of("zed") == []


def test_export_with_history_writes_history_json(tmp_path, capsys) -> None:
    import json

    from app.cli.main import main

    db = tmp_path / "h.db"
    with Store.open(db) as store:
        im = _image(store, 3)
        b = store.boxes.add(im, "person", 1, 2, 30, 40, author="ann")
        store.boxes.update(b, 1, class_name="staircase", author="bob")
    out = tmp_path / "out"
    assert main(["--db", str(db), "export", "coco", str(out), "--with-history"]) == 0
    rows = json.loads((out / "history.json").read_text())
    assert [(r["action"], r["author"], r["image_name"]) for r in rows] == [
        ("add", "ann", "im3.png"), ("update", "bob", "im3.png")]
    assert rows[1]["before"]["class_name"] == "person"
    assert rows[1]["after"]["class_name"] == "staircase"
    assert main(["--db", str(db), "export", "coco", str(tmp_path / "plain")]) == 0
    assert not (tmp_path / "plain" / "history.json").exists()
    assert main(["--db", str(db), "export", "coco", str(tmp_path / "v"), "--split", "val",
                 "--with-history"]) == 0
    assert json.loads((tmp_path / "v" / "history.json").read_text()) == []
