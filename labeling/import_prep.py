"""Import records prepared for the store: checks and row building, shared by the store's two
import paths (no SQL, no writes).

`_prepare_record` reads one record's colour file and checks everything (the in-process path,
labeling/store_records.py); `check_record` checks all but the file, against a known size,
so the scanning path (labeling/store_import_scan.py) can check boxes while a helper process
reads and hashes the files. Both produce the same prepared dict, from which the row builders at the end make the
image rows and box tuples either path inserts.

Masks: a prepared record keeps its boxes' masks (checked, as stored JSON text) in "masks", a
list beside "boxes", or None when none of its boxes has one (the common case, whose fast paths
are untouched); with any mask in an import, every box tuple ends in its mask (or None).
"""

from __future__ import annotations

import itertools
import math
import operator
from pathlib import Path
from typing import Any

from labeling import media
from labeling.errors import UnknownClasses, ValidationError
from labeling.masks import check_mask, checked_fast, dumps_mask
from labeling.records import OCCLUSION_LEVELS, SPLITS, DatasetRecords, ImageRecord
from labeling.validate import (
    _EDGE_TOL,
    _NUM,
    IMAGE_SOURCES,
    _box_coords,
    _check_box_source,
    _check_choice,
    _check_class_name,
    _check_depth_scale,
    _check_meta,
    _check_score,
    _check_stixel_row,
    _depth_bytes,
    _dumps,
    _intrinsics_dict,
    _pose_tuple,
    _read_path,
    _rgb_bytes,
)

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


def record_what(rec: ImageRecord, index: int) -> str:
    """How error messages name an image: by its name, else by its place in the import."""
    return f"image {rec.name!r}" if getattr(rec, "name", None) else f"image #{index}"


def skip_entry(rec: ImageRecord, error: Exception) -> dict:
    """How an import's summary lists a record skipped for its file (skip_bad)."""
    return {"name": getattr(rec, "name", None),
            "file": None if rec.file is None else str(rec.file), "error": str(error)}


def _prepare_record(rec: ImageRecord, index: int, keep: bool = True) -> dict:
    """Read and validate one ImageRecord (no writes). Errors name the image and the box."""
    what = record_what(rec, index)
    if rec.data is not None:
        data, ext, size = _rgb_bytes(rec.data, what)
    elif rec.file is not None:
        data, ext, size = _rgb_bytes(rec.file, what)
    else:
        raise ValidationError(f"{what}: has neither a file nor data")
    check_size(rec, what, size)
    p = check_record(rec, what, size)
    p["sha256"] = p["row"]["sha256"] = media.sha256(data)
    # Past a memory budget, bytes read from a file are dropped and read again when written,
    # so an import of many thousand photos does not hold them all in memory.
    p["data"] = data if keep or rec.data is not None else None
    p["ext"] = ext
    return p


def check_size(rec: ImageRecord, what: str, size: tuple[int, int]) -> None:
    """The record's width and height, when it gives them, must be the file's."""
    w, h = size
    try:
        rw, rh = int(rec.width or 0), int(rec.height or 0)
    except (TypeError, ValueError):
        raise ValidationError(f"{what}: width/height must be integers, got "
                              f"{rec.width!r}x{rec.height!r}") from None
    if (rw or rh) and (rw, rh) != (w, h):
        raise ValidationError(f"{what}: the annotation says {rw}x{rh} but the file is {w}x{h}")


def check_record(rec: ImageRecord, what: str, size: tuple[int, int]) -> dict:
    """Everything of a record but its colour file, checked against an image of `size`:
    split, source, boxes, depth, stixels, pose. Returns the prepared dict (no sha256 yet)."""
    w, h = size
    _check_choice(rec.split, SPLITS, f"split for {what}:")
    _check_choice(rec.source, IMAGE_SOURCES, f"image source for {what}:")
    fw, fh = float(w), float(h)
    # Fastest path, for all boxes of the image at once: float coordinates already inside the
    # image, a human box without a score -- each tuple is stored as it is (what the loop
    # below would make of it). One comprehension: an import checks ~10^5 boxes.
    fields = list(map(_BOX_FIELDS, rec.boxes))
    boxes = [t for t in fields for (_n, x1, y1, x2, y2, src, score, occ) in (t,)
             if type(x1) is float and type(y1) is float and type(x2) is float
             and type(y2) is float and 0.0 <= x1 < x2 <= fw and 0.0 <= y1 < y2 <= fh
             and src == "human" and score is None and occ in OCCLUSION_LEVELS]
    if len(boxes) != len(fields):
        boxes = _checked_boxes(rec, what, w, h, fields)
    depth = None
    depth_src: bytes | Path | None = rec.depth_data
    if depth_src is None and rec.depth_file is not None:
        depth_src = Path(rec.depth_file)
    if depth_src is not None:
        scale = _check_depth_scale(rec.depth_scale, what)
        depth = _depth_bytes(depth_src, scale, (w, h), what)
    masks = None
    if any(b.mask is not None for b in rec.boxes):
        masks = [None if b.mask is None else dumps_mask(
            b.mask if checked_fast(b.mask, w, h)
            else check_mask(b.mask, w, h, f"{what} box #{j} ({b.class_name}): mask"))
            for j, b in enumerate(rec.boxes)]
    stixels = None
    if rec.stixels is not None:
        stixels = [_check_stixel_row(r, h, f"{what} stripe {k}")
                   for k, r in enumerate(rec.stixels)]
    px, py, pyaw = _pose_tuple(rec.pose)
    row = {"sha256": None, "name": rec.name, "width": w, "height": h,
           "split": rec.split, "source": rec.source,
           "depth_scale": float(rec.depth_scale) if depth is not None else None,
           "intrinsics": _intrinsics_dict(rec.intrinsics), "capture_time": rec.capture_time,
           "pose_x": px, "pose_y": py, "pose_yaw": pyaw, "meta": _check_meta(rec.meta, what)}
    return {"sha256": None, "data": None, "file": rec.file, "what": what, "ext": None,
            "depth": depth, "row": row, "boxes": boxes, "masks": masks, "stixels": stixels}


def add_prepared(p: dict, by_sha: dict[str, dict], prepared: list[dict]) -> None:
    """Append a prepared record, or merge it into the one with the same bytes (one image:
    its boxes together, the first stixel labels kept)."""
    first = by_sha.get(p["sha256"])
    if first is None:
        by_sha[p["sha256"]] = p
        prepared.append(p)
        return
    if p.get("masks") is not None or first.get("masks") is not None:
        first["masks"] = ((first.get("masks") or [None] * len(first["boxes"]))
                          + (p.get("masks") or [None] * len(p["boxes"])))
    first["boxes"].extend(p["boxes"])
    if p["stixels"] is not None and first["stixels"] is None:
        first["stixels"] = p["stixels"]


def all_plain(prepared: list[dict], have: dict) -> bool:
    """The common case: no image already has boxes, and every box is human, unscored,
    occlusion unknown -- six parameters a row instead of nine (the rest are SQL constants).
    Checked with C-level iteration (map/itemgetter) over all boxes. Never with masks."""
    if any(p.get("masks") is not None for p in prepared):
        return False
    return not have and all(map(_PLAIN.__eq__, map(_BOX_TAIL, itertools.chain.from_iterable(
        p["boxes"] for p in prepared))))


def image_tuples(new_prepared: list[dict], plain: bool, rel_path: Any, first: int,
                 now: float) -> list[tuple]:
    """Rows for store.images.insert_tuples of the new images, ids from `first` on, with
    their media paths and box counters (fields checked by check_record)."""
    rows = []
    for k, p in enumerate(new_prepared):
        depth = p.pop("depth")
        boxes = p["boxes"]
        r = p["row"]
        intr = r["intrinsics"]
        rows.append((
            first + k, p["sha256"], rel_path(p["sha256"], p["ext"]), r["name"], r["width"],
            r["height"], None if depth is None else rel_path(p["depth_sha"], ".png"),
            r["depth_scale"], None if intr is None else _dumps(intr), r["split"], r["source"],
            r["capture_time"], r["pose_x"], r["pose_y"], r["pose_yaw"], r["meta"], now, len(boxes),
            0 if plain else sum(map("human".__ne__, map(_BOX_SOURCE, boxes)))))
    return rows


def box_tuples(prepared: list[dict], have: dict[int, set], plain: bool,
               known: dict[str, int], counts: dict) -> list[tuple]:
    """Box tuples for store.boxes.insert_tuples (six values each when plain, else nine);
    a box identical to one its stored image already has (`have`) is skipped and counted.
    With a mask anywhere, every tuple has ten values, the tenth its mask (JSON or None)."""
    if any(p.get("masks") is not None for p in prepared):
        return _masked_box_tuples(prepared, have, known, counts)
    tuples: list[tuple] = []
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
    return tuples


def _masked_box_tuples(prepared: list[dict], have: dict[int, set], known: dict[str, int],
                       counts: dict) -> list[tuple]:
    """box_tuples when some box has a mask: nine values and the mask (a box identical, by
    class, coordinates and source, to one its stored image has is skipped, mask or not)."""
    tuples: list[tuple] = []
    for p in prepared:
        iid = p["image_id"]
        seen = have.get(iid)
        masks = p.get("masks") or [None] * len(p["boxes"])
        for (name, x1, y1, x2, y2, source, score, occ), m in zip(p["boxes"], masks, strict=True):
            cid = known[name]
            if seen is not None:
                key = (cid, round(x1, 3), round(y1, 3), round(x2, 3), round(y2, 3), source)
                if key in seen:
                    counts["boxes_skipped"] += 1
                    continue
                seen.add(key)
            tuples.append((iid, cid, x1, y1, x2, y2, source, score, occ, m))
    return tuples


def _checked_boxes(rec: ImageRecord, what: str, w: int, h: int, fields: list[tuple]) -> list[tuple]:
    """check_record's boxes one by one: the fast path for the common valid box, and the
    checks that explain what is wrong for anything else."""
    boxes = []
    lo_w, hi_w, lo_h, hi_h = -_EDGE_TOL, w + _EDGE_TOL, -_EDGE_TOL, h + _EDGE_TOL
    fw, fh = float(w), float(h)
    for j, (b, t) in enumerate(zip(rec.boxes, fields, strict=True)):
        _n, x1, y1, x2, y2, src, score, occ = t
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
    return boxes
