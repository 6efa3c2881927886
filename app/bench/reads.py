"""Benchmark: the UI's next/previous-image reads on a 20,000-image store.

Target: every filter (split, class, unlabeled, needs review, combinations) answers in < 5 ms
(median). Baseline, measured in the same run on the same file: the obvious SQL without our
counter columns and indexes (EXISTS / NOT EXISTS subqueries, `NOT INDEXED` images scan);
`ratio` = baseline worst median / our worst median. count_images (the "n of m" a page may
show) is timed too, for information: it is O(matching images), not O(log n).

The store is filled through Store.add_image_rows / add_box_rows (one shared placeholder file,
a distinct sha256 per row): the reads do not look at pixels.
"""

from __future__ import annotations

import hashlib
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from labeling.store import Store

TARGET_MS = 5.0


def _build(store: Store, n_images: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    placeholder, _ = store.media.put(b"\x89PNG\r\n\x1a\nplaceholder", ".png")
    splits = rng.choice(["train", "val", "test"], n_images, p=[0.8, 0.1, 0.1])
    rows = [{"sha256": hashlib.sha256(f"img{k}".encode()).hexdigest(), "file": placeholder,
             "width": 640, "height": 480, "split": str(splits[k]), "name": f"{k:06d}.png"}
            for k in range(n_images)]
    ids = store.images.add_rows(rows)
    cids = [c["id"] for c in store.classes.all()]
    # Class frequencies from common to rare (the last class appears on ~0.2 % of images).
    p = np.array([30, 20, 15, 12, 10, 8, 4.8, 0.2])
    p /= p.sum()
    r = rng.random(n_images)
    per_image = np.where(r < 0.05, 0, rng.integers(1, 9, n_images))  # 5 % unlabeled
    image_of = np.repeat(np.asarray(ids), per_image)
    cls = rng.choice(np.asarray(cids), len(image_of), p=p)
    x1, y1 = rng.uniform(0, 500, len(image_of)), rng.uniform(0, 400, len(image_of))
    boxes = [{"image_id": int(i), "class_id": int(c), "x1": float(a), "y1": float(b),
              "x2": float(a) + 50, "y2": float(b) + 50}
             for i, c, a, b in zip(image_of, cls, x1, y1, strict=True)]
    # 3 % of images carry a model pre-label waiting for review.
    boxes += [{"image_id": int(i), "class_id": cids[0], "x1": 1.0, "y1": 1.0, "x2": 20.0,
               "y2": 20.0, "source": "model:1", "score": 0.7}
              for i in np.asarray(ids)[r > 0.97]]
    store.boxes.add_rows(boxes)
    for iid in rng.choice(ids, 20, replace=False):
        store.images.set_flag(int(iid))


def _naive(store: Store, ref: int, forward: bool, f: dict) -> object:
    op, order = (">", "ASC") if forward else ("<", "DESC")
    where, params = [f"i.id {op} ?"], [ref]
    if "split" in f:
        where.append("i.split = ?")
        params.append(f["split"])
    if "class_name" in f:
        where.append("EXISTS (SELECT 1 FROM boxes b WHERE b.image_id = i.id AND b.class_id = "
                     "(SELECT id FROM classes WHERE name = ?))")
        params.append(f["class_name"])
    if f.get("unlabeled"):
        where.append("NOT EXISTS (SELECT 1 FROM boxes b WHERE b.image_id = i.id)")
    if f.get("needs_review"):
        where.append("(i.flagged = 1 OR EXISTS (SELECT 1 FROM boxes b WHERE b.image_id = i.id "
                     "AND b.review = 'unreviewed' AND b.source LIKE 'model:%'))")
    sql = (f"SELECT i.* FROM images i NOT INDEXED WHERE {' AND '.join(where)} "
           f"ORDER BY i.id {order} LIMIT 1")
    return store.core.row(sql, params)


def _time(fn, refs: list[int]) -> tuple[float, float]:
    """(median, 95th percentile) in ms; even calls go forward, odd ones backward."""
    times = []
    for k, ref in enumerate(refs):
        t = time.perf_counter()
        fn(ref, k % 2 == 0)
        times.append((time.perf_counter() - t) * 1000)
    times.sort()
    return statistics.median(times), times[int(0.95 * (len(times) - 1))]


def run(full: bool = False) -> dict:
    n_images = 100_000 if full else 20_000
    calls = 400 if full else 150
    with tempfile.TemporaryDirectory() as tmp:
        store = Store.open(Path(tmp) / "bench.db")
        t0 = time.perf_counter()
        _build(store, n_images)
        build_s = time.perf_counter() - t0
        names = store.classes.names()
        filters = {
            "none": {},
            "split=val": {"split": "val"},
            "split=test": {"split": "test"},
            f"class={names[0]} (common)": {"class_name": names[0]},
            f"class={names[-1]} (rare)": {"class_name": names[-1]},
            "unlabeled": {"unlabeled": True},
            "needs_review": {"needs_review": True},
            "split=val+rare class": {"split": "val", "class_name": names[-1]},
            "split=test+needs_review": {"split": "test", "needs_review": True},
        }
        rng = np.random.default_rng(1)
        refs = [int(x) for x in rng.integers(1, n_images + 1, calls)]
        ours, p95, base, counts = {}, {}, {}, {}
        for label, f in filters.items():
            ours[label], p95[label] = _time(
                lambda ref, fwd, f=f: (store.images.next(ref, **f) if fwd
                                       else store.images.prev(ref, **f)), refs)
            counts[label], _ = _time(lambda ref, fwd, f=f: store.images.count(**f),
                                     refs[:15])
            base[label], _ = _time(lambda ref, fwd, f=f: _naive(store, ref, fwd, f),
                                   refs[: max(20, calls // 5)])
        store.close()

    print(f"{n_images} images, store built in {build_s:.1f} s; median of {calls} "
          f"next/prev calls per filter")
    print(f"{'filter':32s} {'ours ms':>9s} {'ours p95':>9s} {'naive ms':>9s} {'count ms':>9s}")
    for label in filters:
        print(f"{label:32s} {ours[label]:9.3f} {p95[label]:9.3f} {base[label]:9.3f} "
              f"{counts[label]:9.3f}")
    worst = max(ours.values())
    base_worst = max(base.values())
    print(f"worst {worst:.3f} ms (target < {TARGET_MS} ms); naive worst {base_worst:.3f} ms")
    return {
        "images": n_images,
        "next_ms_median": ours["none"],
        "worst_filter_ms": worst,
        "worst_filter": max(ours, key=ours.get),
        "target_ms": TARGET_MS,
        "meets_target": worst < TARGET_MS,
        "baseline": "naive EXISTS subqueries, NOT INDEXED scan",
        "baseline_worst_ms": base_worst,
        "ratio": base_worst / worst if worst > 0 else None,
        "worst_p95_ms": max(p95.values()),
        "per_filter_ms": ours,
        "count_ms": counts,
        "build_s": build_s,
    }
