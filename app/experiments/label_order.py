"""Does labelling in "most useful" order pay? Label N images in file order or in Annotate's
"Next: most useful" order, fine-tune with the same budget, compare test mAP.

Why simulated this way: an operator at a new site labels images one after another, so what
matters is test mAP after the first N labels. The stored labels stand in for the operator.
File order takes the first N training images. Useful order takes the same first `seed`
images (a site has to start somewhere), trains a model on them (that run is also the file
arm's first point), lets it pre-annotate the rest of the pool and ranks the pool with
labeling/ranking.py exactly as Annotate's Next does, with the pool's labels hidden (the
operator has not made them yet): the top N - seed join the seed. Every point is a fresh
store holding only its N training images (val and test whole), trained by the plain CLI
(``train --budget-minutes B``) and scored on the test split (pycocotools mAP).
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from app.experiments.real_detector import SPLITS, ExperimentError, _cli, build_store

ORDERS = ("file", "useful")


def subset_store(master: Path, db: Path, keep_train: Sequence[int]) -> None:
    """A copy of `master` whose train split is only `keep_train` (val and test whole). The
    copy's media folder links to the master's (images are shared by content, never edited)."""
    from labeling.store import Store

    media = master.with_name(master.stem + "_media")
    copy_media = db.with_name(db.stem + "_media")
    for p in (db, copy_media):
        if p.is_symlink() or p.is_file():
            p.unlink()
        elif p.is_dir():
            shutil.rmtree(p)
    shutil.copyfile(master, db)
    copy_media.symlink_to(media.resolve(), target_is_directory=True)
    keep = {int(i) for i in keep_train}
    store = Store.open(db, create=False)
    try:
        for image_id in store.images.ids(split="train"):
            if image_id not in keep:
                store.images.delete(image_id)
    finally:
        store.close()


def useful_order(master: Path, work: Path, model: str, pool: Sequence[int],
                 seed: Sequence[int], threads: int | None = None) -> list[int]:
    """The pool outside `seed`, most useful first by `model`'s suggestions (labels hidden)."""
    from app.pre_annotate import pre_annotate
    from labeling.ranking import rank_images
    from labeling.store import Store

    rest = [i for i in pool if i not in set(seed)]
    db = work / "rank.db"
    subset_store(master, db, pool)
    store = Store.open(db, create=False)
    try:
        for image_id in rest:  # the operator has not labelled these yet
            for box in store.boxes.of_image(image_id):
                store.boxes.delete(int(box["id"]), int(box["version"]), author="experiment")
        run = pre_annotate(store, model=model, image_ids=rest, threads=threads)
        return [r.image_id for r in rank_images(store, run["run_id"], image_ids=rest)]
    finally:
        store.close()


def train_point(master: Path, work: Path, name: str, images: Sequence[int],
                budget_minutes: float, extra_args: Sequence[str],
                threads: int | None) -> dict[str, Any]:
    """One point of a curve: a store with these training images, train, score on test."""
    from inference.detection import service
    from labeling.store import Store

    db = work / f"{name}.db"
    subset_store(master, db, images)
    train_dir = work / f"{name}_train"
    if train_dir.exists():
        shutil.rmtree(train_dir)
    args = ["--db", str(db), "train", "--budget-minutes", f"{budget_minutes:g}",
            "--work-dir", str(train_dir), "--name", name, *extra_args]
    if threads:
        args += ["--threads", str(threads)]
    _cli(args)
    store = Store.open(db, create=False)
    try:
        row = store.models.find("detector")[-1]
        m = service.evaluate(store, row["id"], split="test", threads=threads)
        boxes = sum(len(b) for b in store.boxes.for_images(list(images)).values())
        ckpt = service.checkpoint_path(store, row).resolve()
    finally:
        store.close()
    return {"images": len(images), "boxes": boxes, "map50": m["map50"], "map": m["map"],
            "recall": m["recall"], "checkpoint": str(ckpt),
            "steps": (row.get("metrics") or {}).get("iterations"),
            "command": "hazardnav " + " ".join(args)}


def run_label_order(work: Path, data: Path, *, sizes: Sequence[int] = (50, 100, 200),
                    budget_minutes: float = 3.0,
                    class_map: Sequence[str] = ("Stairs=staircase",),
                    extra_args: Sequence[str] = (), threads: int | None = None,
                    echo: Callable[[str], None] = print) -> dict[str, Any]:
    """Both orders at every size; -> {rows: [{order, images, map50, map, ...}], settings}."""
    from labeling.store import Store

    sizes = sorted({int(n) for n in sizes})
    if not sizes or sizes[0] < 1:
        raise ExperimentError(f"sizes must be positive image counts, got {list(sizes)}")
    for folder, _ in SPLITS:
        if not (Path(data) / folder).is_dir():
            raise ExperimentError(f"{data}: no '{folder}' folder (expected train/ valid/ test/)")
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    master = work / "all.db"
    echo(f"importing {data} into {master}")
    build_store(master, Path(data), class_map)
    store = Store.open(master, create=False)
    try:
        pool = store.images.ids(split="train")  # id order = the import's file order
    finally:
        store.close()
    if sizes[-1] > len(pool):
        raise ExperimentError(f"{data}: {len(pool)} training images, fewer than {sizes[-1]}")
    seed = pool[:sizes[0]]
    rows = []
    echo(f"file order, {sizes[0]} images (also the useful order's seed)")
    first = train_point(master, work, f"file-{sizes[0]}", seed, budget_minutes, extra_args,
                        threads)
    rows += [{"order": o, **first} for o in ORDERS]
    echo("ranking the rest of the pool by the seed model's suggestions")
    ranked = useful_order(master, work, first["checkpoint"], pool, seed, threads)
    for n in sizes[1:]:
        for order, images in (("file", pool[:n]), ("useful", [*seed, *ranked[:n - len(seed)]])):
            echo(f"{order} order, {n} images")
            rows.append({"order": order, **train_point(master, work, f"{order}-{n}", images,
                                                       budget_minutes, extra_args, threads)})
    return {"data": str(data), "budget_minutes": budget_minutes, "sizes": sizes,
            "pool": len(pool), "extra_args": list(extra_args), "cpus": os.cpu_count(),
            "ranked_first": ranked[:10], "rows": rows}


def format_table(result: dict[str, Any]) -> str:
    lines = [f"labelling order: {result['data']} ({result['pool']} training images), "
             f"train --budget-minutes {result['budget_minutes']:g} per point, test split",
             f"{'images':>7}  {'order':<8}{'boxes':>7}{'mAP50':>8}{'mAP':>8}{'recall':>8}"
             f"{'steps':>7}"]
    for r in sorted(result["rows"], key=lambda r: (r["images"], r["order"])):
        lines.append(f"{r['images']:>7}  {r['order']:<8}{r['boxes']:>7}{r['map50']:>8.3f}"
                     f"{r['map']:>8.3f}{r['recall']:>8.3f}{r.get('steps') or 0:>7}")
    return "\n".join(lines)


def summary_line(result: dict[str, Any]) -> str:
    """The last line: one JSON object; `ratio`: useful over file test mAP@[.5:.95] at the
    largest size (the named baseline is file order, measured in the same run)."""
    by = {(r["order"], r["images"]): r for r in result["rows"]}
    top = result["sizes"][-1]
    base = by[("file", top)]["map"]
    return json.dumps({
        "experiment": "label-order", "budget_minutes": result["budget_minutes"],
        **{f"{o}_{n}": {"map50": round(by[(o, n)]["map50"], 4), "map": round(by[(o, n)]["map"], 4)}
           for o in ORDERS for n in result["sizes"]},
        "baseline": "file order", "ratio": round(by[("useful", top)]["map"] / base, 3)
        if base else None})


def plot(result: dict[str, Any], path: Path) -> Path:
    """Test mAP against labelled images, one line per order (the README figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(8, 3.2), dpi=100)
    for ax, key, title in zip(axes, ("map50", "map"), ("mAP@0.5", "mAP@[.5:.95]"), strict=True):
        for order, style in (("file", "o--"), ("useful", "s-")):
            pts = sorted((r["images"], r[key]) for r in result["rows"] if r["order"] == order)
            ax.plot([p[0] for p in pts], [p[1] for p in pts], style,
                    label="file order" if order == "file" else "most useful first")
        ax.set_xlabel("labelled training images")
        ax.set_title(f"test {title}")
        ax.set_xticks(result["sizes"])
        ax.grid(alpha=0.3)
    axes[0].legend(loc="lower right")
    fig.suptitle(f"stairs photos, train --budget-minutes {result['budget_minutes']:g} per point",
                 fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
