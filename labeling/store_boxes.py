"""The `boxes` table, `store.boxes`: add, read, versioned update/delete, review, bulk inserts.

Every box carries an integer `version`; update / delete name the version they saw and raise
VersionConflict (changing nothing) when someone else changed the box meanwhile. The images'
n_boxes / n_pending counters are kept by a trigger, or, for bulk inserts, once per image by
`insert_tuples` (which import_records uses too). Class names are resolved by `store.classes`.

Masks: a box may carry an instance mask (labeling/masks.py's stored shape, the `mask` column as
JSON text, NULL = none). Every box dict read here has key "mask" (dict or None). A mask is
checked against the image's size; a box given a mask without coordinates gets the mask's
extent as its box (add, and update when the mask changes and no coordinate does);
`update(..., mask=CLEAR)` removes it. A mask change bumps the version like any edit, so
`signature` sees it.

History: every add / update / delete / set_review writes one `box_history` row (who, when as
ISO UTC time, the box before and after as JSON) inside the edit's own transaction, so an edit
and its history row commit or roll back together; `history(image_id)` reads them back. The
author of a row is the edit's `author` (update's `author` change, or delete's / set_review's
`author` argument), else the box's stored author. Bulk inserts (add_rows, insert_tuples, hence
imports) write no history: the import itself is the record of where those boxes came from.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from datetime import UTC, datetime
from typing import Any

from labeling.errors import NotFound, ValidationError, VersionConflict
from labeling.masks import CLEAR, Mask, check_mask, dumps_mask, loads_mask, mask_box
from labeling.records import OCCLUSION_LEVELS
from labeling.store_classes import Classes
from labeling.store_core import StoreCore, TableBase
from labeling.validate import (
    REVIEW_STATES,
    _box_coords,
    _check_box_source,
    _check_choice,
    _check_fraction,
    _check_score,
    _now,
)

_CHUNK = 500  # max SQL parameters per IN (...) query chunk
_REBUILD_MIN = 5000  # bulk inserts of at least this many boxes may rebuild the box indexes
_BOX_FIELDS = (
    "class_name", "class_id", "x1", "y1", "x2", "y2", "source", "score", "occlusion",
    "occlusion_fraction", "review", "author", "mask",
)
_BOX_SELECT = (
    "SELECT b.id, b.image_id, b.class_id, c.name AS class_name, b.x1, b.y1, b.x2, b.y2, "
    "b.source, b.score, b.occlusion, b.occlusion_fraction, b.review, b.author, b.created, "
    "b.updated, b.version, b.mask FROM boxes b JOIN classes c ON c.id = b.class_id"
)


def _parsed(rows: list[dict]) -> list[dict]:
    """Rows with their stored mask JSON as the dict (None when the box has none)."""
    for r in rows:
        m = r["mask"]
        r["mask"] = loads_mask(m) if m else None
    return rows


def _iso_now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


def _box_json(box: dict | None) -> str | None:
    return None if box is None else json.dumps(box, sort_keys=True, default=str)


class Boxes(TableBase):
    """Methods on the `boxes` table."""

    name = "boxes"

    def __init__(self, core: StoreCore, classes: Classes) -> None:
        super().__init__(core)
        self._classes = classes

    def add_rows(self, rows: Sequence[dict]) -> int:
        """Bulk insert of already-validated box rows (image_id, class_id, x1..y2; optional
        source, score, occlusion, occlusion_fraction, review, author, mask). One transaction.
        Masks (the only part not taken as validated) are checked against their images."""
        with self._core.atomic():
            return self._insert_rows(rows)

    def _insert_rows(self, rows: Sequence[dict]) -> int:
        now = _now()
        masked = any(r.get("mask") is not None for r in rows)
        sizes: dict[int, tuple[int, int]] = {}
        if masked:
            ids = sorted({int(r["image_id"]) for r in rows if r.get("mask") is not None})
            for k in range(0, len(ids), _CHUNK):
                chunk = ids[k:k + _CHUNK]
                for im in self._core.rows("SELECT id, width, height FROM images WHERE id IN "
                                          f"({','.join('?' * len(chunk))})", chunk):
                    sizes[im["id"]] = (im["width"], im["height"])
        tuples: list[tuple] = []
        for j, r in enumerate(rows):
            t: tuple = (r["image_id"], r["class_id"], r["x1"], r["y1"], r["x2"], r["y2"],
                 r.get("source", "human"), r.get("score"), r.get("occlusion", "unknown"),
                 r.get("occlusion_fraction"), r.get("review", "unreviewed"), r.get("author"),
                 now, now)
            if masked:
                m = r.get("mask")
                if m is not None:
                    size = sizes.get(int(r["image_id"]))
                    if size is None:
                        raise NotFound(f"box row #{j}: no image with id {r['image_id']}")
                    m = check_mask(m, *size, f"box row #{j} mask")
                t = (*t, dumps_mask(m))
            tuples.append(t)
        return self.insert_tuples(tuples)

    def insert_tuples(self, tuples: Sequence[tuple], counted: set[int] | None = None,
                           now: float | None = None) -> int:
        """executemany insert of (image_id, class_id, x1, y1, x2, y2, source, score,
        occlusion, occlusion_fraction, review, author, created, updated) -- or, when `now` is
        given, of the first nine, the rest being NULL, 'unreviewed', NULL, now, now (a third
        fewer parameters to bind: imports are that much faster), or of the first six when
        every tuple has six (source 'human', score NULL, occlusion 'unknown' for all). Each of
        these may end in one more value, the box's mask as stored JSON text (or None): every
        tuple then has 15, 10 or 7 values.

        The images' box counters are updated once per image here instead of by the per-row
        trigger, which is dropped and re-created inside this transaction, so no other
        connection ever sees it missing; a big insert into a small table rebuilds the box
        indexes the same way (see below). `counted`: images inserted just now with their
        counters already set."""
        if not tuples:
            return 0
        short = now is not None
        masked = len(tuples[0]) in (7, 10, 15)
        base = len(tuples[0]) - masked
        delta: dict[int, list[int]] = {}
        rest = tuples if not counted else [t for t in tuples if t[0] not in counted]
        for t in rest:
            d = delta.setdefault(t[0], [0, 0])
            d[0] += 1
            if base > 6:
                d[1] += (short or t[10] == "unreviewed") and t[6].startswith("model:")
        cols = ("INSERT INTO boxes (image_id, class_id, x1, y1, x2, y2, source, score, "
                "occlusion, occlusion_fraction, review, author, created, updated, version"
                + (", mask) " if masked else ") "))
        tail = ",?)" if masked else ")"
        if short and base == 6:  # every box human, no score, occlusion unknown
            sql = (cols + "VALUES (?,?,?,?,?,?,'human',NULL,'unknown',NULL,'unreviewed',NULL,"
                   f"{now!r},{now!r},1" + tail)
        elif short:
            sql = (cols + f"VALUES (?,?,?,?,?,?,?,?,?,NULL,'unreviewed',NULL,{now!r},{now!r},1"
                   + tail)
        else:
            sql = cols + "VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,1" + tail
        with self._core.atomic():
            conn = self._core.conn
            trigger = self._core.scalar(
                "SELECT sql FROM sqlite_master WHERE type = 'trigger' AND name = 'boxes_ai'")
            # Into a (nearly) empty table, building the indexes once afterwards (a sort) is
            # faster than updating them row by row: drop and re-create them inside this
            # transaction, so, like the trigger, no other connection ever sees them missing.
            # Into a big table, rebuilding would cost more than it saves: keep them.
            indexes: list[tuple[str, str]] = []
            if len(tuples) >= _REBUILD_MIN and self._core.scalar(
                    "SELECT COUNT(*) FROM (SELECT 1 FROM boxes LIMIT ?)",
                    (len(tuples),)) < len(tuples):
                indexes = conn.execute(
                    "SELECT name, sql FROM sqlite_master WHERE type = 'index' AND "
                    "tbl_name = 'boxes' AND sql IS NOT NULL ORDER BY name").fetchall()
            if trigger:
                conn.execute("DROP TRIGGER boxes_ai")
            for name, _ in indexes:
                conn.execute(f'DROP INDEX "{name}"')
            try:
                conn.executemany(sql, tuples)
            finally:
                # After an error that already ended the transaction, ROLLBACK restored them.
                if conn.in_transaction:
                    for _, index_sql in indexes:
                        conn.execute(index_sql)
                    if trigger:
                        conn.execute(trigger)
            conn.executemany(
                "UPDATE images SET n_boxes = n_boxes + ?, n_pending = n_pending + ? "
                "WHERE id = ?", [(n, k, i) for i, (n, k) in delta.items()])
        return len(tuples)

    # ------------------------------------------------------------------ boxes
    def add(self, image_id: int, class_name: str | int, x1: float | None = None,
            y1: float | None = None, x2: float | None = None, y2: float | None = None, *,
            source: str = "human", score: float | None = None,
            occlusion: str = "unknown", occlusion_fraction: float | None = None,
            review: str = "unreviewed", author: str | None = None,
            mask: Mask | None = None, by: str | None = None,
            prefer_id: int | None = None) -> int:
        """Add a validated box (pixels, inside the image; class by name, or by id if int).
        `mask`: its instance mask (labeling/masks.py), checked against the image; without
        coordinates the box is the mask's extent. `by`: who adds it, for the history, when
        that is not its author (an undo restoring another operator's deleted box).
        `prefer_id`: the id to reuse when it is free, so an undone delete comes back as the
        same box (its history and any reference to it stay joined); a new id otherwise."""
        with self._core.atomic():
            img = self._core.row("SELECT width, height FROM images WHERE id = ?", (image_id,))
            if img is None:
                raise NotFound(f"no image with id {image_id}")
            where = f"box on image {image_id}"
            cid = self._classes.resolve(class_name)
            m = check_mask(mask, img["width"], img["height"], f"{where}: mask")
            coords = (x1, y1, x2, y2)
            if any(v is None for v in coords):
                if m is None or any(v is not None for v in coords):
                    raise ValidationError(f"{where}: give all of x1, y1, x2, y2, or none of "
                                          f"them and a mask")
                coords = mask_box(m, img["width"], img["height"], f"{where}: mask")
            c = _box_coords(*coords, img["width"], img["height"], where)
            _check_box_source(source)
            _check_choice(occlusion, OCCLUSION_LEVELS, "occlusion level")
            _check_choice(review, REVIEW_STATES, "review state")
            frac = _check_fraction(occlusion_fraction, where)
            sc = _check_score(score, where)
            now = _now()
            free = prefer_id is not None and self._core.row(
                "SELECT 1 FROM boxes WHERE id = ?", (int(prefer_id),)) is None
            box_id = int(self._core.execute(
                "INSERT INTO boxes (id, image_id, class_id, x1, y1, x2, y2, source, score, "
                "occlusion, occlusion_fraction, review, author, created, updated, version, "
                "mask) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,1,?)",
                (int(prefer_id) if free and prefer_id is not None else None, image_id, cid,
                 *c, source, sc, occlusion, frac, review, author, now, now, dumps_mask(m)),
            ).lastrowid or 0)
            self._log("add", None, self.get(box_id), by or author)
            return box_id

    def of_image(self, image_id: int, source: str | None = None) -> list[dict]:
        """Boxes of an image in id order, with class_name and version. source: 'human',
        'model:<id>', or 'model' for any model."""
        sql = _BOX_SELECT + " WHERE b.image_id = ?"
        params: list[Any] = [image_id]
        if source == "model":
            sql += " AND b.source LIKE 'model:%'"
        elif source is not None:
            sql += " AND b.source = ?"
            params.append(source)
        return _parsed(self._core.rows(sql + " ORDER BY b.id", params))

    def signature(self, image_id: int) -> tuple[int, int, int]:
        """(count, sum of ids, sum of versions) of an image's boxes, any source: any add,
        delete or edit by anyone changes it (a mask change too: it bumps the version), so an
        open page can tell cheaply (one indexed read) that it shows stale boxes."""
        row = self._core.row("SELECT count(*) AS n, coalesce(sum(id), 0) AS ids, "
                        "coalesce(sum(version), 0) AS versions FROM boxes "
                        "WHERE image_id = ?", (int(image_id),))
        return (int(row["n"]), int(row["ids"]), int(row["versions"])) if row else (0, 0, 0)

    def for_images(self, image_ids: Sequence[int], source: str | None = None
                         ) -> dict[int, list[dict]]:
        """Boxes of many images at once (training loaders, exports): {image_id: [box, ...]}.

        source: None (all), "model" (any model's), "labelled" (what a labelled dataset means:
        human boxes plus model suggestions an operator accepted or corrected in Annotate or
        Review), or one exact source ("human", "model:3")."""
        out: dict[int, list[dict]] = {int(i): [] for i in image_ids}
        ids = list(out)
        for k in range(0, len(ids), _CHUNK):
            chunk = ids[k:k + _CHUNK]
            sql = _BOX_SELECT + f" WHERE b.image_id IN ({','.join('?' * len(chunk))})"
            params: list[Any] = list(chunk)
            if source == "model":
                sql += " AND b.source LIKE 'model:%'"
            elif source == "labelled":
                sql += (" AND (b.source = 'human' OR (b.source LIKE 'model:%'"
                        " AND b.review IN ('accepted', 'corrected')))")
            elif source is not None:
                sql += " AND b.source = ?"
                params.append(source)
            for r in _parsed(self._core.rows(sql + " ORDER BY b.id", params)):
                out[r["image_id"]].append(r)
        return out

    def get(self, box_id: int) -> dict:
        rows = _parsed(self._core.rows(_BOX_SELECT + " WHERE b.id = ?", (box_id,)))
        if not rows:
            raise NotFound(f"no box with id {box_id}")
        return rows[0]

    def _check_version(self, box_id: int, expected_version: int) -> dict:
        found = _parsed(self._core.rows(_BOX_SELECT + " WHERE b.id = ?", (box_id,)))
        cur = found[0] if found else None
        if cur is None:
            raise NotFound(f"no box with id {box_id} (deleted by someone else?)")
        if cur["version"] != expected_version:
            raise VersionConflict(
                f"box {box_id} is at version {cur['version']}, not {expected_version}: "
                f"someone else changed it; reload and retry"
            )
        return cur

    def update(self, box_id: int, expected_version: int, **changes: Any) -> dict:
        """Apply changes if the box is still at expected_version; returns the new row
        (version + 1). Stale version -> VersionConflict, nothing changed.

        `mask`: a new mask (checked against the image; unless x1..y2 are changed too, the box
        becomes the mask's extent), None to leave the mask as it is, or
        labeling.masks.CLEAR to remove it (the box stays)."""
        bad = set(changes) - set(_BOX_FIELDS)
        if bad:
            raise ValidationError(f"cannot change box field(s) {', '.join(sorted(bad))}")
        if "mask" in changes and changes["mask"] is None:
            del changes["mask"]
        with self._core.atomic():
            cur = self._check_version(box_id, expected_version)
            img = self._core.row("SELECT width, height FROM images WHERE id = ?", (cur["image_id"],))
            assert img is not None
            new = {**cur, **changes}
            where = f"box {box_id}"
            if "mask" in changes:
                if isinstance(changes["mask"], str) and changes["mask"] == CLEAR:
                    new["mask"] = None
                else:
                    new["mask"] = check_mask(changes["mask"], img["width"], img["height"],
                                             f"{where}: mask")
                    if not {"x1", "y1", "x2", "y2"} & set(changes):
                        new["x1"], new["y1"], new["x2"], new["y2"] = mask_box(
                            new["mask"], img["width"], img["height"], f"{where}: mask")
            if "class_name" in changes:
                new["class_id"] = self._classes.resolve(changes["class_name"])
            elif "class_id" in changes:
                new["class_id"] = self._classes.resolve(int(changes["class_id"]))
            c = _box_coords(new["x1"], new["y1"], new["x2"], new["y2"],
                            img["width"], img["height"], where)
            _check_box_source(new["source"])
            _check_choice(new["occlusion"], OCCLUSION_LEVELS, "occlusion level")
            _check_choice(new["review"], REVIEW_STATES, "review state")
            frac = _check_fraction(new["occlusion_fraction"], where)
            sc = _check_score(new["score"], where)
            n = self._core.execute(
                "UPDATE boxes SET class_id = ?, x1 = ?, y1 = ?, x2 = ?, y2 = ?, source = ?, "
                "score = ?, occlusion = ?, occlusion_fraction = ?, review = ?, author = ?, "
                "mask = ?, updated = ?, version = version + 1 WHERE id = ? AND version = ?",
                (new["class_id"], *c, new["source"], sc, new["occlusion"], frac,
                 new["review"], new["author"], dumps_mask(new["mask"]), _now(), box_id,
                 expected_version),
            ).rowcount
            if n != 1:  # cannot happen under BEGIN IMMEDIATE; refuse rather than guess
                raise VersionConflict(f"box {box_id} changed while it was being updated")
            after = self.get(box_id)
            self._log("update", cur, after, changes.get("author"))
            return after

    def delete(self, box_id: int, expected_version: int, author: str | None = None) -> None:
        """Delete if still at expected_version, else VersionConflict. `author`: who deletes
        it, for the history (default: the box's stored author)."""
        with self._core.atomic():
            cur = self._check_version(box_id, expected_version)
            self._core.execute("DELETE FROM boxes WHERE id = ? AND version = ?",
                       (box_id, expected_version))
            self._log("delete", cur, None, author)

    def set_review(self, box_ids: Iterable[int], review: str, author: str | None = None) -> int:
        """Set the review state of many boxes at once (bulk accept/reject in the Review tab);
        bumps versions. Returns how many changed. `author`: who, for the history."""
        _check_choice(review, REVIEW_STATES, "review state")
        now = _now()
        ids = [int(b) for b in box_ids]
        with self._core.atomic():
            before = {b["id"]: b for k in range(0, len(ids), _CHUNK) for b in _parsed(
                self._core.rows(_BOX_SELECT + " WHERE b.id IN "
                                f"({','.join('?' * len(ids[k:k + _CHUNK]))})",
                                ids[k:k + _CHUNK]))}
            n = self._core.executemany(
                "UPDATE boxes SET review = ?, updated = ?, version = version + 1 WHERE id = ?",
                [(review, now, b) for b in ids],
            ).rowcount
            for b in dict.fromkeys(ids):
                if b in before:
                    self._log("update", before[b], self.get(b), author)
            return n

    # ------------------------------------------------------------------ history
    def _log(self, action: str, before: dict | None, after: dict | None,
             author: str | None) -> None:
        """One box_history row; the caller holds the edit's transaction."""
        box = after if after is not None else before
        assert box is not None
        self._core.execute(
            "INSERT INTO box_history (box_id, image_id, author, at, action, before, after) "
            "VALUES (?,?,?,?,?,?,?)",
            (box["id"], box["image_id"], author or box.get("author"), _iso_now(), action,
             _box_json(before), _box_json(after)))

    def history(self, image_id: int | None = None) -> list[dict]:
        """The edit history of one image's boxes (all images when None), oldest first: dicts
        id, box_id, image_id, image_name (None once the image is gone), author, at (ISO UTC),
        action ('add' | 'update' | 'delete'), before / after (the box as a dict, or None)."""
        sql = ("SELECT h.id, h.box_id, h.image_id, i.name AS image_name, h.author, h.at, "
               "h.action, h.before, h.after FROM box_history h "
               "LEFT JOIN images i ON i.id = h.image_id")
        params: list[Any] = []
        if image_id is not None:
            sql += " WHERE h.image_id = ?"
            params.append(int(image_id))
        rows = self._core.rows(sql + " ORDER BY h.id", params)
        for r in rows:
            for k in ("before", "after"):
                r[k] = json.loads(r[k]) if r[k] else None
        return rows
