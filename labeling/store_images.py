"""The `images` table, `store.images`: rows, their media (RGB and aligned depth), filtered reads.

Images are content-addressed (sha256 of the RGB bytes), so adding the same bytes twice returns
the existing id. The filtered reads (find / ids / count / next / prev) share one filter set:
split, class_name, unlabeled, needs_review, source; the class filter asks `store.classes`.
next / prev step in id order, or (order="useful") by labeling/ranking.py's usefulness score.
Claims (the `claims` table): an operator takes a batch of images (`claim`, `claim_next`), one
operator per image, until `release`; `claimed_by` says who holds one.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterable, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from sqlite_utils.db import NotFoundError

from labeling import media
from labeling.errors import NotFound, StoreError, ValidationError
from labeling.ranking import latest_suggestion_run, rank_images
from labeling.records import SPLITS
from labeling.store_classes import Classes
from labeling.store_core import StoreCore, TableBase
from labeling.validate import (
    IMAGE_SOURCES,
    _check_choice,
    _check_depth_scale,
    _depth_bytes,
    _dumps,
    _intrinsics_dict,
    _loads,
    _now,
    _pose_tuple,
    _rgb_bytes,
)

# The keyword filters of find / ids / count / next / prev (see find()).
IMAGE_FILTERS = frozenset({"split", "class_name", "unlabeled", "needs_review", "source",
                           "free_for"})


class Images(TableBase):
    """Methods on the `images` table and the media files it points to."""

    name = "images"

    def __init__(self, core: StoreCore, classes: Classes) -> None:
        super().__init__(core)
        self._classes = classes
        self.media = core.media

    def add(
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
        existing = self._core.scalar("SELECT id FROM images WHERE sha256 = ?", (digest,))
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
        with self._core.atomic():
            existing = self._core.scalar("SELECT id FROM images WHERE sha256 = ?", (digest,))
            if existing is not None:
                return int(existing)
            rel = self._core.created_media(*self.media.put(data, ext, digest))
            depth_rel = None
            if depth_bytes is not None:
                depth_rel = self._core.created_media(*self.media.put(depth_bytes, ".png"))
            self.table.insert({
                "sha256": digest, "file": rel, "name": name, "width": w, "height": h,
                "depth_file": depth_rel, "depth_scale": depth_scale if depth_rel else None,
                "intrinsics": _dumps(intr), "split": split, "source": source,
                "capture_time": capture_time, "pose_x": px, "pose_y": py, "pose_yaw": pyaw,
                "meta": _dumps(meta), "created": _now()})
            return int(self.table.last_rowid or 0)

    def get(self, image_id: int) -> dict:
        """The image row: JSON fields parsed, `pose` as (x, y, yaw) or None, plus `path`."""
        try:
            with self._core.lock:
                row = self.table.get(int(image_id))
        except (NotFoundError, TypeError, ValueError):
            raise NotFound(f"no image with id {image_id}") from None
        return self._image_dict(row)

    def by_sha(self, sha256: str) -> dict | None:
        row = self._core.row("SELECT * FROM images WHERE sha256 = ?", (sha256,))
        return None if row is None else self._image_dict(row)

    def _image_dict(self, row: dict) -> dict:
        _loads(row, ("intrinsics", "meta"))
        row["pose"] = (None if row["pose_x"] is None
                       else (row["pose_x"], row["pose_y"], row["pose_yaw"]))
        row["path"] = str(self.media.path(row["file"]))
        row["depth_path"] = str(self.media.path(row["depth_file"])) if row["depth_file"] else None
        row["flagged"] = bool(row["flagged"])
        return row

    def path(self, image_id: int) -> Path:
        return Path(self.get(image_id)["path"])

    def load_rgb(self, image_id: int) -> np.ndarray:
        """HxWx3 uint8 RGB."""
        img = self.get(image_id)
        return media.decode_rgb(self._read_media(img["file"]), img["path"])

    def load_depth(self, image_id: int) -> np.ndarray | None:
        """HxW uint16 as stored (divide by image(id)['depth_scale'] for metres); None if the
        image has no depth."""
        img = self.get(image_id)
        if not img["depth_file"]:
            return None
        return media.decode_depth(self._read_media(img["depth_file"]), img["depth_path"])

    def load_depth_m(self, image_id: int) -> np.ndarray | None:
        """HxW float32 metres; pixels without a return (stored 0) are NaN, so means and
        medians over a box never mistake "no data" for "touching the lens"."""
        img = self.get(image_id)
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
        if not self._core.execute("UPDATE images SET split = ? WHERE id = ?",
                                  (split, image_id)).rowcount:
            raise NotFound(f"no image with id {image_id}")

    def set_splits(self, image_ids: Iterable[int], split: str) -> int:
        """Move many images to one split in one transaction; returns how many changed."""
        _check_choice(split, SPLITS, "split")
        with self._core.atomic():
            cur = self._core.executemany(
                "UPDATE images SET split = ? WHERE id = ?", [(split, i) for i in image_ids]
            )
            return cur.rowcount

    def set_flag(self, image_id: int, flagged: bool = True) -> None:
        """Flag an image for review (shows up under needs_review)."""
        if not self._core.execute("UPDATE images SET flagged = ? WHERE id = ?",
                                  (int(bool(flagged)), image_id)).rowcount:
            raise NotFound(f"no image with id {image_id}")

    def update(self, image_id: int, **fields: Any) -> None:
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
        try:
            with self._core.atomic():
                self.table.update(image_id, sets)
        except NotFoundError:
            raise NotFound(f"no image with id {image_id}") from None

    def delete(self, image_id: int) -> None:
        """Delete an image row with its boxes, stixels and detections (media files are shared
        by content, so they stay; see `Store.gc_media`)."""
        try:
            with self._core.atomic():
                self.table.delete(image_id)
        except NotFoundError:
            raise NotFound(f"no image with id {image_id}") from None

    def media_in_use(self) -> set[str]:
        """Relative paths of every media file an image row names (colour and depth)."""
        return set(self._core.column(
            "SELECT file FROM images UNION SELECT depth_file FROM images "
            "WHERE depth_file IS NOT NULL"))

    def media_rows(self) -> list[tuple[int, str, str, str | None]]:
        """(image id, sha256, file, depth_file) of every image, in id order (`hazardnav check`)."""
        with self._core.lock:
            return [(int(r[0]), str(r[1]), str(r[2]), r[3]) for r in self._core.conn.execute(
                "SELECT id, sha256, file, depth_file FROM images ORDER BY id")]

    # ---- filtered reads (the UI's next/previous) ---------------------------------
    def _filters(self, split: str | None, class_name: str | None, unlabeled: bool | None,
                 needs_review: bool | None, source: str | None,
                 with_class: bool = True, free_for: str | None = None
                 ) -> tuple[list[str], list[Any], int | None]:
        where: list[str] = []
        params: list[Any] = []
        if free_for is not None:  # not claimed by another operator (claims are exclusive)
            where.append("NOT EXISTS (SELECT 1 FROM claims c WHERE c.image_id = i.id "
                         "AND c.operator != ?)")
            params.append(free_for)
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
            cid = self._classes.id_of(class_name)
            if with_class:
                where.append(
                    "EXISTS (SELECT 1 FROM boxes b WHERE b.image_id = i.id AND b.class_id = ?)"
                )
                params.append(cid)
        return where, params, cid

    def _select(self, columns: str, split: str | None, class_name: str | None,
                unlabeled: bool | None, needs_review: bool | None, source: str | None,
                free_for: str | None = None) -> tuple[str, list[Any], str]:
        """(SELECT ... FROM ... WHERE ..., params, ordering column) for the filters.

        A class filter drives the query from the (class_id, image_id) index, DISTINCT in index
        order, so its cost follows the boxes of that class rather than the number of images.
        """
        where, params, cid = self._filters(split, class_name, unlabeled, needs_review, source,
                                           with_class=False, free_for=free_for)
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

    def find(self, split: str | None = None, class_name: str | None = None,
                    unlabeled: bool | None = None, needs_review: bool | None = None,
                    source: str | None = None, limit: int | None = None,
                    offset: int = 0, free_for: str | None = None) -> list[dict]:
        """Images matching every filter given, in id order. needs_review = has unreviewed
        boxes from a model, or flagged; unlabeled = has no boxes at all; free_for = not
        claimed by an operator other than this one (so Next does not walk into their batch)."""
        sql, params, order = self._select("i.*", split, class_name, unlabeled, needs_review,
                                          source, free_for)
        sql += f" ORDER BY {order} LIMIT ? OFFSET ?"
        params += [-1 if limit is None else int(limit), int(offset)]
        return [self._image_dict(r) for r in self._core.rows(sql, params)]

    def ids(self, split: str | None = None, class_name: str | None = None,
                  unlabeled: bool | None = None, needs_review: bool | None = None,
                  source: str | None = None, free_for: str | None = None) -> list[int]:
        """Just the ids (cheap for training sets of thousands of images)."""
        sql, params, order = self._select("i.id", split, class_name, unlabeled, needs_review,
                                          source, free_for)
        return [int(i) for i in self._core.column(f"{sql} ORDER BY {order}", params)]

    def count(self, split: str | None = None, class_name: str | None = None,
                     unlabeled: bool | None = None, needs_review: bool | None = None,
                     source: str | None = None, free_for: str | None = None) -> int:
        sql, params, _ = self._select("COUNT(*)", split, class_name, unlabeled, needs_review,
                                      source, free_for)
        return int(self._core.scalar(sql, params))

    def _neighbour(self, ref_id: int | None, forward: bool, filters: dict) -> dict | None:
        bad = set(filters) - IMAGE_FILTERS
        if bad:
            raise ValidationError(f"unknown image filter(s): {', '.join(sorted(bad))}")
        where, params, cid = self._filters(
            filters.get("split"), filters.get("class_name"), filters.get("unlabeled"),
            filters.get("needs_review"), filters.get("source"), with_class=False,
            free_for=filters.get("free_for"),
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
        row = self._core.row(sql, params)
        return None if row is None else self._image_dict(row)

    def next(self, after_id: int | None = None, *, order: str = "id", run_id: int | None = None,
             skip: Iterable[int] = (), **filters: Any) -> dict | None:
        """The image after `after_id` matching the filters; None at the end. Filters as in
        find().

        order "id" (default): the first image with id > after_id (after_id None: the first).
        order "useful": the most useful image to label (labeling/ranking.py) other than
        after_id and the ids in `skip` (the caller passes the images it has already shown,
        since labelling an image changes its score), ranked by `run_id` (default: the newest
        pre-annotate / detect run of the active detector; ValidationError when there is none).
        """
        if order == "id":
            return self._neighbour(after_id, True, filters)
        ranked = self._ranked(order, run_id, filters)
        left = set(int(i) for i in skip) | ({int(after_id)} if after_id is not None else set())
        return next((self.get(i) for i in ranked if i not in left), None)

    def prev(self, before_id: int | None = None, *, order: str = "id",
             run_id: int | None = None, **filters: Any) -> dict | None:
        """The image before `before_id` matching the filters (None: the last one). order
        "useful": the image ranked just above before_id now (None: it is the first; before_id
        None or not ranked: the least useful one)."""
        if order == "id":
            return self._neighbour(before_id, False, filters)
        ranked = self._ranked(order, run_id, filters)
        if not ranked:
            return None
        if before_id is None or int(before_id) not in ranked:
            return self.get(ranked[-1])
        k = ranked.index(int(before_id))
        return self.get(ranked[k - 1]) if k > 0 else None

    def _ranked(self, order: str, run_id: int | None, filters: dict) -> list[int]:
        """Image ids matching the filters, most useful first (order "useful")."""
        if order != "useful":
            raise ValidationError(f"unknown image order {order!r}: expected 'id' or 'useful'")
        bad = set(filters) - IMAGE_FILTERS
        if bad:
            raise ValidationError(f"unknown image filter(s): {', '.join(sorted(bad))}")
        if run_id is None:
            run_id = latest_suggestion_run(self._core)
            if run_id is None:
                raise ValidationError("no pre-annotate or detect run of the active detector to "
                                      "rank images by: run `hazardnav pre-annotate` first")
        return [r.image_id for r in rank_images(self._core, run_id,
                                                image_ids=self.ids(**filters))]

    def add_rows(self, rows: Sequence[dict]) -> list[int]:
        """Bulk insert of image rows whose media files are already in place (generators,
        benchmarks). Keys: sha256, file, width, height; optional name, split, source,
        depth_file, depth_scale, intrinsics (dict), capture_time, pose_x/y/yaw, meta (dict).
        One transaction; returns the new ids in order. Duplicate sha256 raise ValidationError."""
        rows = [{k: v for k, v in r.items() if k not in ("n_boxes", "n_pending")} for r in rows]
        with self._core.atomic():
            return self._insert_rows(rows)

    def _insert_rows(self, rows: Sequence[dict]) -> list[int]:
        first = self.next_id()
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
        self.insert_tuples(tuples)
        return list(range(first, first + len(rows)))

    def next_id(self) -> int:
        """The id the next inserted image gets: ids are given explicitly, consecutive from
        the largest + 1, so a bulk insert knows them in advance."""
        return int(self._core.scalar("SELECT COALESCE(MAX(id), 0) FROM images")) + 1

    def insert_tuples(self, tuples: Sequence[tuple]) -> None:
        """Insert checked image rows, each (id, sha256, file, name, width, height, depth_file,
        depth_scale, intrinsics JSON, split, source, capture_time, pose_x, pose_y, pose_yaw,
        meta JSON, created, n_boxes, n_pending)."""
        try:
            self._core.executemany(
                "INSERT INTO images (id, sha256, file, name, width, height, depth_file, "
                "depth_scale, intrinsics, split, source, capture_time, pose_x, pose_y, "
                "pose_yaw, meta, created, n_boxes, n_pending) "
                "VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)", tuples)
        except sqlite3.IntegrityError as e:
            raise ValidationError(f"cannot insert images: {e}") from None

    # ------------------------------------------------------------------ claims
    def claim(self, image_ids: Iterable[int], operator: str) -> list[int]:
        """Claim images for `operator` (one transaction): returns those now held by them,
        the ones another operator holds are left alone (claims are exclusive)."""
        if not operator:
            raise ValidationError("a claim needs an operator name")
        ids = list(dict.fromkeys(int(i) for i in image_ids))
        at = datetime.now(UTC).isoformat(timespec="milliseconds")
        with self._core.atomic():
            self._core.executemany(
                "INSERT OR IGNORE INTO claims (image_id, operator, at) "
                "SELECT id, ?, ? FROM images WHERE id = ?",
                [(operator, at, i) for i in ids])
            held = set(self._core.column("SELECT image_id FROM claims WHERE operator = ?",
                                         (operator,)))
        return [i for i in ids if i in held]

    def claim_next(self, operator: str, n: int = 20) -> list[int]:
        """Claim the first `n` images (id order) nobody has claimed; returns their ids."""
        with self._core.atomic():
            ids = self._core.column(
                "SELECT id FROM images WHERE id NOT IN (SELECT image_id FROM claims) "
                "ORDER BY id LIMIT ?", (int(n),))
            return self.claim(ids, operator)

    def release(self, image_ids: Iterable[int], operator: str) -> int:
        """Give back `operator`'s claims on these images; returns how many went."""
        with self._core.atomic():
            return self._core.executemany(
                "DELETE FROM claims WHERE image_id = ? AND operator = ?",
                [(int(i), operator) for i in image_ids]).rowcount

    def claims_of(self, operator: str) -> list[int]:
        """The images `operator` holds, in id order (to give them back)."""
        return [int(i) for i in self._core.column(
            "SELECT image_id FROM claims WHERE operator = ? ORDER BY image_id", (operator,))]

    def claimed_by(self, image_id: int) -> str | None:
        """The operator holding a claim on this image, or None."""
        v = self._core.scalar("SELECT operator FROM claims WHERE image_id = ?", (int(image_id),))
        return None if v is None else str(v)
