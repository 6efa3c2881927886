"""Whole-dataset import and export (labeling.records.DatasetRecords <-> the store).
Composed into `Store` (labeling/store.py).

import_records validates everything first (pass 1, no writes), then writes media files and rows
in ONE transaction, so a failed import leaves neither rows nor files behind; re-importing the
same data is a no-op. export_records gives records whose files point into the media folder.
"""

from __future__ import annotations

import contextlib
import functools
import itertools
import math
import operator
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from labeling import media
from labeling.bulk import gc_paused
from labeling.errors import UnknownClasses, ValidationError
from labeling.media_copier import MediaCopier, worth_it
from labeling.records import OCCLUSION_LEVELS, SPLITS, BoxRecord, DatasetRecords, ImageRecord
from labeling.store_boxes import _CHUNK
from labeling.store_part import StorePart
from labeling.validate import (
    _EDGE_TOL,
    _NUM,
    IMAGE_SOURCES,
    _box_coords,
    _check_box_source,
    _check_choice,
    _check_class_name,
    _check_depth_scale,
    _check_score,
    _check_stixel_row,
    _depth_bytes,
    _intrinsics_dict,
    _now,
    _pose_tuple,
    _read_path,
    _rgb_bytes,
)

_KEEP_BYTES = 512 * 2**20  # import_records keeps this much image data in memory between passes


class RecordsMixin(StorePart):
    """import_records / export_records."""

    def import_records(self, records: DatasetRecords, *, add_classes: bool = False,
                       progress: Any = None) -> dict:
        """Import a whole dataset in ONE transaction; returns counts.

        Everything is validated before anything is written; on any error no row and no media
        file is left behind. Classes are matched by name; unknown ones raise UnknownClasses
        (listing them) unless add_classes. Images already stored (same bytes) are reused and
        boxes identical to ones they already have are skipped, so re-importing is a no-op.
        `progress`, if given, is called as progress(done, total) while reading images.
        """
        with gc_paused():  # ~10^5 row tuples and prepared records (labeling/bulk.py)
            return self._import_records(records, add_classes, progress)

    def _import_records(self, records: DatasetRecords, add_classes: bool, progress: Any) -> dict:
        used = _class_names_used(records)
        _classes_to_add(used, self.class_names(), add_classes)  # fail before reading files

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

        with self._lock, self._foreign_keys_off():
            return self._write_import(used, prepared, add_classes)

    @contextlib.contextmanager
    def _foreign_keys_off(self) -> Iterator[None]:
        """SQLite's foreign-key checks off for one bulk write (a fifth of the time of 50,000
        box inserts): import_records takes every image and class id it writes from rows
        it reads inside its own transaction, so a check could only confirm them. (The pragma
        is a no-op inside a transaction, so an enclosing one keeps the checks on.)"""
        conn = self._conn
        if conn.in_transaction:
            yield
            return
        conn.execute("PRAGMA foreign_keys = OFF")
        try:
            yield
        finally:
            conn.execute("PRAGMA foreign_keys = ON")

    def _write_import(self, used: list[str], prepared: list[dict], add_classes: bool) -> dict:
        """Pass 2 of import_records: media files and rows, in one transaction."""
        with self.atomic():
            known = {c["name"]: c["id"] for c in self.classes()}  # as of this transaction
            wanted = _classes_to_add(used, list(known), add_classes)
            for n in wanted:
                known[n] = self.add_class(n)
            counts = {"images": 0, "images_existing": 0, "boxes": 0, "boxes_skipped": 0,
                      "stixels": 0, "classes_added": list(wanted)}
            existing = self._ids_by_sha([p["sha256"] for p in prepared])
            new_prepared = [p for p in prepared if p["sha256"] not in existing]
            for p in prepared:
                if p["sha256"] in existing:
                    p["image_id"] = existing[p["sha256"]]
            # (bytes or None: read again from the source path; path; ext; sha256; for errors)
            items: list[tuple[bytes | None, Any, str, str, str]] = []
            for p in new_prepared:
                items.append((p.pop("data"), p["file"], p["ext"], p["sha256"], p["what"]))
                if p["depth"] is not None:
                    p["depth_sha"] = media.sha256(p["depth"])
                    items.append((p["depth"], None, ".png", p["depth_sha"], f"{p['what']} depth"))
            if not worth_it(len(items)):
                # files first (recorded, so a rollback removes them), then the rows
                for rel, new in self.media.put_many(
                        [(functools.partial(_read_again, src, what, sha) if data is None else data, ext, sha)
                         for data, src, ext, sha, what in items]):
                    self._created_media(rel, new)
                self._import_rows(prepared, new_prepared, existing, known, counts)
                return counts
            # many files: a helper process writes them while the rows go in (see
            # labeling/media_copier.py); the commit waits for its report
            copier = MediaCopier(self.media)
            copier.send(items)
            try:
                self._import_rows(prepared, new_prepared, existing, known, counts)
            except BaseException:
                copier.abandon()
                raise
            for rel, new in copier.result():
                self._created_media(rel, new)
        return counts

    def _import_rows(self, prepared: list[dict], new_prepared: list[dict],
                     existing: dict[str, int], known: dict[str, int], counts: dict) -> None:
        """The row half of import_records (inside its transaction)."""
        have: dict[int, set] = {}
        old_ids = [p["image_id"] for p in prepared if p["sha256"] in existing]
        if old_ids:
            for iid, bxs in self.boxes_for_images(old_ids).items():
                have[iid] = {_box_key(b["class_id"], b) for b in bxs}
        # The common case: no image already has boxes, and every box is human, unscored,
        # occlusion unknown -- six parameters a row instead of nine (the rest are SQL
        # constants). Checked with C-level iteration (map/itemgetter) over all boxes.
        plain = not have and all(map(_PLAIN.__eq__, map(_BOX_TAIL, itertools.chain.from_iterable(
            p["boxes"] for p in prepared))))
        new_rows = []
        rel_path = self.media.rel_path
        for p in new_prepared:
            depth = p.pop("depth")
            boxes = p["boxes"]
            p["row"].update(
                file=rel_path(p["sha256"], p["ext"]),
                depth_file=(None if depth is None else rel_path(p["depth_sha"], ".png")),
                n_boxes=len(boxes),
                n_pending=0 if plain else sum(map("human".__ne__, map(_BOX_SOURCE, boxes))))
            new_rows.append(p["row"])
        for p, iid in zip(new_prepared, self._insert_image_rows(new_rows), strict=True):
            p["image_id"] = iid
        counts["images"] = len(new_prepared)
        counts["images_existing"] = len(prepared) - len(new_prepared)

        tuples: list[tuple] = []
        now = _now()
        for p in prepared:
            iid = p["image_id"]
            seen = have.get(iid)
            if plain:
                tuples += [(iid, known[n], x1, y1, x2, y2)
                           for n, x1, y1, x2, y2, _s, _c, _o in p["boxes"]]
                continue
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
        with gc_paused():  # one record per image and box (labeling/bulk.py)
            return self._export_records(split, human_only)

    def _export_records(self, split: str | None, human_only: bool) -> DatasetRecords:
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


_PLAIN = ("human", None, "unknown")  # (source, score, occlusion) of most imported boxes
_BOX_TAIL = operator.itemgetter(5, 6, 7)  # of a prepared box tuple
_BOX_SOURCE = operator.itemgetter(5)
_BOX_FIELDS = operator.attrgetter("class_name", "x1", "y1", "x2", "y2", "source", "score",
                                  "occlusion")


def _read_again(path: Any, what: str, digest: str) -> bytes:
    """A source file read again at write time (past the memory budget), refused when its bytes
    are no longer the ones checked and hashed: a media file must hold what its name says."""
    data = _read_path(path, what)
    if media.sha256(data) != digest:
        raise ValidationError(f"{what}: file {path} changed during the import")
    return data


def _class_names_used(records: DatasetRecords) -> list[str]:
    """Every class name the records name (their class list, then their boxes'), once each."""
    return list(dict.fromkeys(itertools.chain(
        records.classes, (b.class_name for im in records.images for b in im.boxes))))


def _classes_to_add(used: list[str], known: list[str], add_classes: bool) -> list[str]:
    """The names in `used` the store lacks (`known`: its class names); raises
    UnknownClasses (listing them) unless add_classes."""
    have = set(known)
    wanted = [n for n in used if n not in have]
    if wanted and not add_classes:
        raise UnknownClasses(
            f"unknown classes: {', '.join(map(repr, wanted))} (add them with --add-classes "
            f"or rename them to one of {', '.join(known)})"
        )
    for n in wanted:
        _check_class_name(n)
    return wanted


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
    fw, fh = float(w), float(h)
    for j, (b, t) in enumerate(zip(rec.boxes, map(_BOX_FIELDS, rec.boxes), strict=True)):
        _n, x1, y1, x2, y2, src, score, occ = t
        # Fastest path: float coordinates already inside the image, a human box without a
        # score -- the tuple is stored as it is (what the other two paths would make of it).
        if (type(x1) is float and type(y1) is float and type(x2) is float
                and type(y2) is float and 0.0 <= x1 < x2 <= fw and 0.0 <= y1 < y2 <= fh
                and src == "human" and score is None and occ in OCCLUSION_LEVELS):
            boxes.append(t)
            continue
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
        stixels = [_check_stixel_row(r, h, f"{what} stripe {k}")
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
