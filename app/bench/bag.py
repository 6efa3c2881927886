"""Bag import speed: 640x480 raw RGB + 16UC1 depth frames decoded, paired and stored.

Baseline (same run): rosbags' AnyReader reading and deserialising the same messages and
nothing else — the floor any importer built on rosbags stands on. Target: >= 60 frames/s.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path


def run(full: bool = False) -> dict:
    from app.ros.bag_import import import_bag
    from app.ros.bagfile import open_bag
    from app.ros.synthetic_bag import BagSpec, write_bag
    from labeling.store import Store

    n = 600 if full else 120
    with tempfile.TemporaryDirectory() as tmp:
        bag = write_bag(Path(tmp) / "bench.bag",
                        BagSpec(frames=n, width=640, height=480, hz=30.0, odometry=True))
        t = time.perf_counter()
        with open_bag(bag) as r:
            for c, _t, raw in r.messages():
                r.deserialize(raw, c.msgtype)
        read_s = time.perf_counter() - t
        store = Store.open(Path(tmp) / "bench.db")
        t = time.perf_counter()
        counts = import_bag(store, bag)
        import_s = time.perf_counter() - t
        store.close()
    fps = counts["frames"] / import_s
    print(f"{'step':<34} {'seconds':>8} {'frames/s':>9}")
    print(f"{'baseline: rosbags read+deserialise':<34} {read_s:8.2f} {n / read_s:9.1f}")
    print(f"{'hazardnav bag import (to store)':<34} {import_s:8.2f} {fps:9.1f}")
    return {"frames": n, "import_fps": round(fps, 1), "read_only_fps": round(n / read_s, 1),
            "ratio": round(import_s / read_s, 2), "baseline": "rosbags read+deserialise",
            "target_fps": 60, "with_depth": counts["with_depth"]}
