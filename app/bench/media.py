"""`hazardnav bench media`: import throughput with every file decoded in full, on the helper
path (the store's media helper processes read, check, decode, hash and write the files while
the rows go in) against the in-process path (the same work, one process, files first).

Two datasets of distinct files, generated and not timed: 5,000 tiny PNGs (64x48, as in
`bench store`) and 2,000 photo-like JPEGs (320x240). Each import goes into a fresh on-disk
store, closed at the end. The records give the images' sizes for the helper path (as COCO
does) and not for the in-process path, which is what chooses the path (store_import_scan.py:
`scannable`); the stored result is the same (tests/test_store_import_scan.py). `ratio` is the
median over rounds of in-process time / helper-path time for the JPEGs (> 1: the helper path
is faster), `ratio_png` the same for the PNGs. Both arms alternate, so machine load hits both.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np


def _photos(folder: Path, n: int, w: int, h: int, ext: str) -> list[Path]:
    folder.mkdir(parents=True)
    y, x = np.mgrid[0:h, 0:w]
    base = np.stack([(x * 3) % 256, (y * 5) % 256, ((x + y) * 2) % 256], axis=2)
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 24, (h, w, 3))
    out = []
    for k in range(n):
        a = np.clip(base + np.roll(noise, k, axis=1), 0, 255).astype(np.uint8)
        a[:8, :8] = (k % 256, k // 256 % 256, 7)  # distinct bytes, JPEG included
        p = folder / f"{k:05d}{ext}"
        params = [cv2.IMWRITE_JPEG_QUALITY, 90] if ext == ".jpg" else [cv2.IMWRITE_PNG_COMPRESSION, 1]
        p.write_bytes(cv2.imencode(ext, a, params)[1].tobytes())
        out.append(p)
    return out


def _records(files: list[Path], w: int, h: int, sized: bool):
    from labeling.records import BoxRecord, DatasetRecords, ImageRecord

    return DatasetRecords(classes=["person"], images=[
        ImageRecord(name=f.name, width=w if sized else 0, height=h if sized else 0, file=f,
                    boxes=[BoxRecord("person", 1.0, 1.0, 20.0, 20.0)]) for f in files])


def _time(files: list[Path], w: int, h: int, sized: bool, db: Path) -> float:
    from labeling.store import Store
    from labeling.store_import_scan import scannable

    recs = _records(files, w, h, sized)
    assert scannable(recs.images) == sized or not sized
    t0 = time.perf_counter()
    store = Store.open(db)
    try:
        counts = store.import_records(recs, add_classes=True)
    finally:
        store.close()
    assert counts["images"] == len(files), counts
    return time.perf_counter() - t0


def run(full: bool = False) -> dict:
    from labeling.media_copier import scanners, worth_it

    rounds = 7 if full else 3
    med = statistics.median
    sets = {"jpeg": (2000, 320, 240, ".jpg"), "png": (5000, 64, 48, ".png")}
    out: dict = {"rounds": rounds, "helpers": scanners(5000) if worth_it(5000) else 0}
    with tempfile.TemporaryDirectory(prefix="hazardnav_bench_media_") as d:
        d = Path(d)
        for name, (n, w, h, ext) in sets.items():
            files = _photos(d / name, n, w, h, ext)
            _time(files[:200], w, h, False, d / f"{name}_warm.db")  # page cache, imports
            helper, inproc = [], []
            for k in range(rounds):
                helper.append(_time(files, w, h, True, d / f"{name}_h{k}" / "s.db"))
                inproc.append(_time(files, w, h, False, d / f"{name}_p{k}" / "s.db"))
            ratio = med(p / q for p, q in zip(inproc, helper, strict=True))
            print(f"{name}: {n} files {w}x{h}, every one decoded in full (median of {rounds})")
            print(f"  helper path      {med(helper):7.3f} s  {n / med(helper):8.0f} images/s")
            print(f"  in-process path  {med(inproc):7.3f} s  {n / med(inproc):8.0f} images/s")
            print(f"  in-process / helper: {ratio:.2f}x")
            out[name] = {"images": n, "helper_s": round(med(helper), 4),
                         "in_process_s": round(med(inproc), 4),
                         "helper_images_per_s": round(n / med(helper)),
                         "in_process_images_per_s": round(n / med(inproc)),
                         "ratio": round(ratio, 3)}
    out["ratio"] = out["jpeg"]["ratio"]
    out["ratio_png"] = out["png"]["ratio"]
    print(f"helper processes: {out['helpers']}")
    return out
