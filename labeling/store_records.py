"""Whole-dataset import and export (labeling.records.DatasetRecords <-> the store's tables).

`Store.import_records` / `Store.export_records` hand over to the `RecordsIO` here, which works
across classes, images, boxes and stixels (the row writer and the many-files path live in
labeling/store_import_scan.py).

import_records validates everything first (pass 1, no writes), then writes media files and rows
in ONE transaction, so a failed import leaves neither rows nor files behind; re-importing the
same data is a no-op. export_records gives records whose files point into the media folder.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

from labeling import media
from labeling.bulk import gc_paused
from labeling.import_prep import (
    _class_names_used,
    _classes_to_add,
    _prepare_record,
    _read_again,
    add_prepared,
    skip_entry,
)
from labeling.media_copier import MediaCopier, worth_it
from labeling.media_input import BadMediaFile
from labeling.records import BoxRecord, DatasetRecords, ImageRecord
from labeling.store_import_scan import ImportWriter, scannable

_KEEP_BYTES = 512 * 2**20  # import_records keeps this much image data in memory between passes


class RecordsIO(ImportWriter):
    """import_records / export_records over the store's tables."""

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
        _classes_to_add(used, self._classes.names(), add_classes)  # fail before reading files
        if scannable(records.images):  # many image files: a helper reads, hashes and writes them
            return self.import_scanned(records, used, add_classes, progress, skip_bad)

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

        with self._core.foreign_keys_off():
            counts = self._write_import(used, prepared, add_classes)
        counts["skipped"], counts["images_skipped"] = skipped, len(skipped)
        return counts

    def _write_import(self, used: list[str], prepared: list[dict], add_classes: bool) -> dict:
        """Pass 2 of import_records: media files and rows, in one transaction."""
        media_store = self._core.media
        with self._core.atomic():
            known, counts = self.import_classes(used, add_classes)
            existing = self.ids_by_sha([p["sha256"] for p in prepared])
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
                for rel, new in media_store.put_many(
                        [(functools.partial(_read_again, src, what, sha) if data is None
                          else data, ext, sha)
                         for data, src, ext, sha, what in items]):
                    self._core.created_media(rel, new)
                self.import_rows(prepared, new_prepared, existing, known, counts)
                return counts
            # many files: a helper process writes them while the rows go in (see
            # labeling/media_copier.py); the commit waits for its report
            copier = MediaCopier.write(media_store, items)
            try:
                self.import_rows(prepared, new_prepared, existing, known, counts)
            except BaseException:
                copier.abandon()
                raise
            for rel, new in copier.result():
                self._core.created_media(rel, new)
        return counts

    def export_records(self, split: str | None = None, *, human_only: bool = True
                       ) -> DatasetRecords:
        """The dataset (or one split) as records whose files point into the media folder.
        human_only: export only labelled boxes (human ones and model suggestions an operator
        accepted or corrected); False adds every model box (with its source and score)."""
        with gc_paused():  # one record per image and box (labeling/bulk.py)
            return self._export_records(split, human_only)

    def _export_records(self, split: str | None, human_only: bool) -> DatasetRecords:
        images = self._images.find(split=split)
        boxes = self._boxes.for_images([i["id"] for i in images],
                                      source="labelled" if human_only else None)
        stix: dict[int, list[int | None]] = {}
        for r in self._core.rows("SELECT image_id, stripe, row FROM stixels WHERE source = 'human' "
                            "ORDER BY image_id, stripe"):
            lst = stix.setdefault(r["image_id"], [])
            lst.extend([None] * (r["stripe"] + 1 - len(lst)))
            lst[r["stripe"]] = r["row"]
        out = DatasetRecords(classes=self._classes.names())
        for im in images:
            out.images.append(ImageRecord(
                name=im["name"] or Path(im["file"]).name,
                width=im["width"], height=im["height"],
                file=Path(im["path"]),
                boxes=[BoxRecord(b["class_name"], b["x1"], b["y1"], b["x2"], b["y2"],
                                 occlusion=b["occlusion"], score=b["score"], source=b["source"],
                                 mask=b["mask"])
                       for b in boxes[im["id"]]],
                split=im["split"], source=im["source"],
                depth_file=Path(im["depth_path"]) if im["depth_path"] else None,
                depth_scale=im["depth_scale"] or 1000.0,
                intrinsics=im["intrinsics"], capture_time=im["capture_time"],
                pose=im["pose"], stixels=stix.get(im["id"]),
            ))
        return out
