"""Opening, migrations and connection settings of the store."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pytest
import sqlite_utils

from labeling import schema
from labeling.errors import NotFound, SchemaTooNew, StoreError
from labeling.store import Store


def test_new_file_has_current_version_and_default_classes(store: Store) -> None:
    assert store.schema_version == schema.SCHEMA_VERSION
    names = store.classes.names()
    assert names == ["escalator", "moving_walkway", "elevator", "glass_door", "staircase",
                     "display_cabinet", "furniture", "person"]
    assert [c["hotkey"] for c in store.classes.all()] == [str(i) for i in range(1, 9)]
    assert len({c["colour"] for c in store.classes.all()}) == 8
    for t in ("images", "boxes", "stixels", "models", "runs", "detections", "jobs"):
        assert store.db[t].exists(), t


def test_wal_foreign_keys_busy_timeout(store: Store) -> None:
    assert store.db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert store.db.execute("PRAGMA foreign_keys").fetchone()[0] == 1
    assert store.db.execute("PRAGMA busy_timeout").fetchone()[0] >= 1000
    with pytest.raises(sqlite3.IntegrityError):
        store.db.execute("INSERT INTO boxes (image_id, class_id, x1, y1, x2, y2, created, "
                         "updated) VALUES (999, 1, 0, 0, 1, 1, 0, 0)")


def test_media_dir_beside_db(tmp_path: Path) -> None:
    s = Store.open(tmp_path / "data" / "set.db")
    assert s.media_dir == tmp_path / "data" / "set_media"
    assert s.media_dir.is_dir()
    s.close()


def test_reopen_keeps_data_and_does_not_reseed(tmp_path: Path) -> None:
    p = tmp_path / "a.db"
    s = Store.open(p)
    s.classes.add("trolley")
    s.close()
    s = Store.open(p, create=False)
    assert s.classes.names().count("person") == 1
    assert "trolley" in s.classes.names()
    s.close()


def test_newer_file_is_refused_with_clear_message(tmp_path: Path) -> None:
    p = tmp_path / "new.db"
    Store.open(p).close()
    conn = sqlite3.connect(p)
    conn.execute("INSERT INTO schema_version VALUES (?, 0)", (schema.SCHEMA_VERSION + 5,))
    conn.commit()
    conn.close()
    with pytest.raises(SchemaTooNew) as e:
        Store.open(p)
    msg = str(e.value)
    assert "new.db" in msg and str(schema.SCHEMA_VERSION + 5) in msg
    assert str(schema.SCHEMA_VERSION) in msg


def test_forward_migration_applies_missing_steps(tmp_path: Path) -> None:
    p = tmp_path / "m.db"
    Store.open(p).close()

    def v2(db: sqlite_utils.Database) -> None:
        db["images"].add_column("weather", str)

    conn = sqlite3.connect(p, isolation_level=None)
    assert schema.migrate(conn, p, schema.MIGRATIONS + (v2,)) == schema.SCHEMA_VERSION + 1
    cols = [r[1] for r in conn.execute("PRAGMA table_info(images)")]
    assert "weather" in cols
    # Running again is a no-op.
    assert schema.migrate(conn, p, schema.MIGRATIONS + (v2,)) == schema.SCHEMA_VERSION + 1
    conn.close()


def test_failed_migration_rolls_back(tmp_path: Path) -> None:
    p = tmp_path / "f.db"
    Store.open(p).close()

    def bad(db: sqlite_utils.Database) -> None:
        db["images"].add_column("half", str)
        raise RuntimeError("boom")

    conn = sqlite3.connect(p, isolation_level=None)
    with pytest.raises(RuntimeError):
        schema.migrate(conn, p, schema.MIGRATIONS + (bad,))
    assert schema.file_version(conn) == schema.SCHEMA_VERSION
    assert "half" not in [r[1] for r in conn.execute("PRAGMA table_info(images)")]
    conn.close()


def test_a_migration_may_rebuild_a_table_its_children_point_at(tmp_path: Path) -> None:
    """transform() drops the old table: with foreign keys on, detections would cascade away
    (sqlite-utils refuses); migrate() runs its steps with them off and checks them after."""
    p = tmp_path / "t.db"
    s = Store.open(p)
    iid = s.images.add(np.zeros((8, 8, 3), np.uint8))
    run = s.runs.add(None, "detect", name="old")
    s.detections.add(run, iid, [{"class_name": "person", "x1": 1, "y1": 1, "x2": 3, "y2": 3}])
    s.close()

    def v2(db: sqlite_utils.Database) -> None:
        db["runs"].transform(drop={"name"})

    conn = sqlite3.connect(p, isolation_level=None)
    conn.execute("PRAGMA foreign_keys = ON")
    assert schema.migrate(conn, p, schema.MIGRATIONS + (v2,)) == schema.SCHEMA_VERSION + 1
    assert "name" not in [r[1] for r in conn.execute("PRAGMA table_info(runs)")]
    assert conn.execute("SELECT COUNT(*) FROM detections").fetchone()[0] == 1
    assert conn.execute("PRAGMA foreign_keys").fetchone()[0] == 1
    conn.close()


def test_a_migration_that_breaks_a_foreign_key_rolls_back(tmp_path: Path) -> None:
    p = tmp_path / "k.db"
    s = Store.open(p)
    iid = s.images.add(np.zeros((8, 8, 3), np.uint8))
    s.boxes.add(iid, "person", 1, 1, 4, 4)
    s.close()

    def v2(db: sqlite_utils.Database) -> None:
        db.execute("DELETE FROM images")  # foreign keys are off: the box is left dangling

    conn = sqlite3.connect(p, isolation_level=None)
    with pytest.raises(StoreError, match="foreign keys point nowhere"):
        schema.migrate(conn, p, schema.MIGRATIONS + (v2,))
    assert schema.file_version(conn) == schema.SCHEMA_VERSION
    assert conn.execute("SELECT COUNT(*) FROM images").fetchone()[0] == 1
    conn.close()


def test_missing_file_without_create(tmp_path: Path) -> None:
    with pytest.raises(NotFound, match="nothere.db"):
        Store.open(tmp_path / "nothere.db", create=False)
    assert not (tmp_path / "nothere.db").exists()


def test_not_a_database(tmp_path: Path) -> None:
    p = tmp_path / "junk.db"
    p.write_bytes(b"this is not sqlite at all" * 100)
    with pytest.raises(StoreError, match="junk.db"):
        Store.open(p)


def test_atomic_rolls_back_and_nests(store: Store) -> None:
    with pytest.raises(RuntimeError):
        with store.atomic():
            store.classes.add("a_class")
            raise RuntimeError("x")
    assert "a_class" not in store.classes.names()
    with store.atomic():
        store.classes.add("outer")
        try:
            with store.atomic():
                store.classes.add("inner")
                raise RuntimeError("inner fails")
        except RuntimeError:
            pass
    names = store.classes.names()
    assert "outer" in names and "inner" not in names


def test_memory_store_cleans_media() -> None:
    s = Store.memory()
    d = s.media_dir
    assert d.is_dir() and s.path is None
    s.close()
    assert not d.exists()


def test_processes_creating_one_file_at_once(tmp_path: Path) -> None:
    """UI and worker started together on a new path: one creates the schema, none fails."""
    import subprocess
    import sys

    p = tmp_path / "race.db"
    code = ("import sys; from labeling.store import Store; s = Store.open(sys.argv[1]); "
            "print(len(s.classes.all())); s.close()")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(p)], stdout=subprocess.PIPE,
                              text=True, cwd=Path(__file__).resolve().parents[1])
             for _ in range(4)]
    outs = [pr.communicate(timeout=120)[0].strip() for pr in procs]
    assert [pr.returncode for pr in procs] == [0] * 4
    assert outs == ["8"] * 4
    s = Store.open(p)
    assert s.db.execute("SELECT COUNT(*) FROM schema_version").fetchone()[0] == \
        schema.SCHEMA_VERSION
    s.close()


def test_pickle_reopens_file_store(store: Store) -> None:
    import pickle

    store.classes.add("trolley")
    other = pickle.loads(pickle.dumps(store))
    assert other.path == store.path and other is not store
    assert "trolley" in other.classes.names()
    other.close()
    mem = Store.memory()
    with pytest.raises(StoreError, match="in-memory"):
        pickle.dumps(mem)
    mem.close()
