"""Whole-dataset import and export (labeling.records.DatasetRecords <-> the store).
Composed into `Store` (labeling/store.py).

import_records validates everything first (pass 1, no writes), then writes media files and rows
in ONE transaction, so a failed import leaves neither rows nor files behind; re-importing the
same data is a no-op. export_records gives records whose files point into the media folder.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from labeling import media
from labeling.bulk import gc_paused
from labeling.import_prep import (
    _box_key,
    _class_names_used,
    _classes_to_add,
    _prepare_record,
    _read_again,
    add_prepared,
    all_plain,
    box_tuples,
    image_tuples,
    skip_entry,
)
from labeling.media_copier import MediaCopier, worth_it
from labeling.media_input import BadMediaFile
from labeling.records import BoxRecord, DatasetRecords, ImageRecord
from labeling.store_boxes import _CHUNK
from labeling.store_import_scan import ScanImportMixin, scannable
from labeling.validate import _now

_KEEP_BYTES = 512 * 2**20  # import_records keeps this much image data in memory between passes


class RecordsMixin(ScanImportMixin):
    """import_records / export_records."""

    def import_records(self, records: DatasetRecords, *, add_classes: bool = False,
                       progress: Any = None, skip_bad: bool = False) -> dict:
        """Import a whole dataset in ONE transaction; returns counts.

        Everything is validated before anything is written; on any error no row and no media
        file is left behind. Every image and depth file is decoded in full first
        (labeling/media_input.py): one that is not a whole image (missing, truncated, over
        the pixel limit, ...) refuses the import, naming it, or with `skip_bad` is left out
        with its record and listed in counts["skipped"] ({name, file, error} each). Classes
        are matched by name; unknown ones raise UnknownClasses (listing them) unless
        add_classes. Images already stored (same bytes) are reused and boxes identical to
        ones they already have are skipped, so re-importing is a no-op. `progress`, if
        given, is called as progress(done, total) while reading images.
        """
        with gc_paused():  # ~10^5 row tuples and prepared records (labeling/bulk.py)
            return self._import_records(records, add_classes, progress, skip_bad)

    def _import_records(self, records: DatasetRecords, add_classes: bool, progress: Any,
                        skip_bad: bool) -> dict:
        used = _class_names_used(records)
        _classes_to_add(used, self.class_names(), add_classes)  # fail before reading files
        if scannable(records.images):  # many image files: a helper reads, hashes and writes them
            return self._import_scanned(records, used, add_classes, progress, skip_bad)

        # Pass 1: read, hash and validate everything (no writes).
        prepared: list[dict] = []
        by_sha: dict[str, dict] = {}
        skipped: list[dict] = []
        total = len(records.images)
        budget = _KEEP_BYTES
        for k, rec in enumerate(records.images):
            try:
                p = _prepare_record(rec, k, keep=budget > 0)
            except BadMediaFile as e:
                if not skip_bad:
                    raise
                skipped.append(skip_entry(rec, e))
            else:
                budget -= len(p["data"] or b"")
                add_prepared(p, by_sha, prepared)
            if progress is not None:
                progress(k + 1, total)

        with self._lock, self._foreign_keys_off():
            counts = self._write_import(used, prepared, add_classes)
        counts["skipped"], counts["images_skipped"] = skipped, len(skipped)
        return counts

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
            known, counts = self._import_classes(used, add_classes)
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
            copier = MediaCopier.write(self.media, items)
            try:
                self._import_rows(prepared, new_prepared, existing, known, counts)
            except BaseException:
                copier.abandon()
                raise
            for rel, new in copier.result():
                self._created_media(rel, new)
        return counts

    def _import_classes(self, used: list[str], add_classes: bool) -> tuple[dict[str, int], dict]:
        """Inside the import's transaction: the class ids by name, with the missing classes
        added (or UnknownClasses), and the counts dict the import returns."""
        known = {c["name"]: c["id"] for c in self.classes()}  # as of this transaction
        wanted = _classes_to_add(used, list(known), add_classes)
        for n in wanted:
            known[n] = self.add_class(n)
        return known, {"images": 0, "images_existing": 0, "boxes": 0, "boxes_skipped": 0,
                       "stixels": 0, "classes_added": list(wanted), "images_skipped": 0,
                       "skipped": []}

    def _import_rows(self, prepared: list[dict], new_prepared: list[dict],
                     existing: dict[str, int], known: dict[str, int], counts: dict) -> None:
        """The row half of import_records (inside its transaction)."""
        have: dict[int, set] = {}
        old_ids = [p["image_id"] for p in prepared if p["sha256"] in existing]
        if old_ids:
            for iid, bxs in self.boxes_for_images(old_ids).items():
                have[iid] = {_box_key(b["class_id"], b) for b in bxs}
        plain = all_plain(prepared, have)
        first = self._next_image_id()
        self._insert_image_tuples(image_tuples(new_prepared, plain, self.media.rel_path,
                                               first, _now()))
        for k, p in enumerate(new_prepared):
            p["image_id"] = first + k
        counts["images"] = len(new_prepared)
        counts["images_existing"] = len(prepared) - len(new_prepared)
        tuples = box_tuples(prepared, have, plain, known, counts)
        counts["boxes"] = self._insert_box_tuples(
            tuples, counted={p["image_id"] for p in new_prepared}, now=_now())
        self._insert_import_stixels(prepared, existing, counts)

    def _insert_import_stixels(self, prepared: list[dict], existing: dict[str, int],
                               counts: dict) -> None:
        """The records' stixel rows: for new images, and for stored ones without human rows."""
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
