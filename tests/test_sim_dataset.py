"""Dataset generation into a real store, the `synthesize` job kind and the `synth` CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.cli.main import main
from maps.sim.dataset import DatasetOptions, generate_dataset


def test_generate_writes_frames_boxes_depth_stixels(store):
    seen = []
    res = generate_dataset(store, 6, seed=4, progress=lambda f, m="": seen.append(f),
                           options=DatasetOptions(max_worlds=1))
    assert res["images"] == 6 and res["boxes"] > 6
    assert seen[-1] == 1.0 and seen == sorted(seen)
    images = store.images.find()
    assert len(images) == 6
    levels, classes = set(), set()
    for im in images:
        iid = im["id"]
        rgb = store.images.load_rgb(iid)
        depth = store.images.load_depth(iid)
        assert rgb.shape == (480, 640, 3) and depth.shape == (480, 640)
        assert depth.dtype == np.uint16 and depth.max() > 0
        rows = store.stixels.of_image(iid)
        assert len(rows) == 32
        for b in store.boxes.of_image(iid):
            assert 0 <= b["x1"] < b["x2"] <= 640 and 0 <= b["y1"] < b["y2"] <= 480
            levels.add(b["occlusion"])
            classes.add(b["class_name"] if "class_name" in b else b.get("class"))
    assert {"low", "medium", "high"} <= levels
    assert len(classes) >= 5


def test_same_seed_same_images(tmp_path):
    from labeling.store import Store

    digests = []
    for k in range(2):
        s = Store.open(tmp_path / f"s{k}.db")
        generate_dataset(s, 2, seed=9, options=DatasetOptions(max_worlds=1))
        digests.append([s.images.load_rgb(im["id"]).tobytes() for im in s.images.find()])
        s.close()
    assert digests[0] == digests[1]


def test_synthesize_job_kind(store, tmp_path):
    from app.jobs import registry
    from app.jobs.context import JobContext
    from app.jobs.kinds.synth import synthesize as fn

    assert registry._KINDS["synthesize"] is fn  # registered under the name the UI submits
    ctx = JobContext(store, 1, "w", 1, {"images": 2, "seed": 1}, tmp_path)
    out = fn(ctx, {"images": 2, "seed": 1})
    assert out["images"] == 2
    assert len(store.images.find()) == 2
    assert ctx.last_progress == 1.0


def test_cli_world_preview_and_dataset(tmp_path: Path):
    out = tmp_path / "w"
    assert main(["synth", "world", "--seed", "2", "--out", str(out)]) == 0
    assert (out / "map.yaml").is_file() and (out / "map.pgm").is_file()
    hz = json.loads((out / "hazards.json").read_text())
    assert {h["class"] for h in hz["hazards"]} >= {"escalator", "staircase", "glass_door"}
    from maps.mapserver import load_map
    from maps.sim.world import build_world

    grid = load_map(out / "map.yaml")
    assert np.array_equal(grid.data, build_world(2).grid.data)
    sheet = tmp_path / "sheet.png"
    assert main(["synth", "preview", "--seed", "2", "--frames", "2", "--out", str(sheet)]) == 0
    assert sheet.stat().st_size > 10_000
    db = tmp_path / "cli.db"
    assert main(["--db", str(db), "synth", "dataset", "--images", "1", "--seed", "3",
                 "--occlusion-mix", "1,1,0"]) == 0
    assert main(["--db", str(db), "synth", "dataset", "--images", "2",
                 "--occlusion-mix", "1,x"]) != 0


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="occlusion_mix"):
        DatasetOptions(occlusion_mix=(1, 1))


def test_round_trips_through_coco(store, tmp_path):
    from labeling.formats.coco import read_coco, write_coco

    generate_dataset(store, 3, seed=12, options=DatasetOptions(max_worlds=1, tries=1))
    recs = store.export_records()
    write_coco(recs, tmp_path / "coco")
    back = read_coco(tmp_path / "coco")
    want = sorted((b.class_name, b.occlusion, round(b.x1), round(b.y1), round(b.x2), round(b.y2))
                  for im in recs.images for b in im.boxes)
    got = sorted((b.class_name, b.occlusion, round(b.x1), round(b.y1), round(b.x2), round(b.y2))
                 for im in back.images for b in im.boxes)
    assert len(want) > 3
    assert [w[0] for w in want] == [g[0] for g in got]
    assert [w[2:] for w in want] == [g[2:] for g in got]


def test_cli_run_writes_frames(tmp_path: Path):
    out = tmp_path / "run"
    assert main(["synth", "run", "--seed", "1", "--frames", "2", "--out", str(out)]) == 0
    assert len((out / "frames.jsonl").read_text().splitlines()) == 2


def test_stored_masks_are_the_objects_visible_pixels(store):
    """Each synthetic box carries its object's true mask: decoded, exactly the pixels whose
    id (in the map the labels count it in) is the object's, and the box its extent."""
    from labeling.masks import mask_bbox, to_bitmap
    from maps.sim.dataset import ViewPlanner, dataset_frame, write_frame
    from maps.sim.objects import CLASSES
    from maps.sim.sim import Simulator
    from maps.sim.world import build_world

    sim = Simulator(build_world(5))
    planner = ViewPlanner(sim.world)
    checked = 0
    for i, cls in enumerate(("glass_door", "person")):
        assert cls in CLASSES
        frame, _plan, split = dataset_frame(sim, planner, 5, i, cls, DatasetOptions())
        iid, n = write_frame(store, frame, split=split, name=f"f{i}.png", meta={})
        kept = [o for o in frame.objects if o.visible_px >= 40
                and o.box[2] - o.box[0] >= 3 and o.box[3] - o.box[1] >= 3]
        boxes = store.boxes.of_image(iid)
        assert n == len(boxes) == len(kept) > 0
        for o, b in zip(kept, boxes, strict=True):
            ids = frame.instances if o.glassy else frame.surface_ids
            bm = to_bitmap(b["mask"], *ids.shape)
            assert (bm == (ids == o.id)).all()
            assert int(bm.sum()) == o.visible_px
            assert mask_bbox(b["mask"], *ids.shape) == tuple(float(v) for v in o.box)
            assert (b["x1"], b["y1"], b["x2"], b["y2"]) == tuple(float(v) for v in o.box)
            checked += 1
    assert checked >= 2
