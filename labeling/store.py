"""The dataset store: one SQLite file plus a content-addressed media folder beside it.

`Store` is the only code that runs SQL. It is composed of one small object per table family,
each over its sqlite-utils `Table` and the shared connection (labeling/store_core.py):
`store.classes` (store_classes.py), `store.images` (store_images.py: rows, media, filtered
reads), `store.boxes` (store_boxes.py), `store.stixels` (store_stixels.py), `store.models`,
`store.runs`, `store.detections` (store_models.py) and `store.jobs` (store_jobs.py). Store itself
keeps opening and closing, the transaction (`atomic()`), and what spans tables: `info()`,
`gc_media()`, `import_records()` / `export_records()` (store_records.py). Everything else
(importers, the job queue's callers, the UI, training) calls these and catches the named errors
of labeling.errors; input checks shared by the tables live in labeling/validate.py.

Concurrency model
-----------------
* Several processes (UI, workers, CLI) may open the same file: WAL journal, a 30 s busy
  timeout, and every multi-row write is one `atomic()` transaction started with
  `BEGIN IMMEDIATE`, so a read-check-write (version checks, job claims) cannot interleave with
  another process's write.
* Inside one process a Store may be shared by threads (viser runs callbacks on a thread pool):
  the connection is opened with check_same_thread=False and every table method holds the
  core's re-entrant lock while it talks to SQLite; `atomic()` holds it for the whole
  transaction.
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
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import sqlite_utils

from labeling import media_gc, media_staging
from labeling.errors import NotFound, StoreError
from labeling.media_worker import spread_subfolders
from labeling.records import SPLITS, DatasetRecords
from labeling.schema import file_version, migrate
from labeling.store_boxes import Boxes
from labeling.store_classes import Classes
from labeling.store_core import StoreCore
from labeling.store_images import Images
from labeling.store_jobs import Jobs
from labeling.store_models import Detections, Models, Runs
from labeling.store_records import RecordsIO
from labeling.store_stixels import Stixels


class Store:
    """The dataset store: `Store.open(path)` or `Store.memory()`; its tables are attributes.

    Thread-safe: one connection (check_same_thread=False) guarded by a re-entrant lock, so
    viser's thread pool may share one Store; other processes open their own (WAL). See the
    module docstring for the whole concurrency model.
    """

    path: Path | None
    media_dir: Path

    def __init__(self, conn: sqlite3.Connection, path: Path | None, media_dir: Path,
                 owns_media: bool = False) -> None:
        self.core = StoreCore(conn, media_dir)
        self.db: sqlite_utils.Database = self.core.db
        self.path = path
        self.media_dir = self.core.media_dir
        self.media = self.core.media
        self.classes = Classes(self.core)
        self.images = Images(self.core, self.classes)
        self.boxes = Boxes(self.core, self.classes)
        self.stixels = Stixels(self.core)
        self.models = Models(self.core)
        self.runs = Runs(self.core, self.models)
        self.detections = Detections(self.core, self.classes, self.runs)
        self.jobs = Jobs(self.core)
        self._records = RecordsIO(self.core, self.classes, self.images, self.boxes)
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
        return cls(conn, path, media_dir)

    @classmethod
    def memory(cls) -> Store:
        """A throw-away store: SQLite in memory, media in a temporary folder removed on close.

        `path` is None. Only this process (and this Store object) can see it.
        """
        conn = sqlite3.connect(":memory:", check_same_thread=False, isolation_level=None)
        _configure(conn, wal=False)
        migrate(conn, ":memory:")
        media_dir = Path(tempfile.mkdtemp(prefix="hazardnav-media-"))
        return cls(conn, None, media_dir, owns_media=True)

    def close(self) -> None:
        with self.core.lock:
            if self._closed:
                return
            self._closed = True
            self.core.conn.close()
            if self._owns_media:
                shutil.rmtree(self.media_dir, ignore_errors=True)

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Store({str(self.path) if self.path else ':memory:'})"

    def __reduce__(self) -> tuple[Any, ...]:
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
        with self.core.lock:
            return file_version(self.core.conn)

    # ------------------------------------------------------------------ transaction
    @contextlib.contextmanager
    def atomic(self) -> Iterator[sqlite_utils.Database]:
        """One transaction across tables (BEGIN IMMEDIATE; nested blocks are savepoints);
        see StoreCore.atomic."""
        with self.core.atomic() as db:
            yield db

    # ------------------------------------------------------------------ across tables
    def import_records(self, records: DatasetRecords, *, add_classes: bool = False,
                       progress: Any = None, skip_bad: bool = False) -> dict:
        """Import a whole dataset in ONE transaction; returns counts (RecordsIO.import_records
        says what is checked, skipped and reused)."""
        return self._records.import_records(records, add_classes=add_classes,
                                            progress=progress, skip_bad=skip_bad)

    def export_records(self, split: str | None = None, *, human_only: bool = True
                       ) -> DatasetRecords:
        """The dataset (or one split) as records whose files point into the media folder."""
        return self._records.export_records(split, human_only=human_only)

    def gc_media(self) -> int:
        """Delete content-addressed media files no image refers to (after deletions or a
        crashed import), and the staging folders of dead imports; returns how many media
        files went. Safe beside running imports in any process: labeling/media_gc.py says
        why (the decision is made under the write lock; staged files are never looked at)."""
        media_staging.remove_stale(self.media_dir)
        return len(media_gc.orphans(self, apply=True))

    # ------------------------------------------------------------------ summary
    def info(self) -> dict:
        """Counts for `hazardnav info`: per table, boxes per class, images per split/source."""
        core = self.core
        with core.lock:
            tables = {t: int(core.scalar(f"SELECT COUNT(*) FROM {t}")) for t in
                      ("classes", "images", "boxes", "stixels", "models", "runs",
                       "detections", "jobs")}
            per_class = {r["name"]: r["n"] for r in core.rows(
                "SELECT c.name, COUNT(b.id) AS n FROM classes c LEFT JOIN boxes b "
                "ON b.class_id = c.id GROUP BY c.id ORDER BY c.id")}
            splits = {s: 0 for s in SPLITS}
            splits.update({r["split"]: r["n"] for r in core.rows(
                "SELECT split, COUNT(*) AS n FROM images GROUP BY split")})
            sources = {r["source"]: r["n"] for r in core.rows(
                "SELECT source, COUNT(*) AS n FROM images GROUP BY source ORDER BY source")}
            box_sources = {r["s"]: r["n"] for r in core.rows(
                "SELECT CASE WHEN source LIKE 'model:%' THEN 'model' ELSE source END AS s, "
                "COUNT(*) AS n FROM boxes GROUP BY s ORDER BY s")}
            review = {r["review"]: r["n"] for r in core.rows(
                "SELECT review, COUNT(*) AS n FROM boxes GROUP BY review ORDER BY review")}
            jobs = {r["state"]: r["n"] for r in core.rows(
                "SELECT state, COUNT(*) AS n FROM jobs GROUP BY state ORDER BY state")}
            return {
                "path": str(self.path) if self.path else ":memory:",
                "media_dir": str(self.media_dir),
                "schema_version": file_version(core.conn),
                "tables": tables,
                "boxes_per_class": per_class,
                "images_per_split": splits,
                "images_per_source": sources,
                "boxes_per_source": box_sources,
                "boxes_per_review": review,
                "images_with_depth": int(core.scalar(
                    "SELECT COUNT(*) FROM images WHERE depth_file IS NOT NULL")),
                "images_unlabeled": self.images.count(unlabeled=True),
                "images_need_review": self.images.count(needs_review=True),
                "jobs_per_state": jobs,
                "active_models": {r["task"]: r["id"] for r in core.rows(
                    "SELECT task, MAX(id) AS id FROM models WHERE active = 1 GROUP BY task "
                    "ORDER BY task")},
            }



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


def _reopen(cls: type[Store], path: Path) -> Store:
    """Unpickling target of Store (see Store.__reduce__)."""
    return cls.open(path, False)
