"""The labelling-order experiment's parts that need no training: a point's store holds only its
training images (val and test whole, media shared), and the summary compares useful order
against file order at the largest size."""

from __future__ import annotations

import json

import numpy as np
from PIL import Image

from app.experiments.label_order import plot, subset_store, summary_line
from labeling.store import Store


def test_subset_store_keeps_only_the_chosen_training_images(tmp_path) -> None:
    master = tmp_path / "all.db"
    with Store.open(master) as s:
        ids = [s.images.add(np.full((24, 32, 3), 10 * i, np.uint8), name=f"f{i}.png",
                            split=split)
               for i, split in enumerate(["train"] * 4 + ["val", "test"])]
        for i in ids:
            s.boxes.add(i, s.classes.names()[0], 2, 2, 20, 20)
    subset_store(master, tmp_path / "p.db", [ids[1], ids[3]])
    with Store.open(tmp_path / "p.db", create=False) as p:
        assert p.images.ids(split="train") == [ids[1], ids[3]]
        assert p.images.ids(split="val") == [ids[4]] and p.images.ids(split="test") == [ids[5]]
        assert int(p.images.load_rgb(ids[3])[0, 0, 0]) == 30  # media through the link
    with Store.open(master, create=False) as m:  # the master is untouched
        assert len(m.images.ids(split="train")) == 4
    subset_store(master, tmp_path / "p.db", [ids[0]])  # a rerun replaces the copy
    with Store.open(tmp_path / "p.db", create=False) as p:
        assert p.images.ids(split="train") == [ids[0]]


def test_summary_ratio_is_useful_over_file_order_at_the_largest_size(tmp_path) -> None:
    rows = [{"order": o, "images": n, "boxes": n, "map50": m50, "map": m, "recall": 0.5}
            for o, n, m50, m in [("file", 5, 0.5, 0.2), ("useful", 5, 0.5, 0.2),
                                 ("file", 10, 0.6, 0.25), ("useful", 10, 0.7, 0.3)]]
    result = {"data": "d", "pool": 10, "budget_minutes": 1.0, "sizes": [5, 10], "rows": rows}
    line = json.loads(summary_line(result))
    assert line["ratio"] == 1.2 and line["baseline"] == "file order"
    assert line["useful_10"] == {"map50": 0.7, "map": 0.3}
    png = plot(result, tmp_path / "fig" / "order.png")
    w, h = Image.open(png).size
    assert (w, h) == (800, 320)
