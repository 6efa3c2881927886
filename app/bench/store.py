"""`hazardnav bench store`: import of a 5,000-image / 50,000-box COCO file vs pycocotools' COCO().

Baseline: `pycocotools.coco.COCO(path)` (json load + index). Ours, in two timed stages:
- "parse + validate": `read_dataset("coco", ...)` (JSON, every field and box checked, every image
  file's existence checked) -> records;
- "store write": `Store.import_records` into a fresh on-disk store, closed at the end: every
  image file read, header-checked, sha256-hashed and copied into the media folder, all rows
  written in one transaction, the WAL checkpointed on close.
"full import" = both. Generating the dataset (5,000 distinct tiny PNGs + the JSON) is not timed.

The two arms alternate in one process (modules imported and pycocotools run once, untimed,
first), so a swing in machine load hits both; `ratio` is the median over rounds of (full import
/ pycocotools) of the same round (target <= 3), `ratio_of_medians` the ratio of the two medians.
The CPU figures are this process's user + system seconds, its media-writer child's included:
other work on the machine distorts them less than wall time, and creating 5,000 files is
kernel (system) time, so they count.

For context, each round also times the file-system floor of the store write: creating 5,000
files of the same sizes in a fresh folder tree laid out as the media folder (open, write,
close; nothing else). On ext4 that floor swings by 20x with what else the machine does: inode
allocation skips inodes freed in the last 1-5 minutes (`recently_deleted` in ext4's
find_inode_bit), so right after other work deleted many files (test suites, this benchmark's
own clean-up) every create in the same block group pays for them. The media folder asks ext4
to spread its fan-out folders over block groups (labeling/media_worker.py, spread_subfolders),
which mostly avoids that; the floor's tree does the same.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import random
import statistics
import tempfile
import time
from pathlib import Path

from PIL import Image

CLASSES = ["escalator", "moving_walkway", "elevator", "glass_door", "staircase",
           "display_cabinet", "furniture", "person"]
TARGET_RATIO = 3.0


def make_dataset(root: Path, n_images: int, boxes_per_image: int, seed: int = 0) -> Path:
    rng = random.Random(seed)
    img_dir = root / "images"
    img_dir.mkdir(parents=True)
    w, h = 64, 48
    images, anns = [], []
    base = Image.new("RGB", (w, h), (90, 90, 90))
    for i in range(n_images):
        im = base.copy()
        im.putpixel((i % w, (i // w) % h), (i % 256, (i // 256) % 256, 200))  # distinct bytes
        name = f"{i:05d}.png"
        im.save(img_dir / name, compress_level=1)
        images.append({"id": i + 1, "file_name": name, "width": w, "height": h})
        for _ in range(boxes_per_image):
            x, y = rng.uniform(0, w - 8), rng.uniform(0, h - 8)
            bw, bh = rng.uniform(1, w - x), rng.uniform(1, h - y)
            anns.append({"id": len(anns) + 1, "image_id": i + 1,
                         "category_id": rng.randint(1, len(CLASSES)),
                         "bbox": [round(x, 2), round(y, 2), round(bw, 2), round(bh, 2)],
                         "area": round(bw * bh, 2), "iscrowd": 0, "segmentation": []})
    doc = {"info": {}, "licenses": [], "images": images, "annotations": anns,
           "categories": [{"id": k + 1, "name": c, "supercategory": ""} for k, c in enumerate(CLASSES)]}
    path = root / "instances_train.json"
    path.write_text(json.dumps(doc))
    return path


def _cpu() -> float:
    """CPU seconds of this process and of its finished children (the import's media writer,
    labeling/media_copier.py, is one)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _time_coco(ann: Path) -> tuple[float, float]:
    from pycocotools.coco import COCO

    t0, c0 = time.perf_counter(), _cpu()
    with contextlib.redirect_stdout(io.StringIO()):
        COCO(str(ann))
    return time.perf_counter() - t0, _cpu() - c0


def _time_ours(ann: Path, images: Path, db: Path, expect: tuple[int, int]) -> tuple[float, ...]:
    from labeling.formats import read_dataset
    from labeling.store import Store

    t0, c0 = time.perf_counter(), _cpu()
    recs = read_dataset("coco", ann, images=images)
    t1, c1 = time.perf_counter(), _cpu()
    store = Store.open(db)
    try:
        summary = store.import_records(recs)
    finally:
        store.close()
    t2, c2 = time.perf_counter(), _cpu()
    assert (summary["images"], summary["boxes"]) == expect, summary
    return t1 - t0, t2 - t1, t2 - t0, c1 - c0, c2 - c0


def _time_floor(sizes: list[int], root: Path) -> float:
    """Wall seconds to create one file per size under root/<2 hex digits>/ (the media layout,
    with the same file-system hint as a store's media folder: media_worker.spread_subfolders)."""
    from labeling.media_worker import spread_subfolders

    root.mkdir()
    spread_subfolders(str(root))
    t0 = time.perf_counter()
    for k, n in enumerate(sizes):
        folder = root / f"{k % 256:02x}"
        if k < 256:
            folder.mkdir()
        fd = os.open(folder / f"{k:062d}.png", os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        os.write(fd, b"\0" * n)
        os.close(fd)
    return time.perf_counter() - t0


def run(full: bool = False) -> dict:
    import labeling.formats.coco  # noqa: F401  (imports are not what is timed)
    import labeling.store  # noqa: F401

    n_images, per = 5000, 10
    rounds = 11 if full else 3
    med = statistics.median
    with tempfile.TemporaryDirectory(prefix="hazardnav_bench_store_") as d:
        d = Path(d)
        ann = make_dataset(d / "data", n_images, per)
        images = d / "data" / "images"
        sizes = [p.stat().st_size for p in sorted(images.iterdir())]
        expect = (n_images, n_images * per)
        _time_coco(ann)  # warm-up: page cache, pycocotools' imports
        coco, ours, floor = [], [], []
        for k in range(rounds):  # everything is deleted only at the end (see the docstring)
            coco.append(_time_coco(ann))
            ours.append(_time_ours(ann, images, d / f"bench_{k}.db", expect))
            floor.append(_time_floor(sizes, d / f"floor_{k}"))

    pc, cc = med(t for t, _ in coco), med(c for _, c in coco)
    hp, hs, hf, cp, cf = (med(o[i] for o in ours) for i in range(5))
    ratio = med(o[2] / c[0] for o, c in zip(ours, coco, strict=True))
    ratio_parse = med(o[0] / c[0] for o, c in zip(ours, coco, strict=True))
    ratio_cpu = med(o[4] / c[1] for o, c in zip(ours, coco, strict=True))
    ratio_cpu_parse = med(o[3] / c[1] for o, c in zip(ours, coco, strict=True))
    print(f"COCO import: {n_images} images, {n_images * per} boxes (median of {rounds} "
          "alternating rounds; wall clock, then CPU seconds of this process)")
    for name, t in [("pycocotools COCO(path) (baseline)", pc),
                    ("hazardnav parse + validate (annotations only)", hp),
                    ("hazardnav store write (hash + copy media, rows)", hs),
                    ("hazardnav full import (with media)", hf)]:
        print(f"  {name:<50s} {t:7.3f} s  {t / pc:5.2f}x")
    fl = med(floor)
    print(f"  CPU: pycocotools {cc:.3f} s, parse + validate {cp:.3f} s, full import {cf:.3f} s")
    print(f"  file-system floor, create {n_images} files of the same sizes: {fl:.3f} s "
          f"({fl / pc:.2f}x)")
    print(f"  ratio (median of per-round ratios): wall {ratio:.2f}x, CPU {ratio_cpu:.2f}x "
          f"(target <= {TARGET_RATIO:g}x)")
    return {"images": n_images, "boxes": n_images * per, "rounds": rounds,
            "pycocotools_s": round(pc, 4), "hazardnav_s": round(hf, 4),
            "hazardnav_parse_s": round(hp, 4), "hazardnav_store_s": round(hs, 4),
            "create_files_floor_s": round(fl, 4),
            "ratio": round(ratio, 3), "ratio_of_medians": round(hf / pc, 3),
            "ratio_annotations_only": round(ratio_parse, 3),
            "ratio_cpu": round(ratio_cpu, 3), "ratio_cpu_annotations_only": round(ratio_cpu_parse, 3),
            "target_ratio": TARGET_RATIO}
