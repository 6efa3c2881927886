"""The store's tables, as ordered forward migrations.

Each migration is applied once, in order, inside one transaction, and recorded in
`schema_version`. A file written by newer code (a version we do not know) is refused rather
than guessed at: an older hazardnav could silently drop columns it does not understand.

To change the schema, APPEND a migration; never edit one that has shipped. A migration gets the
file as a `sqlite_utils.Database` (inside the step's transaction): add a column with
`db[name].add_column(...)`, and change or drop columns with `db[name].transform(...)`, which
rebuilds the table. Foreign-key enforcement is off while migrations run (SQLite cannot switch it
inside a transaction, and dropping the old table would otherwise fire its children's ON DELETE
CASCADE), and `PRAGMA foreign_key_check` must pass before a step commits. A partial index (the
images table has two) must be dropped and re-created by the migration itself: transform refuses
to guess it.
"""

from __future__ import annotations

import sqlite3
import time
from collections.abc import Callable
from pathlib import Path

import sqlite_utils

from labeling.errors import SchemaTooNew, StoreError

# Default taxonomy: (name, colour, hotkey). Colours are distinct at a glance on photos.
DEFAULT_CLASSES: tuple[tuple[str, str, str], ...] = (
    ("escalator", "#e6194b", "1"),
    ("moving_walkway", "#f58231", "2"),
    ("elevator", "#ffe119", "3"),
    ("glass_door", "#42d4f4", "4"),
    ("staircase", "#3cb44b", "5"),
    ("display_cabinet", "#911eb4", "6"),
    ("furniture", "#a9744f", "7"),
    ("person", "#f032e6", "8"),
)

_V1 = """
CREATE TABLE classes (
    id INTEGER PRIMARY KEY,
    name TEXT NOT NULL UNIQUE,
    colour TEXT NOT NULL,
    hotkey TEXT
);

CREATE TABLE images (
    id INTEGER PRIMARY KEY,
    sha256 TEXT NOT NULL UNIQUE,
    file TEXT NOT NULL,              -- relative to the media folder
    name TEXT,                       -- original file name
    width INTEGER NOT NULL,
    height INTEGER NOT NULL,
    depth_file TEXT,                 -- relative to the media folder, 16-bit PNG
    depth_scale REAL,                -- stored units per metre (1000 = mm)
    intrinsics TEXT,                 -- JSON {fx, fy, cx, cy, width, height, distortion}
    split TEXT NOT NULL DEFAULT 'train',
    source TEXT NOT NULL DEFAULT 'import',
    capture_time REAL,
    pose_x REAL,
    pose_y REAL,
    pose_yaw REAL,
    meta TEXT,                       -- JSON
    flagged INTEGER NOT NULL DEFAULT 0,
    n_boxes INTEGER NOT NULL DEFAULT 0,     -- kept by triggers: all boxes
    n_pending INTEGER NOT NULL DEFAULT 0,   -- kept by triggers: unreviewed model boxes
    created REAL NOT NULL
);
CREATE INDEX idx_images_split ON images(split, id);
CREATE INDEX idx_images_source ON images(source, id);
CREATE INDEX idx_images_unlabeled ON images(id) WHERE n_boxes = 0;
CREATE INDEX idx_images_review ON images(id) WHERE (n_pending > 0 OR flagged = 1);

CREATE TABLE boxes (
    id INTEGER PRIMARY KEY,
    image_id INTEGER NOT NULL REFERENCES images(id) ON DELETE CASCADE,
    class_id INTEGER NOT NULL REFERENCES classes(id),
    x1 REAL NOT NULL, y1 REAL NOT NULL, x2 REAL NOT NULL, y2 REAL NOT NULL,
    source TEXT NOT NULL DEFAULT 'human',
    score REAL,
    occlusion TEXT NOT NULL DEFAULT 'unknown',
    occlusion_fraction REAL,
    review TEXT NOT NULL DEFAULT 'unreviewed',
    author TEXT,
    created REAL NOT NULL,
    updated REAL NOT NULL,
    version INTEGER NOT NULL DEFAULT 1
);
CREATE INDEX idx_boxes_image ON boxes(image_id, class_id);
CREATE INDEX idx_boxes_class ON boxes(class_id, image_id);

-- Bulk inserts (store.boxes.insert_tuples) drop boxes_ai inside their transaction, keep the
-- counters themselves and re-create it before COMMIT: per-row trigger UPDATEs would double
-- the cost of importing 50,000 boxes.
CREATE TRIGGER boxes_ai AFTER INSERT ON boxes BEGIN
    UPDATE images SET n_boxes = n_boxes + 1,
        n_pending = n_pending + (NEW.review = 'unreviewed' AND NEW.source LIKE 'model:%')
    WHERE id = NEW.image_id;
END;
CREATE TRIGGER boxes_ad AFTER DELETE ON boxes BEGIN
    UPDATE images SET n_boxes = n_boxes - 1,
        n_pending = n_pending - (OLD.review = 'unreviewed' AND OLD.source LIKE 'model:%')
    WHERE id = OLD.image_id;
END;
CREATE TRIGGER boxes_au AFTER UPDATE OF image_id, review, source ON boxes BEGIN
    UPDATE images SET n_boxes = n_boxes - 1,
        n_pending = n_pending - (OLD.review = 'unreviewed' AND OLD.source LIKE 'model:%')
    WHERE id = OLD.image_id;
    UPDATE images SET n_boxes = n_boxes + 1,
        n_pending = n_pending + (NEW.review = 'unreviewed' AND NEW.source LIKE 'model:%')
    WHERE id = NEW.image_id;
END;

CREATE TABLE stixels (
    id INTEGER PRIMARY KEY,
    image_id INTEGER NOT NULL REFERENCES images(id) ON DELETE CASCADE,
    stripe INTEGER NOT NULL,
    stripe_width INTEGER NOT NULL,
    row INTEGER,                     -- NULL = free stripe
    source TEXT NOT NULL DEFAULT 'human',
    version INTEGER NOT NULL DEFAULT 1,
    author TEXT,
    updated REAL NOT NULL,
    UNIQUE (image_id, stripe, source)
);
CREATE INDEX idx_stixels_source ON stixels(source, image_id);

CREATE TABLE jobs (
    id INTEGER PRIMARY KEY,
    kind TEXT NOT NULL,
    params TEXT,                     -- JSON
    state TEXT NOT NULL DEFAULT 'queued',
    progress REAL NOT NULL DEFAULT 0,
    message TEXT,
    log TEXT,
    result TEXT,                     -- JSON
    error TEXT,
    attempts INTEGER NOT NULL DEFAULT 0,
    max_attempts INTEGER NOT NULL DEFAULT 3,
    lease_expires REAL,
    worker_id TEXT,
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    priority INTEGER NOT NULL DEFAULT 0,
    created REAL,
    started REAL,
    finished REAL,
    updated REAL
);
CREATE INDEX idx_jobs_claim ON jobs(state, priority, id);

CREATE TABLE models (
    id INTEGER PRIMARY KEY,
    task TEXT NOT NULL,              -- 'detector' | 'stixels'
    name TEXT,
    arch TEXT,
    backbone TEXT,
    classes TEXT,                    -- JSON list of class names, index 0 = label 1
    checkpoint TEXT,                 -- path (relative to the media folder when inside it)
    metrics TEXT,                    -- JSON
    config TEXT,                     -- JSON
    parent_id INTEGER REFERENCES models(id) ON DELETE SET NULL,
    job_id INTEGER REFERENCES jobs(id) ON DELETE SET NULL,
    active INTEGER NOT NULL DEFAULT 0,
    created REAL NOT NULL
);
CREATE INDEX idx_models_task ON models(task, active);

CREATE TABLE runs (
    id INTEGER PRIMARY KEY,
    model_id INTEGER REFERENCES models(id) ON DELETE CASCADE,
    kind TEXT NOT NULL,              -- 'detect' | 'stixels' | 'distance' | ...
    name TEXT,
    params TEXT,                     -- JSON
    job_id INTEGER REFERENCES jobs(id) ON DELETE SET NULL,
    state TEXT NOT NULL DEFAULT 'running',
    created REAL NOT NULL,
    finished REAL,
    metrics TEXT                     -- JSON
);
CREATE INDEX idx_runs_kind ON runs(kind, id);

CREATE TABLE detections (
    id INTEGER PRIMARY KEY,
    run_id INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    image_id INTEGER NOT NULL REFERENCES images(id) ON DELETE CASCADE,
    class_id INTEGER REFERENCES classes(id),
    x1 REAL NOT NULL, y1 REAL NOT NULL, x2 REAL NOT NULL, y2 REAL NOT NULL,
    score REAL,
    distance_m REAL,
    distance_method TEXT,
    distance_reason TEXT,
    x REAL, y REAL, z REAL,          -- camera optical frame, metres
    bearing REAL,                    -- radians
    zone TEXT,                       -- 'red' | 'yellow' | 'green'
    review TEXT
);
CREATE INDEX idx_detections_run ON detections(run_id, image_id);
CREATE INDEX idx_detections_image ON detections(image_id);
"""


def _v1(db: sqlite_utils.Database) -> None:
    for statement in _split_sql(_V1):
        db.conn.execute(statement)
    db.table("classes").insert_all(
        {"name": n, "colour": c, "hotkey": k} for n, c, k in DEFAULT_CLASSES
    )


def _split_sql(script: str) -> list[str]:
    """Split a script into statements (executescript would COMMIT our transaction)."""
    statements, buf = [], []
    for line in script.splitlines():
        code = line.split("--", 1)[0]
        if not code.strip():
            continue
        buf.append(code)
        joined = "\n".join(buf)
        if sqlite3.complete_statement(joined):
            statements.append(joined.strip())
            buf = []
    if buf:
        raise ValueError(f"incomplete SQL statement: {' '.join(buf)[:80]}")
    return statements


def _v2_masks(db: sqlite_utils.Database) -> None:
    """Instance masks: `boxes.mask` and `detections.mask`, JSON text of labeling/masks.py's
    stored shape ({"polygons": ...} and/or {"rle": ...}); NULL = the box has no mask."""
    db.table("boxes").add_column("mask", str)
    db.table("detections").add_column("mask", str)


def _v3_operators(db: sqlite_utils.Database) -> None:
    """Several operators: `box_history`, one row per box add / update / delete (who, when, the
    box before and after as JSON; written by store_boxes.py in the edit's own transaction;
    no foreign keys, so a deleted box or image keeps its history), and `claims`, which
    operator has taken which image (one operator per image)."""
    db.table("box_history").create(
        {"id": int, "box_id": int, "image_id": int, "author": str, "at": str,
         "action": str, "before": str, "after": str},
        pk="id", not_null={"image_id", "at", "action"})
    db.table("box_history").create_index(["image_id", "id"], index_name="idx_history_image")
    db.conn.execute(  # raw SQL: sqlite-utils cannot say ON DELETE CASCADE
        "CREATE TABLE claims (image_id INTEGER PRIMARY KEY REFERENCES images(id) "
        "ON DELETE CASCADE, operator TEXT NOT NULL, at TEXT NOT NULL)")
    db.conn.execute("CREATE INDEX idx_claims_operator ON claims(operator, image_id)")


# Ordered forward migrations: MIGRATIONS[i] brings a file from version i to version i + 1.
Migration = Callable[[sqlite_utils.Database], None]
MIGRATIONS: tuple[Migration, ...] = (_v1, _v2_masks, _v3_operators)
SCHEMA_VERSION = len(MIGRATIONS)


def file_version(conn: sqlite3.Connection) -> int:
    """The schema version recorded in the file (0 for a new, empty file)."""
    has = conn.execute(
        "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'schema_version'"
    ).fetchone()
    if not has:
        return 0
    row = conn.execute("SELECT MAX(version) FROM schema_version").fetchone()
    return int(row[0] or 0)


def migrate(
    conn: sqlite3.Connection,
    name: str | Path,
    migrations: tuple[Migration, ...] = MIGRATIONS,
) -> int:
    """Bring the file up to the code's version; returns the version it is now at.

    Runs with the connection in autocommit mode (isolation_level None). Each step takes the
    write lock first (BEGIN IMMEDIATE) and re-reads the version, so two processes opening a
    new file at once do not both create the tables. Foreign keys are off meanwhile and checked
    before each commit (see the module docstring), then switched back as they were.
    """
    ours = len(migrations)
    current = file_version(conn)
    if current > ours:
        raise SchemaTooNew(
            f"{name} has schema version {current}, but this hazardnav only knows up to "
            f"version {ours}: upgrade hazardnav to open it"
        )
    if current == ours:
        return current
    foreign_keys = conn.execute("PRAGMA foreign_keys").fetchone()[0]
    conn.execute("PRAGMA foreign_keys = OFF")
    try:
        return _apply(conn, name, migrations, current)
    finally:
        if foreign_keys:
            conn.execute("PRAGMA foreign_keys = ON")


def _apply(conn: sqlite3.Connection, name: str | Path, migrations: tuple[Migration, ...],
           current: int) -> int:
    ours = len(migrations)
    db = sqlite_utils.Database(conn)
    while current < ours:
        conn.execute("BEGIN IMMEDIATE")
        try:
            current = file_version(conn)
            if current >= ours:
                conn.execute("COMMIT")
                break
            if current == 0:
                conn.execute(
                    "CREATE TABLE IF NOT EXISTS schema_version "
                    "(version INTEGER PRIMARY KEY, applied REAL NOT NULL)"
                )
            migrations[current](db)
            broken = conn.execute("PRAGMA foreign_key_check").fetchall()
            if broken:
                raise StoreError(f"{name}: migration to version {current + 1} left rows whose "
                                 f"foreign keys point nowhere (first: {tuple(broken[0])})")
            current += 1
            conn.execute(
                "INSERT INTO schema_version (version, applied) VALUES (?, ?)",
                (current, time.time()),
            )
            conn.execute("COMMIT")
        except BaseException:
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            raise
    return current
