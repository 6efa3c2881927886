"""`hazardnav bench store`: import of a 5,000-image / 50,000-box COCO file vs pycocotools' COCO().

Baseline: `pycocotools.coco.COCO(path)` (json load + index). Ours, timed separately:
- "parse + validate": `read_dataset("coco", ...)` (JSON, every field and box checked, every image
  file's existence checked) -> records;
- "full import": the above plus `Store.import_records` into a fresh on-disk store: every image
  file read, header-checked, sha256-hashed and copied into the media folder, all rows written in
  one transaction. `ratio` = full import / pycocotools (target <= 3).
Generating the dataset (5,000 distinct tiny PNGs + the JSON) is not timed.
"""

from __future__ import annotations

import contextlib
import io
import json
import random
import tempfile
import time
from pathlib import Path

from PIL import Image

CLASSES = ["escalator", "moving_walkway", "elevator", "glass_door", "staircase",
           "display_cabinet", "furniture", "person"]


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


def run(full: bool = False) -> dict:
    from pycocotools.coco import COCO

    from labeling.formats import read_dataset
    from labeling.store import Store

    n_images, per = 5000, 10
    repeats = 3 if full else 1
    with tempfile.TemporaryDirectory(prefix="hazardnav_bench_store_") as d:
        d = Path(d)
        ann = make_dataset(d / "data", n_images, per)

        t_coco, c_coco = [], []
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            with contextlib.redirect_stdout(io.StringIO()):
                COCO(str(ann))
            t_coco.append(time.perf_counter() - t0)
            c_coco.append(time.process_time() - c0)

        t_parse, t_full, t_store, c_parse, c_full = [], [], [], [], []
        for k in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            recs = read_dataset("coco", ann, images=d / "data" / "images")
            t1, c1 = time.perf_counter(), time.process_time()
            store = Store.open(d / f"bench_{k}.db")
            try:
                summary = store.import_records(recs)
            finally:
                store.close()
            t2, c2 = time.perf_counter(), time.process_time()
            t_parse.append(t1 - t0)
            t_store.append(t2 - t1)
            t_full.append(t2 - t0)
            c_parse.append(c1 - c0)
            c_full.append(c2 - c0)
        assert summary["images"] == n_images and summary["boxes"] == n_images * per, summary

    pc, hp, hf, hs = min(t_coco), min(t_parse), min(t_full), min(t_store)
    rows = [("pycocotools COCO(path) (baseline)", pc),
            ("hazardnav parse + validate (annotations only)", hp),
            ("hazardnav store write (hash + copy media, rows)", hs),
            ("hazardnav full import (with media)", hf)]
    print(f"COCO import: {n_images} images, {n_images * per} boxes (best of {repeats}; wall "
          "clock, then CPU seconds of this process, which shared machines distort less)")
    for name, t in rows:
        print(f"  {name:<50s} {t:7.3f} s  {t / pc:5.2f}x")
    cc, cp, cf = min(c_coco), min(c_parse), min(c_full)
    print(f"  CPU: pycocotools {cc:.3f} s, parse + validate {cp:.3f} s ({cp / cc:.2f}x), "
          f"full import {cf:.3f} s ({cf / cc:.2f}x)")
    return {"images": n_images, "boxes": n_images * per, "pycocotools_s": round(pc, 4),
            "hazardnav_s": round(hf, 4), "hazardnav_parse_s": round(hp, 4),
            "hazardnav_store_s": round(hs, 4), "ratio": round(hf / pc, 3),
            "ratio_annotations_only": round(hp / pc, 3),
            "ratio_cpu": round(cf / cc, 3), "ratio_cpu_annotations_only": round(cp / cc, 3),
            "target_ratio": 3.0}
