"""import_records' row writer (`ImportWriter`), and its path for many image files, where a
helper process reads the files while the rows go in.

In an import of thousands of image files, reading, hashing and writing every file takes about
as long as checking the boxes and writing the rows, and the two halves barely need each other.
So a helper process (labeling/media_copier.py, `MediaCopier.scan`) does the whole file half
from the start: it reads each source once, sniffs its format, reads its size from the header,
hashes it and writes it under its content address. Meanwhile this process checks every record
against the size its annotation gives and writes the box rows. Then the helper's report is
checked against the records (format, size), and the image rows go in. The store ends exactly
as with the in-process path (tested); only the order of the work differs. The media file
stored is the one that was hashed: the helper reads each source once.

Provisional ids: the box rows are written before the images' content addresses are known,
under the ids the images get when no two of them hold the same bytes and none is already
stored (the common case). When the report shows otherwise, the box rows are rolled back to a
savepoint and the shared row code (`ImportWriter.import_rows`, below, which the in-process
path of labeling/store_records.py uses too) writes them, with duplicates merged and stored
images reused.

Errors: the one raised is the one the in-process path raises, the first in record order (for
one record: its file, then its size, then its fields and boxes). A record check that fails
waits for the helper's report to see whether an earlier file failed. With skip_bad, a file
that is not a whole image (labeling.media_input.BadMediaFile) is skipped and listed, as on
the in-process path, and so is its record, whatever else is wrong with it.

Concurrent clean-ups: the helper starts before this import holds the write lock, so it writes
into this import's staging folder (labeling/media_staging.py), which no clean-up touches,
until `_write_scanned` has begun its write transaction and calls `go()`; files reach their
content addresses only inside that transaction (labeling/media_gc.py has the whole argument).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

from labeling.errors import ValidationError
from labeling.import_prep import (
    _box_key,
    _classes_to_add,
    add_prepared,
    all_plain,
    box_tuples,
    check_record,
    check_size,
    image_tuples,
    record_what,
    skip_entry,
)
from labeling.media_copier import HelperError, MediaCopier, ScanCopier, skipped_error, worth_it
from labeling.media_staging import Staging
from labeling.records import DatasetRecords, ImageRecord
from labeling.store_boxes import _CHUNK, Boxes
from labeling.store_classes import Classes
from labeling.store_core import StoreCore
from labeling.store_images import Images
from labeling.validate import _now


def scannable(images: Sequence[ImageRecord]) -> bool:
    """Whether this path applies: enough files for a helper to pay for itself (and a second
    core), and every image a file on disk, without depth, whose record gives its integer
    width and height (so its boxes can be checked before the file is read)."""
    if not worth_it(len(images)):
        return False
    for rec in images:
        if (rec.data is not None or rec.depth_file is not None or rec.depth_data is not None
                or not isinstance(rec.file, (str, os.PathLike))
                or type(rec.width) is not int or type(rec.height) is not int
                or rec.width <= 0 or rec.height <= 0):
            return False
    return True


class ImportWriter:
    """The row half of import_records, and its path for many image files (module docstring).

    Every method runs inside the import's transaction (or opens it) on the store's core.
    """

    def __init__(self, core: StoreCore, classes: Classes, images: Images, boxes: Boxes) -> None:
        self._core = core
        self._classes = classes
        self._images = images
        self._boxes = boxes

    def import_classes(self, used: list[str], add_classes: bool) -> tuple[dict[str, int], dict]:
        """Inside the import's transaction: the class ids by name, with the missing classes
        added (or UnknownClasses), and the counts dict the import returns."""
        known = {c["name"]: c["id"] for c in self._classes.all()}  # as of this transaction
        wanted = _classes_to_add(used, list(known), add_classes)
        for n in wanted:
            known[n] = self._classes.add(n)
        return known, {"images": 0, "images_existing": 0, "boxes": 0, "boxes_skipped": 0,
                       "stixels": 0, "classes_added": list(wanted), "images_skipped": 0,
                       "skipped": []}

    def import_rows(self, prepared: list[dict], new_prepared: list[dict],
                    existing: dict[str, int], known: dict[str, int], counts: dict) -> None:
        """The row half of import_records (inside its transaction)."""
        have: dict[int, set] = {}
        old_ids = [p["image_id"] for p in prepared if p["sha256"] in existing]
        if old_ids:
            for iid, bxs in self._boxes.for_images(old_ids).items():
                have[iid] = {_box_key(b["class_id"], b) for b in bxs}
        plain = all_plain(prepared, have)
        first = self._images.next_id()
        self._images.insert_tuples(image_tuples(new_prepared, plain, self._core.media.rel_path,
                                                first, _now()))
        for k, p in enumerate(new_prepared):
            p["image_id"] = first + k
        counts["images"] = len(new_prepared)
        counts["images_existing"] = len(prepared) - len(new_prepared)
        tuples = box_tuples(prepared, have, plain, known, counts)
        counts["boxes"] = self._boxes.insert_tuples(
            tuples, counted={p["image_id"] for p in new_prepared}, now=_now())
        self.insert_import_stixels(prepared, existing, counts)

    def insert_import_stixels(self, prepared: list[dict], existing: dict[str, int],
                              counts: dict) -> None:
        """The records' stixel rows: for new images, and for stored ones without human rows."""
        stix = []
        now = _now()
        for p in prepared:
            if p["stixels"] is not None and (
                p["sha256"] not in existing or not self._core.scalar(
                    "SELECT 1 FROM stixels WHERE image_id = ? AND source = 'human'",
                    (p["image_id"],))):
                stix += [(p["image_id"], k, 20, v, "human", 1, None, now)
                         for k, v in enumerate(p["stixels"])]
                counts["stixels"] += 1
        self._core.executemany(
            "INSERT INTO stixels (image_id, stripe, stripe_width, row, source, version, "
            "author, updated) VALUES (?,?,?,?,?,?,?,?)", stix)

    def ids_by_sha(self, shas: Sequence[str]) -> dict[str, int]:
        out: dict[str, int] = {}
        for k in range(0, len(shas), _CHUNK):
            chunk = shas[k:k + _CHUNK]
            for r in self._core.rows(f"SELECT id, sha256 FROM images WHERE sha256 IN "
                                     f"({','.join('?' * len(chunk))})", chunk):
                out[r["sha256"]] = r["id"]
        return out

    def import_scanned(self, records: DatasetRecords, used: list[str], add_classes: bool,
                        progress: Any, skip_bad: bool = False) -> dict:
        images = records.images
        whats = [record_what(rec, k) for k, rec in enumerate(images)]
        staging = Staging.create(self._core.media.root)
        try:
            copier = MediaCopier.scan(self._core.media, [(rec.file, w) for rec, w in
                                                   zip(images, whats, strict=True)],
                                      staging, skip_bad)
            try:
                checked: list[tuple[int, dict]] = []
                total = len(images)
                for k, (rec, what) in enumerate(zip(images, whats, strict=True)):
                    try:
                        checked.append((k, check_record(rec, what, (rec.width, rec.height))))
                    except ValidationError as e:
                        err = _first_error(copier, images, whats, k, e, skip_bad)
                        if err is not None:
                            raise err from None
                        # (None: this record's file is bad, so it is skipped with it)
                    if progress is not None:
                        progress(k + 1, total)
                with self._core.foreign_keys_off():
                    return self._write_scanned(used, images, whats, checked, copier,
                                               add_classes)
            except BaseException:
                copier.abandon()  # waits for the helper; removes what it created
                raise
        finally:
            staging.close()

    def _write_scanned(self, used: list[str], images: Sequence[ImageRecord], whats: list[str],
                       checked: list[tuple[int, dict]], copier: ScanCopier,
                       add_classes: bool) -> dict:
        """Rows in one transaction: box rows under provisional ids while the helper works,
        then its report checked and the image rows (or the general row code, see above)."""
        conn = self._core.conn
        with self._core.atomic():
            copier.go()  # we hold the write lock: the helper may put files in place now
            try:
                known, counts = self.import_classes(used, add_classes)
                first = self._images.next_id()
                ps = [p for _k, p in checked]
                for j, p in enumerate(ps):
                    p["image_id"] = first + j
                plain = all_plain(ps, {})
                conn.execute("SAVEPOINT scanned_boxes")
                counts["boxes"] = self._boxes.insert_tuples(
                    box_tuples(ps, {}, plain, known, counts),
                    counted={p["image_id"] for p in ps}, now=_now())
                try:
                    results = copier.outcome()
                except HelperError as e:  # every record check passed: its error is the first
                    raise e.error from None
            except BaseException:
                copier.abandon()  # before the rollback, while no other writer can start
                raise
            for rel, new in copier.claim():  # a rollback from here on removes them
                self._core.created_media(rel, new)
            for k, r in enumerate(results):  # the files the helper refused (skip_bad)
                if r[0] is None:
                    counts["skipped"].append(skip_entry(images[k], skipped_error(
                        r[1], r[2], whats[k])))
            counts["images_skipped"] = len(counts["skipped"])
            keep = []
            for k, p in checked:
                sha, ext, size, _new = results[k]
                if sha is None:
                    continue
                rec = images[k]
                if size != (rec.width, rec.height):
                    check_size(rec, whats[k], size)
                p["sha256"] = p["row"]["sha256"] = sha
                p["ext"] = ext
                keep.append(p)
            shas = [p["sha256"] for p in keep]
            if (len(keep) == len(ps) and len(set(shas)) == len(shas)
                    and (first == 1 or not self.ids_by_sha(shas))):
                conn.execute("RELEASE scanned_boxes")
                self._images.insert_tuples(image_tuples(keep, plain, self._core.media.rel_path,
                                                        first, _now()))
                counts["images"] = len(keep)
                self.insert_import_stixels(keep, {}, counts)
                return counts
            # same bytes twice, images already stored, or files skipped: the general row code
            conn.execute("ROLLBACK TO scanned_boxes")
            conn.execute("RELEASE scanned_boxes")
            counts["boxes"] = counts["boxes_skipped"] = 0
            prepared: list[dict] = []
            by_sha: dict[str, dict] = {}
            for p in keep:
                add_prepared(p, by_sha, prepared)
            existing = self.ids_by_sha([p["sha256"] for p in prepared])
            for p in prepared:
                if p["sha256"] in existing:
                    p["image_id"] = existing[p["sha256"]]
            new_prepared = [p for p in prepared if p["sha256"] not in existing]
            self.import_rows(prepared, new_prepared, existing, known, counts)
            return counts


def _first_error(copier: ScanCopier, images: Sequence[ImageRecord], whats: list[str],
                 index: int, found: ValidationError, skip_bad: bool) -> BaseException | None:
    """The error the in-process path would raise, given that record `index`'s own check
    raised `found`: the earliest in record order, and for one record a file's error first,
    then its size check. Waits for the helper. None (only with skip_bad): record `index`'s
    file is not a whole image, so the record is skipped, not refused."""
    try:
        results = copier.outcome()
        failed: tuple[int, BaseException] | None = None
    except HelperError as e:
        results, failed = e.before, (e.index, e.error)
        if e.index < index:  # includes -1: the helper failed as a whole
            return e.error
    for k, (rec, what, r) in enumerate(zip(images[:index + 1], whats, results, strict=False)):
        if failed is not None and k == failed[0]:
            return failed[1]
        if r[0] is None:  # skipped (skip_bad): its record's errors do not count
            if k == index:
                return None
            continue
        if r[2] != (rec.width, rec.height):
            try:
                check_size(rec, what, r[2])
            except ValidationError as e:
                return e
    if failed is not None and failed[0] == index:
        return failed[1]
    return found

