"""The dataset store: one SQLite file plus a content-addressed media folder beside it.

`Store` is the only code that runs SQL. Everything else (importers, the job queue's callers,
the UI, training) calls its methods and catches its named errors (labeling.errors).

Layout: this module holds `StoreCore` (open/memory/close, atomic(), the SQL helpers, info)
and composes `Store` from one mixin per table family, each in its own module:
store_classes.py (ClassesMixin), store_images.py (ImagesMixin: images, media, filtered
reads), store_boxes.py (BoxesMixin), store_stixels.py (StixelsMixin), store_records.py
(RecordsMixin: import_records/export_records), store_jobs.py (JobsMixin), store_models.py
(ModelsMixin). Input checks shared by them live in labeling/validate.py.

Concurrency model
-----------------
* Several processes (UI, workers, CLI) may open the same file: WAL journal, a 30 s busy
  timeout, and every multi-row write is one `atomic()` transaction started with
  `BEGIN IMMEDIATE`, so a read-check-write (version checks, job claims) cannot interleave with
  another process's write.
* Inside one process a Store may be shared by threads (viser runs callbacks on a thread pool):
  the connection is opened with check_same_thread=False and every public method holds
  `self._lock` (a re-entrant lock) while it talks to SQLite; `atomic()` holds it for the whole
  transaction. Mixins follow the same rule: write inside `with self.atomic():`, read
  through `self._rows()` / `self._row()`.
* Optimistic concurrency for edits: boxes and stixels carry an integer `version`; an update
  naming a stale version raises VersionConflict and changes nothing.

Times (created, updated, ...) are Unix seconds (float, UTC).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sqlite3
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import sqlite_utils

from labeling import media, media_staging
from labeling.errors import (  # noqa: F401
    NotFound,
    StoreError,
    UnknownClasses,
    ValidationError,
    VersionConflict,
)
from labeling.media_worker import spread_subfolders
from labeling.records import (  # noqa: F401
    OCCLUSION_LEVELS,
    SPLITS,
    BoxRecord,
    DatasetRecords,
    ImageRecord,
)
from labeling.schema import file_version, migrate

# Besides the mixins, the private helpers below are imported only to re-export them: they
# lived in this module before the split, and other code imports them from here
# (store_models.py: _json_default).
from labeling.store_boxes import _BOX_FIELDS, _BOX_SELECT, _CHUNK, BoxesMixin  # noqa: F401
from labeling.store_classes import _PALETTE, ClassesMixin, _hash_colour  # noqa: F401
from labeling.store_images import ImagesMixin
from labeling.store_jobs import JobsMixin
from labeling.store_models import ModelsMixin
from labeling.store_records import (  # noqa: F401
    _KEEP_BYTES,
    RecordsMixin,
    _box_key,
    _prepare_record,
)
from labeling.store_stixels import StixelsMixin
from labeling.validate import (  # noqa: F401
    _COLOUR_RE,
    _EDGE_TOL,
    _NUM,
    IMAGE_SOURCES,
    REVIEW_STATES,
    _box_coords,
    _check_box_source,
    _check_choice,
    _check_class_name,
    _check_colour,
    _check_depth_scale,
    _check_fraction,
    _check_score,
    _check_stixel_row,
    _depth_bytes,
    _dumps,
    _intrinsics_dict,
    _json_default,
    _loads,
    _now,
    _pose_tuple,
    _read_path,
    _rgb_bytes,
)


class StoreCore:
    """Connection, transactions, SQL helpers, info; the table methods live in the mixins."""

    db: sqlite_utils.Database
    path: Path | None
    media_dir: Path

    def __init__(self, conn: sqlite3.Connection, path: Path | None, media_dir: Path,
                 owns_media: bool = False) -> None:
        self._conn = conn
        self.db = sqlite_utils.Database(conn)
        self.path = path
        self.media_dir = Path(media_dir)
        self.media = media.MediaStore(self.media_dir)
        self._lock = threading.RLock()
        self._tx_media: list[str] = []
        self._owns_media = owns_media
        self._closed = False

    # ------------------------------------------------------------------ opening
    @classmethod
    def open(cls, path: str | Path, create: bool = True) -> Store:
        """Open (or create) the store at `path`; media live in `<stem>_media/` beside it.

        Raises NotFound when the file is missing and create is False, SchemaTooNew when the
        file was written by a newer hazardnav, StoreError when it is not a store at all.
        """
        if str(path) == ":memory:":
            return cls.memory()
        path = Path(path)
        if not path.exists():
            if not create:
                raise NotFound(f"no hazardnav store at {path} (run `hazardnav init` first)")
            path.parent.mkdir(parents=True, exist_ok=True)
        conn = sqlite3.connect(str(path), timeout=30.0, check_same_thread=False,
                               isolation_level=None)
        try:
            _configure(conn, wal=True)
            migrate(conn, path)
        except sqlite3.DatabaseError as e:
            conn.close()
            raise StoreError(f"{path} is not a hazardnav store: {e}") from None
        except BaseException:
            conn.close()
            raise
        path = path.resolve()
        media_dir = path.parent / f"{path.stem}_media"
        media_dir.mkdir(parents=True, exist_ok=True)
        spread_subfolders(os.fspath(media_dir))  # its 256 fan-out folders (see media_worker)
        media_staging.remove_stale(media_dir)  # of imports that died; cheap, never a live one
        return cls(conn, path, media_dir)  # type: ignore[return-value]

    @classmethod
    def memory(cls) -> Store:
        """A throw-away store: SQLite in memory, media in a temporary folder removed on close.

        `path` is None. Only this process (and this Store object) can see it.
        """
        conn = sqlite3.connect(":memory:", check_same_thread=False, isolation_level=None)
        _configure(conn, wal=False)
        migrate(conn, ":memory:")
        media_dir = Path(tempfile.mkdtemp(prefix="hazardnav-media-"))
        return cls(conn, None, media_dir, owns_media=True)  # type: ignore[return-value]

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._conn.close()
            if self._owns_media:
                shutil.rmtree(self.media_dir, ignore_errors=True)

    def __enter__(self) -> Store:
        return self  # type: ignore[return-value]

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Store({str(self.path) if self.path else ':memory:'})"

    def __reduce__(self) -> tuple:
        """Pickling re-opens the same file (DataLoader workers, process pools each get their
        own connection); a memory store cannot be shared with another process."""
        if self.path is None:
            raise StoreError("an in-memory store cannot be sent to another process; "
                             "use Store.open(path)")
        # A plain function, not the bound classmethod: libraries such as twisted register
        # their own pickler for bound methods, which cannot rebuild a classmethod.
        return (_reopen, (type(self), self.path))

    @property
    def schema_version(self) -> int:
        with self._lock:
            return file_version(self._conn)

    # ------------------------------------------------------------------ SQL helpers
    @contextlib.contextmanager
    def atomic(self) -> Iterator[sqlite_utils.Database]:
        """One transaction (BEGIN IMMEDIATE: takes the write lock at once). Nested blocks
        become savepoints, so an inner failure that is caught rolls back only the inner part.

        Media files created inside a block (see `_created_media`) are deleted again when that
        block rolls back, so a failed transaction leaves neither rows nor files behind.
        """
        with self._lock:
            conn = self._conn
            mark = len(self._tx_media)
            if conn.in_transaction:
                name = f"sp_{id(conn)}_{time.perf_counter_ns()}"
                conn.execute(f"SAVEPOINT {name}")
                try:
                    yield self.db
                except BaseException:
                    if conn.in_transaction:
                        conn.execute(f"ROLLBACK TO SAVEPOINT {name}")
                        conn.execute(f"RELEASE SAVEPOINT {name}")
                    self._drop_media(mark)
                    raise
                else:
                    conn.execute(f"RELEASE SAVEPOINT {name}")
            else:
                conn.execute("BEGIN IMMEDIATE")
                try:
                    yield self.db
                except BaseException:
                    # files first, while the write lock still keeps every other writer from
                    # taking one of them for its own (labeling/media_gc.py)
                    self._drop_media(0)
                    if conn.in_transaction:
                        conn.execute("ROLLBACK")
                    raise
                else:
                    conn.execute("COMMIT")
                    self._tx_media.clear()

    def _created_media(self, rel: str, new: bool) -> str:
        """Record a media file written inside the current transaction (if `new`)."""
        if new and self._conn.in_transaction:
            self._tx_media.append(rel)
        return rel

    def _drop_media(self, mark: int) -> None:
        for rel in reversed(self._tx_media[mark:]):
            self.media.remove(rel)
        del self._tx_media[mark:]

    def _rows(self, sql: str, params: Sequence | dict = ()) -> list[dict]:
        with self._lock:
            cur = self._conn.execute(sql, params)
            cols = [d[0] for d in cur.description]
            return [dict(zip(cols, r, strict=True)) for r in cur.fetchall()]

    def _row(self, sql: str, params: Sequence | dict = ()) -> dict | None:
        rows = self._rows(sql, params)
        return rows[0] if rows else None

    def _scalar(self, sql: str, params: Sequence | dict = ()) -> Any:
        with self._lock:
            r = self._conn.execute(sql, params).fetchone()
            return None if r is None else r[0]

    def _exec(self, sql: str, params: Sequence | dict = ()) -> sqlite3.Cursor:
        """One statement; autocommits unless inside atomic()."""
        with self._lock:
            return self._conn.execute(sql, params)

    # ------------------------------------------------------------------ summary
    def info(self) -> dict:
        """Counts for `hazardnav info`: per table, boxes per class, images per split/source."""
        with self._lock:
            tables = {t: int(self._scalar(f"SELECT COUNT(*) FROM {t}")) for t in
                      ("classes", "images", "boxes", "stixels", "models", "runs",
                       "detections", "jobs")}
            per_class = {r["name"]: r["n"] for r in self._rows(
                "SELECT c.name, COUNT(b.id) AS n FROM classes c LEFT JOIN boxes b "
                "ON b.class_id = c.id GROUP BY c.id ORDER BY c.id")}
            splits = {s: 0 for s in SPLITS}
            splits.update({r["split"]: r["n"] for r in self._rows(
                "SELECT split, COUNT(*) AS n FROM images GROUP BY split")})
            sources = {r["source"]: r["n"] for r in self._rows(
                "SELECT source, COUNT(*) AS n FROM images GROUP BY source ORDER BY source")}
            box_sources = {r["s"]: r["n"] for r in self._rows(
                "SELECT CASE WHEN source LIKE 'model:%' THEN 'model' ELSE source END AS s, "
                "COUNT(*) AS n FROM boxes GROUP BY s ORDER BY s")}
            review = {r["review"]: r["n"] for r in self._rows(
                "SELECT review, COUNT(*) AS n FROM boxes GROUP BY review ORDER BY review")}
            jobs = {r["state"]: r["n"] for r in self._rows(
                "SELECT state, COUNT(*) AS n FROM jobs GROUP BY state ORDER BY state")}
            return {
                "path": str(self.path) if self.path else ":memory:",
                "media_dir": str(self.media_dir),
                "schema_version": file_version(self._conn),
                "tables": tables,
                "boxes_per_class": per_class,
                "images_per_split": splits,
                "images_per_source": sources,
                "boxes_per_source": box_sources,
                "boxes_per_review": review,
                "images_with_depth": int(self._scalar(
                    "SELECT COUNT(*) FROM images WHERE depth_file IS NOT NULL")),
                "images_unlabeled": self.count_images(unlabeled=True),
                "images_need_review": self.count_images(needs_review=True),
                "jobs_per_state": jobs,
                "active_models": {r["task"]: r["id"] for r in self._rows(
                    "SELECT task, MAX(id) AS id FROM models WHERE active = 1 GROUP BY task "
                    "ORDER BY task")},
            }



class Store(JobsMixin, ModelsMixin, ClassesMixin, ImagesMixin, BoxesMixin, StixelsMixin,
            RecordsMixin, StoreCore):
    """The dataset store: `Store.open(path)` or `Store.memory()`.

    Thread-safe: one connection (check_same_thread=False) guarded by a re-entrant lock, so
    viser's thread pool may share one Store; other processes open their own (WAL). See the
    module docstring for the whole concurrency model.
    """


# ---------------------------------------------------------------------- helpers
def _configure(conn: sqlite3.Connection, wal: bool) -> None:
    if wal:
        mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
        if str(mode).lower() != "wal":
            raise StoreError(f"could not switch the database to WAL mode (got {mode})")
        conn.execute("PRAGMA synchronous = NORMAL")
    conn.execute("PRAGMA foreign_keys = ON")
    conn.execute("PRAGMA busy_timeout = 30000")
    conn.execute("PRAGMA cache_size = -32000")  # 32 MB: bulk imports touch big indexes


def _reopen(cls: type, path: Path) -> Store:
    """Unpickling target of Store (see Store.__reduce__)."""
    return cls.open(path, False)
