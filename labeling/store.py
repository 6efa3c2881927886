"""The dataset store: one SQLite file plus a content-addressed media folder beside it.

`Store` is the only code that runs SQL. Everything else (importers, the job queue's callers,
the UI, training) calls its methods and catches its named errors (labeling.errors).

Concurrency model
-----------------
* Several processes (UI, workers, CLI) may open the same file: WAL journal, a 30 s busy
  timeout, and every multi-row write is one `atomic()` transaction started with
  `BEGIN IMMEDIATE`, so a read-check-write (version checks, job claims) cannot interleave with
  another process's write.
* Inside one process a Store may be shared by threads (viser runs callbacks on a thread pool):
  the connection is opened with check_same_thread=False and every public method holds
  `self._lock` (a re-entrant lock) while it talks to SQLite; `atomic()` holds it for the whole
  transaction. Mixins (store_jobs.py, store_models.py) follow the same rule: write inside
  `with self.atomic():`, read through `self._rows()` / `self._row()`.
* Optimistic concurrency for edits: boxes and stixels carry an integer `version`; an update
  naming a stale version raises VersionConflict and changes nothing.

Times (created, updated, ...) are Unix seconds (float, UTC).
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
import re
import shutil
import sqlite3
import tempfile
import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import sqlite_utils

from labeling import media
from labeling.errors import (
    NotFound,
    StoreError,
    UnknownClasses,
    ValidationError,
    VersionConflict,
)
from labeling.records import OCCLUSION_LEVELS, SPLITS, BoxRecord, DatasetRecords, ImageRecord
from labeling.schema import file_version, migrate
from labeling.store_jobs import JobsMixin
from labeling.store_models import ModelsMixin

IMAGE_SOURCES = ("import", "synthetic", "bag", "upload")
REVIEW_STATES = ("unreviewed", "accepted", "rejected", "corrected")
_COLOUR_RE = re.compile(r"^#[0-9a-fA-F]{6}$")
_EDGE_TOL = 0.01  # px: boxes this far outside the image (float round-off) are clamped
_KEEP_BYTES = 512 * 2**20  # import_records keeps this much image data in memory between passes
_CHUNK = 500
_NUM = (int, float)  # max SQL parameters per IN (...) query chunk
_PALETTE = (
    "#4363d8", "#bfef45", "#469990", "#dcbeff", "#9a6324", "#fffac8", "#800000", "#aaffc3",
    "#808000", "#ffd8b1", "#000075", "#fabed4", "#808080",
)
_BOX_FIELDS = (
    "class_name", "class_id", "x1", "y1", "x2", "y2", "source", "score", "occlusion",
    "occlusion_fraction", "review", "author",
)
_BOX_SELECT = (
    "SELECT b.id, b.image_id, b.class_id, c.name AS class_name, b.x1, b.y1, b.x2, b.y2, "
    "b.source, b.score, b.occlusion, b.occlusion_fraction, b.review, b.author, b.created, "
    "b.updated, b.version FROM boxes b JOIN classes c ON c.id = b.class_id"
)


def _now() -> float:
    return time.time()


def _dumps(value: Any) -> str | None:
    return None if value is None else json.dumps(value, default=_json_default)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def _loads(row: dict, cols: Iterable[str]) -> dict:
    for c in cols:
        v = row.get(c)
        if isinstance(v, str):
            row[c] = json.loads(v)
    return row


def _intrinsics_dict(intrinsics: Any) -> dict | None:
    """Accept a dict or any object with `to_dict()` (inference.camera.Intrinsics)."""
    if intrinsics is None:
        return None
    if hasattr(intrinsics, "to_dict"):
        intrinsics = intrinsics.to_dict()
    if not isinstance(intrinsics, dict):
        raise ValidationError(f"intrinsics must be a dict with fx, fy, cx, cy, got {intrinsics!r}")
    missing = [k for k in ("fx", "fy", "cx", "cy") if k not in intrinsics]
    if missing:
        raise ValidationError(f"intrinsics lack {', '.join(missing)}: {intrinsics!r}")
    out = dict(intrinsics)
    for k in ("fx", "fy", "cx", "cy"):
        try:
            out[k] = float(out[k])
        except (TypeError, ValueError):
            raise ValidationError(f"intrinsics field '{k}' is not a number: {out[k]!r}") from None
        if not math.isfinite(out[k]):
            raise ValidationError(f"intrinsics field '{k}' is not finite: {out[k]!r}")
    if out["fx"] <= 0 or out["fy"] <= 0:
        raise ValidationError(f"intrinsics fx, fy must be > 0, got {out['fx']}, {out['fy']}")
    out["distortion"] = [float(x) for x in (out.get("distortion") or [])]
    return out


def _pose_tuple(pose: Any) -> tuple[float | None, float | None, float | None]:
    if pose is None:
        return None, None, None
    if isinstance(pose, dict):
        vals = (pose.get("x"), pose.get("y"), pose.get("yaw"))
    elif hasattr(pose, "yaw"):
        vals = (pose.x, pose.y, pose.yaw)
    else:
        vals = tuple(pose)
        if len(vals) != 3:
            raise ValidationError(f"pose must be (x, y, yaw), got {pose!r}")
    try:
        return tuple(float(v) for v in vals)  # type: ignore[return-value]
    except (TypeError, ValueError):
        raise ValidationError(f"pose must be three numbers (x, y, yaw), got {pose!r}") from None


def _check_choice(value: Any, allowed: Sequence[str], what: str) -> str:
    if value not in allowed:
        raise ValidationError(f"unknown {what} {value!r}: expected one of {', '.join(allowed)}")
    return value


def _check_box_source(source: Any) -> str:
    if source == "human" or (isinstance(source, str) and source.startswith("model:")
                             and len(source) > 6):
        return source
    raise ValidationError(f"unknown box source {source!r}: expected 'human' or 'model:<id>'")


def _box_coords(x1: Any, y1: Any, x2: Any, y2: Any, width: int, height: int,
                where: str) -> tuple[float, float, float, float]:
    """Validated (x1, y1, x2, y2) in pixels; `where` names the box in error messages."""
    try:
        c = [float(v) for v in (x1, y1, x2, y2)]
    except (TypeError, ValueError):
        raise ValidationError(f"{where}: coordinates must be numbers, got "
                              f"({x1!r}, {y1!r}, {x2!r}, {y2!r})") from None
    if not all(math.isfinite(v) for v in c):
        raise ValidationError(f"{where}: coordinates must be finite, got {tuple(c)}")
    bx1, by1, bx2, by2 = c
    if not bx1 < bx2:
        raise ValidationError(f"{where}: x1={bx1:g} must be < x2={bx2:g}")
    if not by1 < by2:
        raise ValidationError(f"{where}: y1={by1:g} must be < y2={by2:g}")
    if bx1 < -_EDGE_TOL or by1 < -_EDGE_TOL or bx2 > width + _EDGE_TOL or by2 > height + _EDGE_TOL:
        raise ValidationError(
            f"{where}: box ({bx1:g}, {by1:g}, {bx2:g}, {by2:g}) is outside the "
            f"{width}x{height} image"
        )
    return max(bx1, 0.0), max(by1, 0.0), min(bx2, float(width)), min(by2, float(height))


def _check_fraction(v: Any, where: str) -> float | None:
    if v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValidationError(f"{where}: occlusion_fraction must be a number, got {v!r}") from None
    if not 0.0 <= f <= 1.0:
        raise ValidationError(f"{where}: occlusion_fraction must be in [0, 1], got {f}")
    return f


def _check_score(v: Any, where: str) -> float | None:
    if v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValidationError(f"{where}: score must be a number, got {v!r}") from None
    if not math.isfinite(f):
        raise ValidationError(f"{where}: score must be finite, got {f}")
    return f


class StoreCore:
    """Connection, transactions, classes, images, boxes, stixels, import/export, info."""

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
        return (type(self).open, (self.path, False))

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
                    if conn.in_transaction:
                        conn.execute("ROLLBACK")
                    self._drop_media(0)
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

    # ------------------------------------------------------------------ classes
    def classes(self) -> list[dict]:
        """All classes in id order; detector label k (1-based) is classes()[k - 1]."""
        return self._rows("SELECT id, name, colour, hotkey FROM classes ORDER BY id")

    def class_names(self) -> list[str]:
        return [c["name"] for c in self.classes()]

    def class_id(self, name: str) -> int:
        cid = self._scalar("SELECT id FROM classes WHERE name = ?", (name,))
        if cid is None:
            raise ValidationError(
                f"unknown class {name!r}: known classes are {', '.join(self.class_names())}"
            )
        return int(cid)

    def add_class(self, name: str, colour: str | None = None, hotkey: str | None = None) -> int:
        name = _check_class_name(name)
        with self.atomic():
            if self._scalar("SELECT 1 FROM classes WHERE name = ?", (name,)):
                raise ValidationError(f"class {name!r} already exists")
            if colour is None:
                used = {r["colour"].lower() for r in self.classes()}
                colour = next((c for c in _PALETTE if c not in used), None) or _hash_colour(name)
            _check_colour(colour)
            return int(self._exec(
                "INSERT INTO classes (name, colour, hotkey) VALUES (?, ?, ?)",
                (name, colour, None if hotkey is None else str(hotkey)),
            ).lastrowid)

    def update_class(self, name: str, *, colour: str | None = None,
                     hotkey: str | None = None) -> None:
        cid = self.class_id(name)
        with self.atomic():
            if colour is not None:
                _check_colour(colour)
                self._exec("UPDATE classes SET colour = ? WHERE id = ?", (colour, cid))
            if hotkey is not None:
                self._exec("UPDATE classes SET hotkey = ? WHERE id = ?", (str(hotkey), cid))

    def rename_class(self, old: str, new: str) -> int:
        """Rename a class; every box keeps its class (and gets a version bump, so open
        editors notice). Returns the number of boxes touched. Use merge_classes to fold
        one class into an existing one."""
        new = _check_class_name(new)
        with self.atomic():
            cid = self.class_id(old)
            if old == new:
                return 0
            if self._scalar("SELECT 1 FROM classes WHERE name = ?", (new,)):
                raise ValidationError(
                    f"cannot rename {old!r} to {new!r}: {new!r} exists (merge the classes instead)"
                )
            self._exec("UPDATE classes SET name = ? WHERE id = ?", (new, cid))
            return self._exec(
                "UPDATE boxes SET version = version + 1, updated = ? WHERE class_id = ?",
                (_now(), cid),
            ).rowcount

    def merge_classes(self, source: str, target: str) -> int:
        """Move every box (and detection) of `source` to `target`, then drop `source`.
        One transaction; returns the number of boxes moved."""
        with self.atomic():
            sid, tid = self.class_id(source), self.class_id(target)
            if sid == tid:
                raise ValidationError(f"cannot merge class {source!r} into itself")
            n = self._exec(
                "UPDATE boxes SET class_id = ?, version = version + 1, updated = ? "
                "WHERE class_id = ?", (tid, _now(), sid),
            ).rowcount
            self._exec("UPDATE detections SET class_id = ? WHERE class_id = ?", (tid, sid))
            self._exec("DELETE FROM classes WHERE id = ?", (sid,))
            return n

    def delete_class(self, name: str) -> None:
        """Remove a class no box uses (merge it first otherwise)."""
        with self.atomic():
            cid = self.class_id(name)
            n = self._scalar("SELECT COUNT(*) FROM boxes WHERE class_id = ?", (cid,))
            if n:
                raise ValidationError(f"class {name!r} still has {n} boxes: merge it instead")
            self._exec("UPDATE detections SET class_id = NULL WHERE class_id = ?", (cid,))
            self._exec("DELETE FROM classes WHERE id = ?", (cid,))

    # ------------------------------------------------------------------ images
    def add_image(
        self,
        rgb: np.ndarray | bytes | Path | str,
        *,
        split: str = "train",
        source: str = "import",
        name: str | None = None,
        depth: np.ndarray | bytes | Path | str | None = None,
        depth_scale: float = 1000.0,
        intrinsics: Any = None,
        capture_time: float | None = None,
        pose: Any = None,
        meta: dict | None = None,
    ) -> int:
        """Store an image (and its aligned depth) and return its id.

        Content-addressed: when the same RGB bytes are already stored, the EXISTING id is
        returned and nothing is changed (re-importing a bag or a folder is therefore
        idempotent). An ndarray is stored as lossless PNG; encoded bytes / files (JPEG, PNG)
        are kept byte for byte. Depth: uint16 array (units of 1/depth_scale m), float array in
        metres (converted with depth_scale; NaN/<=0 become 0 = no return), 16-bit PNG bytes or
        a path; it must have the image's height and width.
        """
        what = name or (str(rgb) if isinstance(rgb, (str, Path)) else "image")
        data, ext, (w, h) = _rgb_bytes(rgb, what)
        if name is None and isinstance(rgb, (str, Path)):
            name = Path(rgb).name
        digest = media.sha256(data)
        existing = self._scalar("SELECT id FROM images WHERE sha256 = ?", (digest,))
        if existing is not None:
            return int(existing)
        _check_choice(split, SPLITS, "split")
        _check_choice(source, IMAGE_SOURCES, "image source")
        depth_bytes = None
        if depth is not None:
            depth_scale = _check_depth_scale(depth_scale, what)
            depth_bytes = _depth_bytes(depth, depth_scale, (w, h), what)
        intr = _intrinsics_dict(intrinsics)
        px, py, pyaw = _pose_tuple(pose)
        with self.atomic():
            existing = self._scalar("SELECT id FROM images WHERE sha256 = ?", (digest,))
            if existing is not None:
                return int(existing)
            rel = self._created_media(*self.media.put(data, ext, digest))
            depth_rel = None
            if depth_bytes is not None:
                depth_rel = self._created_media(*self.media.put(depth_bytes, ".png"))
            return int(self._exec(
                "INSERT INTO images (sha256, file, name, width, height, depth_file, "
                "depth_scale, intrinsics, split, source, capture_time, pose_x, pose_y, "
                "pose_yaw, meta, created) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
                (digest, rel, name, w, h, depth_rel,
                 depth_scale if depth_rel else None, _dumps(intr), split, source,
                 capture_time, px, py, pyaw, _dumps(meta), _now()),
            ).lastrowid)

    def image(self, image_id: int) -> dict:
        """The image row: JSON fields parsed, `pose` as (x, y, yaw) or None, plus `path`."""
        row = self._row("SELECT * FROM images WHERE id = ?", (image_id,))
        if row is None:
            raise NotFound(f"no image with id {image_id}")
        return self._image_dict(row)

    def image_by_sha(self, sha256: str) -> dict | None:
        row = self._row("SELECT * FROM images WHERE sha256 = ?", (sha256,))
        return None if row is None else self._image_dict(row)

    def _image_dict(self, row: dict) -> dict:
        _loads(row, ("intrinsics", "meta"))
        row["pose"] = (None if row["pose_x"] is None
                       else (row["pose_x"], row["pose_y"], row["pose_yaw"]))
        row["path"] = str(self.media.path(row["file"]))
        row["depth_path"] = str(self.media.path(row["depth_file"])) if row["depth_file"] else None
        row["flagged"] = bool(row["flagged"])
        return row

    def image_path(self, image_id: int) -> Path:
        return Path(self.image(image_id)["path"])

    def load_rgb(self, image_id: int) -> np.ndarray:
        """HxWx3 uint8 RGB."""
        img = self.image(image_id)
        return media.decode_rgb(self._read_media(img["file"]), img["path"])

    def load_depth(self, image_id: int) -> np.ndarray | None:
        """HxW uint16 as stored (divide by image(id)['depth_scale'] for metres); None if the
        image has no depth."""
        img = self.image(image_id)
        if not img["depth_file"]:
            return None
        return media.decode_depth(self._read_media(img["depth_file"]), img["depth_path"])

    def load_depth_m(self, image_id: int) -> np.ndarray | None:
        """HxW float32 metres; pixels without a return (stored 0) are NaN, so means and
        medians over a box never mistake "no data" for "touching the lens"."""
        img = self.image(image_id)
        d = self.load_depth(image_id)
        if d is None:
            return None
        m = d.astype(np.float32) / np.float32(img["depth_scale"] or 1000.0)
        m[d == 0] = np.nan
        return m

    def _read_media(self, rel: str) -> bytes:
        try:
            return self.media.read(rel)
        except FileNotFoundError:
            raise StoreError(f"media file {self.media.path(rel)} is missing") from None

    def set_split(self, image_id: int, split: str) -> None:
        _check_choice(split, SPLITS, "split")
        if not self._exec("UPDATE images SET split = ? WHERE id = ?", (split, image_id)).rowcount:
            raise NotFound(f"no image with id {image_id}")

    def set_splits(self, image_ids: Iterable[int], split: str) -> int:
        """Move many images to one split in one transaction; returns how many changed."""
        _check_choice(split, SPLITS, "split")
        with self.atomic():
            cur = self._conn.executemany(
                "UPDATE images SET split = ? WHERE id = ?", [(split, i) for i in image_ids]
            )
            return cur.rowcount

    def set_flag(self, image_id: int, flagged: bool = True) -> None:
        """Flag an image for review (shows up under needs_review)."""
        if not self._exec("UPDATE images SET flagged = ? WHERE id = ?",
                          (int(bool(flagged)), image_id)).rowcount:
            raise NotFound(f"no image with id {image_id}")

    def update_image(self, image_id: int, **fields: Any) -> None:
        """Change metadata: split, source, name, intrinsics, capture_time, pose, meta,
        depth_scale."""
        allowed = {"split", "source", "name", "intrinsics", "capture_time", "pose", "meta",
                   "depth_scale"}
        bad = set(fields) - allowed
        if bad:
            raise ValidationError(f"cannot update image field(s) {', '.join(sorted(bad))}")
        sets: dict[str, Any] = {}
        for k, v in fields.items():
            if k == "split":
                sets[k] = _check_choice(v, SPLITS, "split")
            elif k == "source":
                sets[k] = _check_choice(v, IMAGE_SOURCES, "image source")
            elif k == "intrinsics":
                sets[k] = _dumps(_intrinsics_dict(v))
            elif k == "meta":
                sets[k] = _dumps(v)
            elif k == "pose":
                sets["pose_x"], sets["pose_y"], sets["pose_yaw"] = _pose_tuple(v)
            elif k == "depth_scale":
                sets[k] = _check_depth_scale(v, f"image {image_id}")
            else:
                sets[k] = v
        if not sets:
            return
        cols = ", ".join(f"{k} = ?" for k in sets)
        if not self._exec(f"UPDATE images SET {cols} WHERE id = ?",
                          (*sets.values(), image_id)).rowcount:
            raise NotFound(f"no image with id {image_id}")

    def delete_image(self, image_id: int) -> None:
        """Delete an image row with its boxes, stixels and detections (media files are shared
        by content, so they stay; see `gc_media`)."""
        if not self._exec("DELETE FROM images WHERE id = ?", (image_id,)).rowcount:
            raise NotFound(f"no image with id {image_id}")

    def gc_media(self) -> int:
        """Delete content-addressed media files no image refers to (after deletions or a
        crashed import); returns how many."""
        with self._lock:
            used = {r[0] for r in self._conn.execute(
                "SELECT file FROM images UNION SELECT depth_file FROM images "
                "WHERE depth_file IS NOT NULL")}
        n = 0
        for p in self.media_dir.glob("??/*"):
            rel = p.relative_to(self.media_dir).as_posix()
            digest = p.parent.name + p.name.split(".", 1)[0]
            # Only content-addressed files: models/, jobs/ and other folders are never touched.
            if (p.is_file() and rel not in used and len(digest) == 64
                    and all(c in "0123456789abcdef" for c in digest)):
                p.unlink()
                n += 1
        return n

    # ---- filtered reads (the UI's next/previous) ---------------------------------
    def _filters(self, split: str | None, class_name: str | None, unlabeled: bool | None,
                 needs_review: bool | None, source: str | None,
                 with_class: bool = True) -> tuple[list[str], list[Any], int | None]:
        where: list[str] = []
        params: list[Any] = []
        if split is not None:
            _check_choice(split, SPLITS, "split")
            where.append("i.split = ?")
            params.append(split)
        if source is not None:
            where.append("i.source = ?")
            params.append(source)
        if unlabeled is True:
            where.append("i.n_boxes = 0")
        elif unlabeled is False:
            where.append("i.n_boxes > 0")
        if needs_review is True:
            where.append("(i.n_pending > 0 OR i.flagged = 1)")
        elif needs_review is False:
            where.append("i.n_pending = 0 AND i.flagged = 0")
        cid = None
        if class_name is not None:
            cid = self.class_id(class_name)
            if with_class:
                where.append(
                    "EXISTS (SELECT 1 FROM boxes b WHERE b.image_id = i.id AND b.class_id = ?)"
                )
                params.append(cid)
        return where, params, cid

    def _select(self, columns: str, split: str | None, class_name: str | None,
                unlabeled: bool | None, needs_review: bool | None, source: str | None
                ) -> tuple[str, list[Any], str]:
        """(SELECT ... FROM ... WHERE ..., params, ordering column) for the filters.

        A class filter drives the query from the (class_id, image_id) index, DISTINCT in index
        order, so its cost follows the boxes of that class rather than the number of images.
        """
        where, params, cid = self._filters(split, class_name, unlabeled, needs_review, source,
                                           with_class=False)
        cond = (" WHERE " + " AND ".join(where)) if where else ""
        if cid is None:
            return f"SELECT {columns} FROM images i{cond}", params, "i.id"
        params.insert(0, cid)
        if columns.startswith("COUNT"):
            return (f"SELECT {columns} FROM (SELECT DISTINCT image_id FROM boxes "
                    f"WHERE class_id = ?) c CROSS JOIN images i ON i.id = c.image_id{cond}",
                    params, "i.id")
        # GROUP BY in index order streams, so LIMIT stops early (DISTINCT would sort).
        cond = " AND ".join(["b.class_id = ?", *where])
        return (f"SELECT {columns} FROM boxes b CROSS JOIN images i ON i.id = b.image_id "
                f"WHERE {cond} GROUP BY b.image_id", params, "b.image_id")

    def list_images(self, split: str | None = None, class_name: str | None = None,
                    unlabeled: bool | None = None, needs_review: bool | None = None,
                    source: str | None = None, limit: int | None = None,
                    offset: int = 0) -> list[dict]:
        """Images matching every filter given, in id order. needs_review = has unreviewed
        boxes from a model, or flagged; unlabeled = has no boxes at all."""
        sql, params, order = self._select("i.*", split, class_name, unlabeled, needs_review,
                                          source)
        sql += f" ORDER BY {order} LIMIT ? OFFSET ?"
        params += [-1 if limit is None else int(limit), int(offset)]
        return [self._image_dict(r) for r in self._rows(sql, params)]

    def image_ids(self, split: str | None = None, class_name: str | None = None,
                  unlabeled: bool | None = None, needs_review: bool | None = None,
                  source: str | None = None) -> list[int]:
        """Just the ids (cheap for training sets of thousands of images)."""
        sql, params, order = self._select("i.id", split, class_name, unlabeled, needs_review,
                                          source)
        with self._lock:
            return [r[0] for r in self._conn.execute(f"{sql} ORDER BY {order}", params)]

    def count_images(self, split: str | None = None, class_name: str | None = None,
                     unlabeled: bool | None = None, needs_review: bool | None = None,
                     source: str | None = None) -> int:
        sql, params, _ = self._select("COUNT(*)", split, class_name, unlabeled, needs_review,
                                      source)
        return int(self._scalar(sql, params))

    def _neighbour(self, ref_id: int | None, forward: bool, filters: dict) -> dict | None:
        bad = set(filters) - {"split", "class_name", "unlabeled", "needs_review", "source"}
        if bad:
            raise ValidationError(f"unknown image filter(s): {', '.join(sorted(bad))}")
        where, params, cid = self._filters(
            filters.get("split"), filters.get("class_name"), filters.get("unlabeled"),
            filters.get("needs_review"), filters.get("source"), with_class=False,
        )
        op, order = (">", "ASC") if forward else ("<", "DESC")
        if cid is None:
            if ref_id is not None:
                where.insert(0, f"i.id {op} ?")
                params.insert(0, ref_id)
            sql = "SELECT i.* FROM images i"
            if where:
                sql += " WHERE " + " AND ".join(where)
            sql += f" ORDER BY i.id {order} LIMIT 1"
        else:
            # Driven by the (class_id, image_id) index: O(log n) however rare the class is.
            where.insert(0, "b.class_id = ?")
            params.insert(0, cid)
            if ref_id is not None:
                where.insert(1, f"b.image_id {op} ?")
                params.insert(1, ref_id)
            sql = ("SELECT i.* FROM boxes b CROSS JOIN images i ON i.id = b.image_id WHERE "
                   + " AND ".join(where) + f" ORDER BY b.image_id {order} LIMIT 1")
        row = self._row(sql, params)
        return None if row is None else self._image_dict(row)

    def next_image(self, after_id: int | None = None, **filters: Any) -> dict | None:
        """The first image with id > after_id matching the filters (after_id None: the
        first one); None at the end. Filters as in list_images."""
        return self._neighbour(after_id, True, filters)

    def prev_image(self, before_id: int | None = None, **filters: Any) -> dict | None:
        """The last image with id < before_id matching the filters (None: the last one)."""
        return self._neighbour(before_id, False, filters)

    def add_image_rows(self, rows: Sequence[dict]) -> list[int]:
        """Bulk insert of image rows whose media files are already in place (generators,
        benchmarks). Keys: sha256, file, width, height; optional name, split, source,
        depth_file, depth_scale, intrinsics (dict), capture_time, pose_x/y/yaw, meta (dict).
        One transaction; returns the new ids in order. Duplicate sha256 raise ValidationError."""
        rows = [{k: v for k, v in r.items() if k not in ("n_boxes", "n_pending")} for r in rows]
        with self.atomic():
            return self._insert_image_rows(rows)

    def _insert_image_rows(self, rows: Sequence[dict]) -> list[int]:
        if not rows:
            return []
        first = int(self._scalar("SELECT COALESCE(MAX(id), 0) FROM images")) + 1
        now = _now()
        tuples = []
        for k, r in enumerate(rows):
            _check_choice(r.get("split", "train"), SPLITS, "split")
            _check_choice(r.get("source", "import"), IMAGE_SOURCES, "image source")
            intr = r.get("intrinsics")
            meta = r.get("meta")
            tuples.append((
                first + k, r["sha256"], r["file"], r.get("name"), int(r["width"]),
                int(r["height"]), r.get("depth_file"), r.get("depth_scale"),
                intr if isinstance(intr, str) or intr is None else _dumps(intr),
                r.get("split", "train"), r.get("source", "import"), r.get("capture_time"),
                r.get("pose_x"), r.get("pose_y"), r.get("pose_yaw"),
                meta if isinstance(meta, str) or meta is None else _dumps(meta), now,
                int(r.get("n_boxes", 0)), int(r.get("n_pending", 0)),
            ))
        try:
            self._conn.executemany(
                "INSERT INTO images (id, sha256, file, name, width, height, depth_file, "
                "depth_scale, intrinsics, split, source, capture_time, pose_x, pose_y, "
                "pose_yaw, meta, created, n_boxes, n_pending) "
                "VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)", tuples)
        except sqlite3.IntegrityError as e:
            raise ValidationError(f"cannot insert images: {e}") from None
        return list(range(first, first + len(rows)))

    def add_box_rows(self, rows: Sequence[dict]) -> int:
        """Bulk insert of already-validated box rows (image_id, class_id, x1..y2; optional
        source, score, occlusion, occlusion_fraction, review, author). One transaction."""
        with self.atomic():
            return self._insert_box_rows(rows)

    def _insert_box_rows(self, rows: Sequence[dict]) -> int:
        now = _now()
        tuples = [(r["image_id"], r["class_id"], r["x1"], r["y1"], r["x2"], r["y2"],
                   r.get("source", "human"), r.get("score"), r.get("occlusion", "unknown"),
                   r.get("occlusion_fraction"), r.get("review", "unreviewed"), r.get("author"),
                   now, now) for r in rows]
        return self._insert_box_tuples(tuples)

    def _insert_box_tuples(self, tuples: Sequence[tuple], counted: set[int] | None = None,
                           now: float | None = None) -> int:
        """executemany insert of (image_id, class_id, x1, y1, x2, y2, source, score,
        occlusion, occlusion_fraction, review, author, created, updated) -- or, when `now` is
        given, of the first nine, the rest being NULL, 'unreviewed', NULL, now, now (a third
        fewer parameters to bind: imports are that much faster).

        The images' box counters are updated once per image here instead of by the per-row
        trigger, which is dropped and re-created inside this transaction, so no other
        connection ever sees it missing. `counted`: images inserted just now with their
        counters already set."""
        if not tuples:
            return 0
        short = now is not None
        delta: dict[int, list[int]] = {}
        for t in tuples:
            if counted and t[0] in counted:
                continue
            d = delta.setdefault(t[0], [0, 0])
            d[0] += 1
            d[1] += (short or t[10] == "unreviewed") and t[6].startswith("model:")
        if short:
            sql = ("INSERT INTO boxes (image_id, class_id, x1, y1, x2, y2, source, score, "
                   "occlusion, occlusion_fraction, review, author, created, updated, version) "
                   f"VALUES (?,?,?,?,?,?,?,?,?,NULL,'unreviewed',NULL,{now!r},{now!r},1)")
        else:
            sql = ("INSERT INTO boxes (image_id, class_id, x1, y1, x2, y2, source, score, "
                   "occlusion, occlusion_fraction, review, author, created, updated, version) "
                   "VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,1)")
        with self.atomic():
            trigger = self._scalar(
                "SELECT sql FROM sqlite_master WHERE type = 'trigger' AND name = 'boxes_ai'")
            if trigger:
                self._conn.execute("DROP TRIGGER boxes_ai")
            try:
                self._conn.executemany(sql, tuples)
            finally:
                # After an error that already ended the transaction, ROLLBACK restored it.
                if trigger and self._conn.in_transaction:
                    self._conn.execute(trigger)
            self._conn.executemany(
                "UPDATE images SET n_boxes = n_boxes + ?, n_pending = n_pending + ? "
                "WHERE id = ?", [(n, k, i) for i, (n, k) in delta.items()])
        return len(tuples)

    # ------------------------------------------------------------------ boxes
    def add_box(self, image_id: int, class_name: str | int, x1: float, y1: float, x2: float,
                y2: float, *, source: str = "human", score: float | None = None,
                occlusion: str = "unknown", occlusion_fraction: float | None = None,
                review: str = "unreviewed", author: str | None = None) -> int:
        """Add a validated box (pixels, inside the image; class by name, or by id if int)."""
        with self.atomic():
            img = self._row("SELECT width, height FROM images WHERE id = ?", (image_id,))
            if img is None:
                raise NotFound(f"no image with id {image_id}")
            where = f"box on image {image_id}"
            cid = self._resolve_class(class_name)
            c = _box_coords(x1, y1, x2, y2, img["width"], img["height"], where)
            _check_box_source(source)
            _check_choice(occlusion, OCCLUSION_LEVELS, "occlusion level")
            _check_choice(review, REVIEW_STATES, "review state")
            frac = _check_fraction(occlusion_fraction, where)
            sc = _check_score(score, where)
            now = _now()
            return int(self._exec(
                "INSERT INTO boxes (image_id, class_id, x1, y1, x2, y2, source, score, "
                "occlusion, occlusion_fraction, review, author, created, updated, version) "
                "VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,1)",
                (image_id, cid, *c, source, sc, occlusion, frac, review, author, now, now),
            ).lastrowid)

    def _resolve_class(self, cls: str | int) -> int:
        if isinstance(cls, (int, np.integer)) and not isinstance(cls, bool):
            if self._scalar("SELECT 1 FROM classes WHERE id = ?", (int(cls),)) is None:
                raise ValidationError(f"unknown class id {cls}")
            return int(cls)
        return self.class_id(cls)

    def boxes(self, image_id: int, source: str | None = None) -> list[dict]:
        """Boxes of an image in id order, with class_name and version. source: 'human',
        'model:<id>', or 'model' for any model."""
        sql, params = _BOX_SELECT + " WHERE b.image_id = ?", [image_id]
        if source == "model":
            sql += " AND b.source LIKE 'model:%'"
        elif source is not None:
            sql += " AND b.source = ?"
            params.append(source)
        return self._rows(sql + " ORDER BY b.id", params)

    def boxes_for_images(self, image_ids: Sequence[int], source: str | None = None
                         ) -> dict[int, list[dict]]:
        """Boxes of many images at once (training loaders, exports): {image_id: [box, ...]}."""
        out: dict[int, list[dict]] = {int(i): [] for i in image_ids}
        ids = list(out)
        for k in range(0, len(ids), _CHUNK):
            chunk = ids[k:k + _CHUNK]
            sql = _BOX_SELECT + f" WHERE b.image_id IN ({','.join('?' * len(chunk))})"
            params: list[Any] = list(chunk)
            if source == "model":
                sql += " AND b.source LIKE 'model:%'"
            elif source is not None:
                sql += " AND b.source = ?"
                params.append(source)
            for r in self._rows(sql + " ORDER BY b.id", params):
                out[r["image_id"]].append(r)
        return out

    def box(self, box_id: int) -> dict:
        row = self._row(_BOX_SELECT + " WHERE b.id = ?", (box_id,))
        if row is None:
            raise NotFound(f"no box with id {box_id}")
        return row

    def _check_version(self, box_id: int, expected_version: int) -> dict:
        cur = self._row(_BOX_SELECT + " WHERE b.id = ?", (box_id,))
        if cur is None:
            raise NotFound(f"no box with id {box_id} (deleted by someone else?)")
        if cur["version"] != expected_version:
            raise VersionConflict(
                f"box {box_id} is at version {cur['version']}, not {expected_version}: "
                f"someone else changed it; reload and retry"
            )
        return cur

    def update_box(self, box_id: int, expected_version: int, **changes: Any) -> dict:
        """Apply changes if the box is still at expected_version; returns the new row
        (version + 1). Stale version -> VersionConflict, nothing changed."""
        bad = set(changes) - set(_BOX_FIELDS)
        if bad:
            raise ValidationError(f"cannot change box field(s) {', '.join(sorted(bad))}")
        with self.atomic():
            cur = self._check_version(box_id, expected_version)
            img = self._row("SELECT width, height FROM images WHERE id = ?", (cur["image_id"],))
            assert img is not None
            new = {**cur, **changes}
            where = f"box {box_id}"
            if "class_name" in changes:
                new["class_id"] = self._resolve_class(changes["class_name"])
            elif "class_id" in changes:
                new["class_id"] = self._resolve_class(int(changes["class_id"]))
            c = _box_coords(new["x1"], new["y1"], new["x2"], new["y2"],
                            img["width"], img["height"], where)
            _check_box_source(new["source"])
            _check_choice(new["occlusion"], OCCLUSION_LEVELS, "occlusion level")
            _check_choice(new["review"], REVIEW_STATES, "review state")
            frac = _check_fraction(new["occlusion_fraction"], where)
            sc = _check_score(new["score"], where)
            n = self._exec(
                "UPDATE boxes SET class_id = ?, x1 = ?, y1 = ?, x2 = ?, y2 = ?, source = ?, "
                "score = ?, occlusion = ?, occlusion_fraction = ?, review = ?, author = ?, "
                "updated = ?, version = version + 1 WHERE id = ? AND version = ?",
                (new["class_id"], *c, new["source"], sc, new["occlusion"], frac,
                 new["review"], new["author"], _now(), box_id, expected_version),
            ).rowcount
            if n != 1:  # cannot happen under BEGIN IMMEDIATE; refuse rather than guess
                raise VersionConflict(f"box {box_id} changed while it was being updated")
            return self.box(box_id)

    def delete_box(self, box_id: int, expected_version: int) -> None:
        """Delete if still at expected_version, else VersionConflict."""
        with self.atomic():
            self._check_version(box_id, expected_version)
            self._exec("DELETE FROM boxes WHERE id = ? AND version = ?",
                       (box_id, expected_version))

    def set_review(self, box_ids: Iterable[int], review: str) -> int:
        """Set the review state of many boxes at once (bulk accept/reject in the Review tab);
        bumps versions. Returns how many changed."""
        _check_choice(review, REVIEW_STATES, "review state")
        now = _now()
        with self.atomic():
            return self._conn.executemany(
                "UPDATE boxes SET review = ?, updated = ?, version = version + 1 WHERE id = ?",
                [(review, now, int(b)) for b in box_ids],
            ).rowcount

    # ------------------------------------------------------------------ stixels
    def _image_size(self, image_id: int) -> tuple[int, int]:
        img = self._row("SELECT width, height FROM images WHERE id = ?", (image_id,))
        if img is None:
            raise NotFound(f"no image with id {image_id}")
        return img["width"], img["height"]

    @staticmethod
    def _check_stixel_row(row: Any, height: int, where: str) -> int | None:
        if row is None:
            return None
        if isinstance(row, float) and math.isnan(row):
            return None
        try:
            r = int(row)
        except (TypeError, ValueError):
            raise ValidationError(f"{where}: obstacle row must be an integer or None, "
                                  f"got {row!r}") from None
        if r != row or not 0 <= r < height:
            raise ValidationError(f"{where}: obstacle row {row!r} is outside 0..{height - 1}")
        return r

    def set_stixels(self, image_id: int, rows: Sequence[int | None], *, stripe_width: int = 20,
                    source: str = "human", author: str | None = None) -> None:
        """Replace the image's stixels for `source`: rows[k] is the obstacle row of stripe k
        (pixels [k*w, (k+1)*w)), None = free. Versions of changed stripes go up by one."""
        w, h = self._image_size(image_id)
        if int(stripe_width) <= 0:
            raise ValidationError(f"stripe_width must be > 0, got {stripe_width}")
        max_stripes = -(-w // int(stripe_width))
        if not 1 <= len(rows) <= max_stripes:
            raise ValidationError(
                f"image {image_id} is {w} px wide: {stripe_width}-px stripes give at most "
                f"{max_stripes} rows, got {len(rows)}"
            )
        vals = [self._check_stixel_row(r, h, f"image {image_id} stripe {k}")
                for k, r in enumerate(rows)]
        now = _now()
        with self.atomic():
            self._conn.executemany(
                "INSERT INTO stixels (image_id, stripe, stripe_width, row, source, version, "
                "author, updated) VALUES (?,?,?,?,?,1,?,?) "
                "ON CONFLICT (image_id, stripe, source) DO UPDATE SET "
                "version = stixels.version + (stixels.row IS NOT excluded.row "
                "OR stixels.stripe_width IS NOT excluded.stripe_width), "
                "row = excluded.row, stripe_width = excluded.stripe_width, "
                "author = excluded.author, updated = excluded.updated",
                [(image_id, k, int(stripe_width), v, source, author, now)
                 for k, v in enumerate(vals)],
            )
            self._exec("DELETE FROM stixels WHERE image_id = ? AND source = ? AND stripe >= ?",
                       (image_id, source, len(vals)))

    def set_stixel(self, image_id: int, stripe: int, row: int | None, *,
                   expected_version: int | None = None, source: str = "human",
                   author: str | None = None, stripe_width: int | None = None) -> int:
        """Change one stripe; returns its new version. With expected_version, a stripe that
        changed meanwhile raises VersionConflict (0 = "I expect it not to exist yet")."""
        w, h = self._image_size(image_id)
        val = self._check_stixel_row(row, h, f"image {image_id} stripe {stripe}")
        with self.atomic():
            cur = self._row("SELECT version, stripe_width FROM stixels WHERE image_id = ? "
                            "AND stripe = ? AND source = ?", (image_id, stripe, source))
            have = 0 if cur is None else cur["version"]
            if expected_version is not None and have != expected_version:
                raise VersionConflict(
                    f"stixel stripe {stripe} of image {image_id} is at version {have}, not "
                    f"{expected_version}: someone else changed it; reload and retry"
                )
            if cur is None:
                sw = int(stripe_width or self._scalar(
                    "SELECT stripe_width FROM stixels WHERE image_id = ? AND source = ? "
                    "LIMIT 1", (image_id, source)) or 20)
                if not 0 <= int(stripe) < -(-w // sw):
                    raise ValidationError(f"image {image_id}: stripe {stripe} is outside the "
                                          f"{w}-px image with {sw}-px stripes")
                self._exec("INSERT INTO stixels (image_id, stripe, stripe_width, row, source, "
                           "version, author, updated) VALUES (?,?,?,?,?,1,?,?)",
                           (image_id, int(stripe), sw, val, source, author, _now()))
                return 1
            self._exec("UPDATE stixels SET row = ?, author = ?, updated = ?, "
                       "version = version + 1 WHERE image_id = ? AND stripe = ? AND source = ?",
                       (val, author, _now(), image_id, stripe, source))
            return have + 1

    def stixels(self, image_id: int, source: str = "human") -> list[int | None] | None:
        """Obstacle row per stripe (None = free), or None when the image has no stixels from
        this source. Missing stripes in the middle read as None."""
        rows = self.stixel_rows(image_id, source)
        if not rows:
            return None
        out: list[int | None] = [None] * (rows[-1]["stripe"] + 1)
        for r in rows:
            out[r["stripe"]] = r["row"]
        return out

    def stixel_rows(self, image_id: int, source: str = "human") -> list[dict]:
        """Per-stripe rows with versions (for editors that do optimistic updates)."""
        return self._rows(
            "SELECT stripe, stripe_width, row, source, version, author, updated FROM stixels "
            "WHERE image_id = ? AND source = ? ORDER BY stripe", (image_id, source))

    def stixel_image_ids(self, source: str = "human", split: str | None = None) -> list[int]:
        """Images that have stixels from `source` (training sets for the stixel model)."""
        sql = ("SELECT DISTINCT s.image_id FROM stixels s JOIN images i ON i.id = s.image_id "
               "WHERE s.source = ?")
        params: list[Any] = [source]
        if split is not None:
            sql += " AND i.split = ?"
            params.append(_check_choice(split, SPLITS, "split"))
        with self._lock:
            return [r[0] for r in self._conn.execute(sql + " ORDER BY s.image_id", params)]

    # ------------------------------------------------------------------ import / export
    def import_records(self, records: DatasetRecords, *, add_classes: bool = False,
                       progress: Any = None) -> dict:
        """Import a whole dataset in ONE transaction; returns counts.

        Everything is validated before anything is written; on any error no row and no media
        file is left behind. Classes are matched by name; unknown ones raise UnknownClasses
        (listing them) unless add_classes. Images already stored (same bytes) are reused and
        boxes identical to ones they already have are skipped, so re-importing is a no-op.
        `progress`, if given, is called as progress(done, total) while reading images.
        """
        known = {c["name"]: c["id"] for c in self.classes()}
        wanted: list[str] = []
        for n in list(records.classes) + [b.class_name for im in records.images
                                          for b in im.boxes]:
            if n not in known and n not in wanted:
                wanted.append(n)
        if wanted and not add_classes:
            raise UnknownClasses(
                f"unknown classes: {', '.join(map(repr, wanted))} (add them with --add-classes "
                f"or rename them to one of {', '.join(known)})"
            )
        for n in wanted:
            _check_class_name(n)

        # Pass 1: read, hash and validate everything (no writes).
        prepared: list[dict] = []
        by_sha: dict[str, dict] = {}
        total = len(records.images)
        budget = _KEEP_BYTES
        for k, rec in enumerate(records.images):
            p = _prepare_record(rec, k, keep=budget > 0)
            budget -= len(p["data"] or b"")
            if p["sha256"] in by_sha:  # same bytes twice in one import: one image
                by_sha[p["sha256"]]["boxes"].extend(p["boxes"])
                if p["stixels"] is not None and by_sha[p["sha256"]]["stixels"] is None:
                    by_sha[p["sha256"]]["stixels"] = p["stixels"]
            else:
                by_sha[p["sha256"]] = p
                prepared.append(p)
            if progress is not None:
                progress(k + 1, total)

        counts = {"images": 0, "images_existing": 0, "boxes": 0, "boxes_skipped": 0,
                  "stixels": 0, "classes_added": list(wanted)}
        with self.atomic():
            for n in wanted:
                known[n] = self.add_class(n)
            existing = self._ids_by_sha([p["sha256"] for p in prepared])
            new_prepared = [p for p in prepared if p["sha256"] not in existing]
            for p in prepared:
                if p["sha256"] in existing:
                    p["image_id"] = existing[p["sha256"]]
            items: list[tuple[Any, str, str]] = []
            for p in new_prepared:
                data = p.pop("data")
                if data is None:
                    data = functools.partial(_read_path, p["file"], p["what"])
                items.append((data, p["ext"], p["sha256"]))
                if p["depth"] is not None:
                    p["depth_sha"] = media.sha256(p["depth"])
                    items.append((p["depth"], ".png", p["depth_sha"]))
            # Files first (recorded, so a rollback removes them), then the rows. (A helper
            # thread writing files during the inserts was tried: GIL hand-offs after every
            # system call made it several times slower.)
            for rel, new in self.media.put_many(items):
                self._created_media(rel, new)
            self._import_rows(prepared, new_prepared, existing, known, counts)
        return counts

    def _import_rows(self, prepared: list[dict], new_prepared: list[dict],
                     existing: dict[str, int], known: dict[str, int], counts: dict) -> None:
        """The row half of import_records (inside its transaction)."""
        new_rows = []
        for p in new_prepared:
            depth = p.pop("depth")
            p["row"].update(
                file=self.media.rel_path(p["sha256"], p["ext"]),
                depth_file=(None if depth is None
                            else self.media.rel_path(p["depth_sha"], ".png")),
                n_boxes=len(p["boxes"]),
                n_pending=sum(b[5] != "human" for b in p["boxes"]))
            new_rows.append(p["row"])
        for p, iid in zip(new_prepared, self._insert_image_rows(new_rows), strict=True):
            p["image_id"] = iid
        counts["images"] = len(new_prepared)
        counts["images_existing"] = len(prepared) - len(new_prepared)

        have: dict[int, set] = {}
        old_ids = [p["image_id"] for p in prepared if p["sha256"] in existing]
        if old_ids:
            for iid, bxs in self.boxes_for_images(old_ids).items():
                have[iid] = {_box_key(b["class_id"], b) for b in bxs}
        tuples: list[tuple] = []
        now = _now()
        for p in prepared:
            iid = p["image_id"]
            seen = have.get(iid)
            if seen is None:  # a new image: every box goes in (the common, fast case)
                tuples += [(iid, known[n], x1, y1, x2, y2, src, sc, occ)
                           for n, x1, y1, x2, y2, src, sc, occ in p["boxes"]]
                continue
            for name, x1, y1, x2, y2, source, score, occ in p["boxes"]:
                cid = known[name]
                key = (cid, round(x1, 3), round(y1, 3), round(x2, 3), round(y2, 3), source)
                if key in seen:
                    counts["boxes_skipped"] += 1
                    continue
                seen.add(key)
                tuples.append((iid, cid, x1, y1, x2, y2, source, score, occ))
        counts["boxes"] = self._insert_box_tuples(
            tuples, counted={p["image_id"] for p in new_prepared}, now=now)

        stix = []
        now = _now()
        for p in prepared:
            if p["stixels"] is not None and (
                p["sha256"] not in existing or not self._scalar(
                    "SELECT 1 FROM stixels WHERE image_id = ? AND source = 'human'",
                    (p["image_id"],))):
                stix += [(p["image_id"], k, 20, v, "human", 1, None, now)
                         for k, v in enumerate(p["stixels"])]
                counts["stixels"] += 1
        self._conn.executemany(
            "INSERT INTO stixels (image_id, stripe, stripe_width, row, source, version, "
            "author, updated) VALUES (?,?,?,?,?,?,?,?)", stix)

    def _ids_by_sha(self, shas: Sequence[str]) -> dict[str, int]:
        out: dict[str, int] = {}
        for k in range(0, len(shas), _CHUNK):
            chunk = shas[k:k + _CHUNK]
            for r in self._rows(f"SELECT id, sha256 FROM images WHERE sha256 IN "
                                f"({','.join('?' * len(chunk))})", chunk):
                out[r["sha256"]] = r["id"]
        return out

    def export_records(self, split: str | None = None, *, human_only: bool = True
                       ) -> DatasetRecords:
        """The dataset (or one split) as records whose files point into the media folder.
        human_only: export only human boxes (what a labelled dataset means); False adds
        model boxes (with their source and score)."""
        images = self.list_images(split=split)
        boxes = self.boxes_for_images([i["id"] for i in images],
                                      source="human" if human_only else None)
        stix: dict[int, list[int | None]] = {}
        for r in self._rows("SELECT image_id, stripe, row FROM stixels WHERE source = 'human' "
                            "ORDER BY image_id, stripe"):
            lst = stix.setdefault(r["image_id"], [])
            lst.extend([None] * (r["stripe"] + 1 - len(lst)))
            lst[r["stripe"]] = r["row"]
        out = DatasetRecords(classes=self.class_names())
        for im in images:
            out.images.append(ImageRecord(
                name=im["name"] or Path(im["file"]).name,
                width=im["width"], height=im["height"],
                file=Path(im["path"]),
                boxes=[BoxRecord(b["class_name"], b["x1"], b["y1"], b["x2"], b["y2"],
                                 occlusion=b["occlusion"], score=b["score"], source=b["source"])
                       for b in boxes[im["id"]]],
                split=im["split"], source=im["source"],
                depth_file=Path(im["depth_path"]) if im["depth_path"] else None,
                depth_scale=im["depth_scale"] or 1000.0,
                intrinsics=im["intrinsics"], capture_time=im["capture_time"],
                pose=im["pose"], stixels=stix.get(im["id"]),
            ))
        return out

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


class Store(JobsMixin, ModelsMixin, StoreCore):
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


def _check_class_name(name: Any) -> str:
    if not isinstance(name, str) or not name.strip():
        raise ValidationError(f"class name must be a non-empty string, got {name!r}")
    return name.strip()


def _check_colour(colour: str) -> None:
    if not isinstance(colour, str) or not _COLOUR_RE.match(colour):
        raise ValidationError(f"colour must be '#rrggbb', got {colour!r}")


def _hash_colour(name: str) -> str:
    h = int(media.sha256(name.encode())[:6], 16)
    return f"#{h:06x}"


def _check_depth_scale(scale: Any, what: str) -> float:
    try:
        s = float(scale)
    except (TypeError, ValueError):
        raise ValidationError(f"{what}: depth_scale must be a number, got {scale!r}") from None
    if not (math.isfinite(s) and s > 0):
        raise ValidationError(f"{what}: depth_scale must be > 0 (units per metre), got {scale!r}")
    return s


def _read_path(p: str | Path, what: str) -> bytes:
    try:
        with open(p, "rb") as f:
            return f.read()
    except FileNotFoundError:
        raise ValidationError(f"{what}: file {p} does not exist") from None
    except OSError as e:
        raise ValidationError(f"{what}: cannot read {p}: {e.strerror}") from None


def _rgb_bytes(rgb: Any, what: str) -> tuple[bytes, str, tuple[int, int]]:
    """(encoded bytes as stored, extension, (width, height))."""
    if isinstance(rgb, np.ndarray):
        arr = rgb
        if arr.dtype != np.uint8:
            raise ValidationError(f"{what}: RGB array must be uint8, got {arr.dtype}")
        if arr.ndim == 2:
            arr = np.repeat(arr[:, :, None], 3, axis=2)
        elif arr.ndim == 3 and arr.shape[2] == 4:
            arr = arr[:, :, :3]
        data = media.encode_rgb(arr)
        return data, ".png", (arr.shape[1], arr.shape[0])
    if isinstance(rgb, (str, Path)):
        data = _read_path(rgb, what)
    elif isinstance(rgb, (bytes, bytearray, memoryview)):
        data = bytes(rgb)
    else:
        raise ValidationError(f"{what}: expected an RGB array, image bytes or a path, "
                              f"got {type(rgb).__name__}")
    ext = media.sniff_ext(data)
    if ext is None:
        raise ValidationError(f"{what}: not an image file (PNG, JPEG, BMP, TIFF or WebP)")
    size = media.header_size(data)
    if size is None:
        size = media.decode_rgb(data, what).shape[1::-1]
    if size[0] <= 0 or size[1] <= 0:
        raise ValidationError(f"{what}: image has no pixels ({size[0]}x{size[1]})")
    return data, ext, (int(size[0]), int(size[1]))


def _depth_bytes(depth: Any, scale: float, size: tuple[int, int], what: str) -> bytes:
    """16-bit PNG bytes of the depth, checked to be the image's size."""
    if isinstance(depth, np.ndarray):
        arr = depth if depth.dtype == np.uint16 else (
            media.metres_to_depth(depth, scale) if np.issubdtype(depth.dtype, np.floating)
            else None)
        if arr is None:
            raise ValidationError(f"{what}: depth array must be uint16 or float metres, got "
                                  f"{depth.dtype}")
        if arr.ndim == 3 and arr.shape[2] == 1:
            arr = arr[:, :, 0]
        data = media.encode_depth(arr)
    else:
        data = _read_path(depth, f"{what} depth") if isinstance(depth, (str, Path)) else (
            bytes(depth) if isinstance(depth, (bytes, bytearray, memoryview)) else None)
        if data is None:
            raise ValidationError(f"{what}: depth must be an array, PNG bytes or a path, got "
                                  f"{type(depth).__name__}")
        arr = media.decode_depth(data, f"{what} depth")
        if not data.startswith(b"\x89PNG"):
            data = media.encode_depth(arr)
    if (arr.shape[1], arr.shape[0]) != tuple(size):
        raise ValidationError(f"{what}: depth is {arr.shape[1]}x{arr.shape[0]} but the image is "
                              f"{size[0]}x{size[1]}; depth must be aligned to the colour image")
    return data


def _box_key(class_id: int, b: dict) -> tuple:
    return (class_id, round(b["x1"], 3), round(b["y1"], 3), round(b["x2"], 3),
            round(b["y2"], 3), b["source"])


def _prepare_record(rec: ImageRecord, index: int, keep: bool = True) -> dict:
    """Read and validate one ImageRecord (no writes). Errors name the image and the box."""
    what = f"image {rec.name!r}" if getattr(rec, "name", None) else f"image #{index}"
    if rec.data is not None:
        data, ext, size = _rgb_bytes(rec.data, what)
    elif rec.file is not None:
        data, ext, size = _rgb_bytes(rec.file, what)
    else:
        raise ValidationError(f"{what}: has neither a file nor data")
    w, h = size
    try:
        rw, rh = int(rec.width or 0), int(rec.height or 0)
    except (TypeError, ValueError):
        raise ValidationError(f"{what}: width/height must be integers, got "
                              f"{rec.width!r}x{rec.height!r}") from None
    if (rw or rh) and (rw, rh) != (w, h):
        raise ValidationError(f"{what}: the annotation says {rw}x{rh} but the file is {w}x{h}")
    _check_choice(rec.split, SPLITS, f"split for {what}:")
    _check_choice(rec.source, IMAGE_SOURCES, f"image source for {what}:")
    boxes = []
    lo_w, hi_w, lo_h, hi_h = -_EDGE_TOL, w + _EDGE_TOL, -_EDGE_TOL, h + _EDGE_TOL
    for j, b in enumerate(rec.boxes):
        x1, y1, x2, y2, score = b.x1, b.y1, b.x2, b.y2, b.score
        # Fast path for the common, valid box (bounded comparisons also reject NaN/inf);
        # anything else goes through the checks that explain what is wrong.
        if not (type(x1) in _NUM and type(y1) in _NUM and type(x2) in _NUM
                and type(y2) in _NUM and lo_w <= x1 < x2 <= hi_w and lo_h <= y1 < y2 <= hi_h
                and b.occlusion in OCCLUSION_LEVELS and b.source == "human"
                and (score is None or type(score) in _NUM and math.isfinite(score))):
            where = f"{what} box #{j} ({b.class_name})"
            x1, y1, x2, y2 = _box_coords(x1, y1, x2, y2, w, h, where)
            _check_choice(b.occlusion, OCCLUSION_LEVELS, f"occlusion level in {where}:")
            try:
                _check_box_source(b.source)
            except ValidationError as e:
                raise ValidationError(f"{where}: {e}") from None
            score = _check_score(score, where)
        else:
            x1, y1, x2, y2 = float(x1), float(y1), float(x2), float(y2)
            if x1 < 0 or y1 < 0 or x2 > w or y2 > h:
                x1, y1, x2, y2 = max(x1, 0.0), max(y1, 0.0), min(x2, float(w)), min(y2, float(h))
            score = None if score is None else float(score)
        boxes.append((b.class_name, x1, y1, x2, y2, b.source, score, b.occlusion))
    depth = None
    if rec.depth_data is not None or rec.depth_file is not None:
        scale = _check_depth_scale(rec.depth_scale, what)
        src = rec.depth_data if rec.depth_data is not None else Path(rec.depth_file)
        depth = _depth_bytes(src, scale, (w, h), what)
    stixels = None
    if rec.stixels is not None:
        stixels = [StoreCore._check_stixel_row(r, h, f"{what} stripe {k}")
                   for k, r in enumerate(rec.stixels)]
    px, py, pyaw = _pose_tuple(rec.pose)
    row = {"sha256": media.sha256(data), "name": rec.name, "width": w, "height": h,
           "split": rec.split, "source": rec.source,
           "depth_scale": float(rec.depth_scale) if depth is not None else None,
           "intrinsics": _intrinsics_dict(rec.intrinsics), "capture_time": rec.capture_time,
           "pose_x": px, "pose_y": py, "pose_yaw": pyaw}
    # Past a memory budget, bytes read from a file are dropped and read again when written,
    # so an import of many thousand photos does not hold them all in memory.
    return {"sha256": row["sha256"], "data": data if keep or rec.data is not None else None,
            "file": rec.file, "what": what, "ext": ext, "depth": depth, "row": row,
            "boxes": boxes, "stixels": stixels}
