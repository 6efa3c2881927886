"""The real-photo detector benchmark: what a new user gets from the plain CLI on real photos.

Why a scripted user session rather than a training function: the number that matters is the
one a user reaches by typing ``init``, ``import voc --split ...``, ``train --budget-minutes
N`` and ``eval --split test``, so each arm runs exactly those commands (in-process, through
``app.cli.main``) on a fresh store, with the CLI's own defaults; the arms differ only in the
flags named (``--no-pretrained`` for random init). Evaluation is the same service call as
``hazardnav eval`` (pycocotools mAP@0.5 and mAP@[.5:.95], forward-only images/s). The
default data set is the stairs photos in ``../shared/realdata`` (Roboflow VOC export, class
``Stairs``, train / valid / test folders); any VOC folder with those three splits works.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

ARMS = {"pretrained": [], "random": ["--no-pretrained"]}
SPLITS = (("train", "train"), ("valid", "val"), ("test", "test"))


class ExperimentError(RuntimeError):
    """A step of the scripted session failed (its command's exit code is in the message)."""


def _cli(args: Sequence[str]) -> None:
    from app.cli.main import main

    rc = main(list(args))
    if rc != 0:
        raise ExperimentError(f"`hazardnav {' '.join(args)}` exited with {rc}")


def load_average() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def build_store(db: Path, data: Path, class_map: Sequence[str]) -> None:
    """A fresh store holding the three splits, imported as a user would."""
    for p in (db, db.with_name(db.stem + "_media")):
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()
    _cli(["--db", str(db), "init"])
    maps = [x for m in class_map for x in ("--map", m)]
    for folder, split in SPLITS:
        _cli(["--db", str(db), "import", "voc", str(data / folder), "--split", split, *maps])


def run_arm(work: Path, arm: str, data: Path, budget_minutes: float, *,
            class_map: Sequence[str], extra_args: Sequence[str] = (),
            threads: int | None = None) -> dict[str, Any]:
    """One arm: fresh store, import, ``train --budget-minutes``, evaluate on test."""
    from inference.detection import service
    from labeling.store import Store

    db = work / f"{arm}.db"
    build_store(db, data, class_map)
    train_dir = work / f"{arm}_train"
    if train_dir.exists():
        shutil.rmtree(train_dir)
    args = ["--db", str(db), "train", "--budget-minutes", f"{budget_minutes:g}",
            "--work-dir", str(train_dir), "--name", f"real-{arm}", *ARMS[arm], *extra_args]
    if threads:
        args += ["--threads", str(threads)]
    load_before = load_average()
    started = time.monotonic()
    _cli(args)
    wall = time.monotonic() - started
    load_after = load_average()
    store = Store.open(db, create=False)
    try:
        row = store.models.find("detector")[-1]
        metrics = service.evaluate(store, row["id"], split="test", threads=threads)
        met = row.get("metrics") or {}
    finally:
        store.close()
    return {
        "arm": arm, "model_id": row["id"], "checkpoint": row["checkpoint"],
        "map50": metrics["map50"], "map": metrics["map"], "precision": metrics["precision"],
        "recall": metrics["recall"], "mean_iou": metrics["mean_iou"],
        "images_per_s": metrics["images_per_s"], "steps": met.get("iterations"),
        "train_s": met.get("train_s"), "step_s_per_image": met.get("step_s_per_image"),
        "val_map50": met.get("val_map50"), "wall_s": wall,
        "mask_map50": metrics.get("mask_map50"), "mask_map": metrics.get("mask_map"),
        "load_before": load_before, "load_after": load_after,
        "anchor_fit": met.get("anchor_fit"), "command": "hazardnav " + " ".join(args),
    }


def score_model(work: Path, data: Path, model: Path, class_map: Sequence[str],
                threads: int | None = None) -> dict[str, Any]:
    """A model trained elsewhere (e.g. on the synthetic benchmark), scored on the test split
    without any training on these photos: the domain gap, measured."""
    from inference.detection import service
    from labeling.store import Store

    db = work / "scored.db"
    if not db.is_file():
        build_store(db, data, class_map)
    store = Store.open(db, create=False)
    try:
        m = service.evaluate(store, str(model), split="test", threads=threads)
    finally:
        store.close()
    return {"arm": f"scored:{Path(model).name}", "map50": m["map50"], "map": m["map"],
            "mask_map50": m.get("mask_map50"), "mask_map": m.get("mask_map"),
            "precision": m["precision"], "recall": m["recall"], "mean_iou": m["mean_iou"],
            "images_per_s": m["images_per_s"]}


def run_real_detector(work: Path, data: Path, *, budget_minutes: float = 15.0,
                      arms: Sequence[str] = ("pretrained", "random"),
                      class_map: Sequence[str] = ("Stairs=staircase",),
                      extra_args: Sequence[str] = (), threads: int | None = None,
                      score: Sequence[Path] = (),
                      echo: Callable[[str], None] = print) -> dict[str, Any]:
    """Every arm with the same budget, then any models to score; -> rows and settings."""
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    for folder, _ in SPLITS:
        if not (Path(data) / folder).is_dir():
            raise ExperimentError(f"{data}: no '{folder}' folder (expected train/ valid/ test/)")
    rows = []
    for arm in arms:
        if arm not in ARMS:
            raise ExperimentError(f"unknown arm '{arm}'; choose from {', '.join(ARMS)}")
        echo(f"arm {arm}: fresh store, import, train {budget_minutes:g} min, eval on test")
        rows.append(run_arm(work, arm, Path(data), budget_minutes, class_map=class_map,
                            extra_args=extra_args, threads=threads))
    for model in score:
        rows.append(score_model(work, Path(data), Path(model), class_map, threads))
    return {"data": str(data), "budget_minutes": budget_minutes, "threads": threads,
            "extra_args": list(extra_args), "cpus": os.cpu_count(), "rows": rows}


def format_table(result: dict[str, Any]) -> str:
    def f(v: Any, fmt: str = ".3f") -> str:
        return "-" if v is None else format(v, fmt)

    lines = [f"real-photo detector benchmark: {result['data']}",
             f"train --budget-minutes {result['budget_minutes']:g} per arm"
             f" (CLI defaults{(' + ' + ' '.join(result['extra_args'])) if result['extra_args'] else ''}),"
             f" test split, {result['cpus']} CPUs",
             f"{'arm':<26}{'mAP50':>7}{'mAP':>7}{'P':>7}{'R':>7}{'IoU':>7}{'img/s':>7}"
             f"{'steps':>7}{'ms/img':>8}  load before -> after"]
    for r in result["rows"]:
        ms = r.get("step_s_per_image")
        load = (f"  {r['load_before'][0]:.1f} -> {r['load_after'][0]:.1f}"
                if r.get("load_before") else "")
        lines.append(f"{r['arm']:<26}{f(r['map50']):>7}{f(r['map']):>7}{f(r['precision']):>7}"
                     f"{f(r['recall']):>7}{f(r['mean_iou']):>7}{f(r['images_per_s'], '.2f'):>7}"
                     f"{f(r.get('steps'), 'd'):>7}{f(ms * 1000 if ms else None, '.0f'):>8}{load}")
    masked = [r for r in result["rows"] if r.get("mask_map50") is not None]
    if masked:
        lines.append("mask AP (COCOeval segm) on the test split's polygons:")
        lines += [f"{r['arm']:<26}{f(r['mask_map50']):>7}{f(r['mask_map']):>7}" for r in masked]
    return "\n".join(lines)


def summary_line(result: dict[str, Any]) -> str:
    """The last line: one JSON object (arm -> headline numbers)."""
    keep = ("map50", "map", "precision", "recall", "images_per_s", "steps", "step_s_per_image",
            "mask_map50", "mask_map")
    return json.dumps({"experiment": "real-detector", "budget_minutes": result["budget_minutes"],
                       **{r["arm"]: {k: r.get(k) for k in keep if k in r} for r in result["rows"]}})
