"""The `models`, `runs` and `detections` tables: `store.models`, `store.runs`, `store.detections`.

A *model* is a trained checkpoint with what it was trained for (task, classes, config) and how
it scored (metrics); exactly one model per task may be *active* (the one the live pipeline and
pre-labelling use). A *run* is a model applied to a set of images (detect, stixels, distance);
its *detections* keep the raw outputs plus the geometry filled in later (distance, 3D point,
bearing, zone), so evaluation and the Review tab read the same rows. A detection may carry an
instance mask ("mask": labeling/masks.py's stored shape, checked against the image; read back
as the dict, or None).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from typing import Any

from sqlite_utils.db import NotFoundError

from labeling.errors import NotFound, ValidationError
from labeling.masks import check_mask, dumps_mask, loads_mask
from labeling.store_classes import Classes
from labeling.store_core import StoreCore, TableBase, where_equal
from labeling.validate import _json_default

MODEL_TASKS = ("detector", "stixels")
ZONES = ("red", "yellow", "green")
_MODEL_FIELDS = ("name", "arch", "backbone", "classes", "checkpoint", "metrics", "config",
                 "parent_id", "job_id")
_MODEL_JSON = ("classes", "metrics", "config")
_RUN_JSON = ("params", "metrics")
_DET_FIELDS = ("class_id", "x1", "y1", "x2", "y2", "score", "distance_m", "distance_method",
               "distance_reason", "x", "y", "z", "bearing", "zone", "review", "mask")
_DET_COLS = ("run_id", "image_id") + _DET_FIELDS


def _det_rows(rows: list[dict]) -> list[dict]:
    """Detection rows with their stored mask JSON as the dict (None: no mask)."""
    for r in rows:
        r["mask"] = loads_mask(r.get("mask"))
    return rows


def _dumps(v: Any) -> str | None:
    return None if v is None else json.dumps(v, default=_json_default)


def _parse(row: dict, cols: Sequence[str]) -> dict:
    for c in cols:
        if isinstance(row.get(c), str):
            row[c] = json.loads(row[c])
    if "active" in row:
        row["active"] = bool(row["active"])
    return row


def _finite_or_none(v: Any, what: str) -> float | None:
    if v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValidationError(f"{what} must be a number, got {v!r}") from None
    return f if math.isfinite(f) else None


class Models(TableBase):
    """Methods on `models`: trained checkpoints, one active per task."""

    name = "models"

    def add(self, task: str, arch: str, backbone: str | None, classes: Sequence[str],
            checkpoint: str | None, *, name: str | None = None,
            metrics: dict | None = None, config: dict | None = None,
            parent_id: int | None = None, job_id: int | None = None) -> int:
        """Record a trained model (not active until activate)."""
        if task not in MODEL_TASKS:
            raise ValidationError(f"unknown model task {task!r}: expected one of "
                                  f"{', '.join(MODEL_TASKS)}")
        with self._core.atomic():
            if parent_id is not None:
                self.get(parent_id)
            self.table.insert({
                "task": task, "name": name, "arch": arch, "backbone": backbone,
                "classes": _dumps(list(classes)),
                "checkpoint": None if checkpoint is None else str(checkpoint),
                "metrics": _dumps(metrics), "config": _dumps(config), "parent_id": parent_id,
                "job_id": job_id, "active": 0, "created": time.time()})
            return int(self.table.last_rowid or 0)

    def get(self, model_id: int) -> dict:
        try:
            with self._core.lock:
                row = self.table.get(model_id)
        except NotFoundError:
            raise NotFound(f"no model with id {model_id}") from None
        return _parse(row, _MODEL_JSON)

    def find(self, task: str | None = None) -> list[dict]:
        where, params = where_equal(task=task)
        return [_parse(r, _MODEL_JSON) for r in
                self._core.rows("SELECT * FROM models" + where + " ORDER BY id", params)]

    def update(self, model_id: int, **fields: Any) -> dict:
        """Change recorded fields (e.g. metrics after evaluation, checkpoint after a move)."""
        bad = set(fields) - set(_MODEL_FIELDS)
        if bad:
            raise ValidationError(f"cannot update model field(s) {', '.join(sorted(bad))}")
        if fields:
            vals = {k: _dumps(v) if k in _MODEL_JSON else v for k, v in fields.items()}
            try:
                with self._core.atomic():
                    self.table.update(model_id, vals)
            except NotFoundError:
                raise NotFound(f"no model with id {model_id}") from None
        return self.get(model_id)

    def activate(self, model_id: int) -> None:
        """Make this the one active model of its task (one transaction)."""
        with self._core.atomic():
            task = self.get(model_id)["task"]
            self._core.execute("UPDATE models SET active = 0 WHERE task = ? AND active = 1",
                               (task,))
            self._core.execute("UPDATE models SET active = 1 WHERE id = ?", (model_id,))

    def deactivate(self, task: str) -> None:
        self._core.execute("UPDATE models SET active = 0 WHERE task = ?", (task,))

    def active(self, task: str) -> dict | None:
        row = self._core.row("SELECT * FROM models WHERE task = ? AND active = 1 "
                             "ORDER BY id DESC LIMIT 1", (task,))
        return None if row is None else _parse(row, _MODEL_JSON)


class Runs(TableBase):
    """Methods on `runs`: a model applied to a set of images."""

    name = "runs"

    def __init__(self, core: StoreCore, models: Models) -> None:
        super().__init__(core)
        self._models = models

    def add(self, model_id: int | None, kind: str, *, name: str | None = None,
            params: dict | None = None, job_id: int | None = None) -> int:
        """Start a run (state 'running' until finish)."""
        with self._core.atomic():
            if model_id is not None:
                self._models.get(model_id)
            self.table.insert({"model_id": model_id, "kind": kind, "name": name,
                               "params": _dumps(params), "job_id": job_id,
                               "state": "running", "created": time.time()})
            return int(self.table.last_rowid or 0)

    def get(self, run_id: int) -> dict:
        try:
            with self._core.lock:
                row = self.table.get(run_id)
        except NotFoundError:
            raise NotFound(f"no run with id {run_id}") from None
        return _parse(row, _RUN_JSON)

    def find(self, kind: str | None = None, model_id: int | None = None) -> list[dict]:
        where, params = where_equal(kind=kind, model_id=model_id)
        return [_parse(r, _RUN_JSON) for r in
                self._core.rows("SELECT * FROM runs" + where + " ORDER BY id", params)]

    def finish(self, run_id: int, metrics: dict | None = None, *,
               state: str = "done") -> None:
        if not self._core.execute(
            "UPDATE runs SET state = ?, finished = ?, metrics = COALESCE(?, metrics) "
            "WHERE id = ?", (state, time.time(), _dumps(metrics), run_id)
        ).rowcount:
            raise NotFound(f"no run with id {run_id}")


class Detections(TableBase):
    """Methods on `detections`: a run's raw outputs and the geometry filled in later."""

    name = "detections"

    def __init__(self, core: StoreCore, classes: Classes, runs: Runs) -> None:
        super().__init__(core)
        self._classes = classes
        self._runs = runs

    def add(self, run_id: int, image_id: int, dets: Sequence[dict]) -> int:
        """Store a model's outputs for one image (one transaction). Each det has class_name
        or class_id, x1, y1, x2, y2, score, and optionally the geometry fields and "mask"
        (an RLE or polygons mask, labeling/masks.py, checked against the image's size)."""
        names = {c["name"]: c["id"] for c in self._classes.all()}
        size: tuple[int, int] | None = None
        if any(d.get("mask") is not None for d in dets):
            img = self._core.row("SELECT width, height FROM images WHERE id = ?", (image_id,))
            if img is None:
                raise NotFound(f"no image with id {image_id}")
            size = (img["width"], img["height"])
        ids = set(names.values())
        rows = []
        for k, d in enumerate(dets):
            where = f"detection #{k} of run {run_id} on image {image_id}"
            if "class_name" in d and d["class_name"] is not None:
                if d["class_name"] not in names:
                    raise ValidationError(f"{where}: unknown class {d['class_name']!r}")
                cid = names[d["class_name"]]
            else:
                cid = d.get("class_id")
                if cid is not None and int(cid) not in ids:
                    raise ValidationError(f"{where}: unknown class id {cid}")
            bad = set(d) - set(_DET_FIELDS) - {"class_name"}
            if bad:
                raise ValidationError(f"{where}: unknown field(s) {', '.join(sorted(bad))}")
            if d.get("zone") is not None and d["zone"] not in ZONES:
                raise ValidationError(f"{where}: unknown zone {d['zone']!r}")
            row = {f: d.get(f) for f in _DET_FIELDS}
            row["class_id"] = None if cid is None else int(cid)
            for f in ("x1", "y1", "x2", "y2"):
                v = _finite_or_none(d.get(f), f"{where}: {f}")
                if v is None:
                    raise ValidationError(f"{where}: {f} must be a finite number")
                row[f] = v
            for f in ("score", "distance_m", "x", "y", "z", "bearing"):
                row[f] = _finite_or_none(d.get(f), f"{where}: {f}")
            if size is not None and d.get("mask") is not None:
                row["mask"] = dumps_mask(check_mask(d["mask"], *size, f"{where}: mask"))
            rows.append((run_id, image_id, *(row[f] for f in _DET_FIELDS)))
        with self._core.atomic():
            self._runs.get(run_id)
            if self._core.scalar("SELECT 1 FROM images WHERE id = ?", (image_id,)) is None:
                raise NotFound(f"no image with id {image_id}")
            self._core.executemany(
                f"INSERT INTO detections ({', '.join(_DET_COLS)}) "
                f"VALUES ({', '.join('?' * len(_DET_COLS))})", rows)
        return len(rows)

    def of_run(self, run_id: int, image_id: int | None = None) -> list[dict]:
        """Detections of a run (optionally one image), with class_name, in id order."""
        sql = ("SELECT d.*, c.name AS class_name FROM detections d "
               "LEFT JOIN classes c ON c.id = d.class_id WHERE d.run_id = ?")
        params: list[Any] = [run_id]
        if image_id is not None:
            sql += " AND d.image_id = ?"
            params.append(image_id)
        return _det_rows(self._core.rows(sql + " ORDER BY d.id", params))

    def get(self, det_id: int) -> dict:
        rows = _det_rows(self._core.rows("SELECT d.*, c.name AS class_name FROM detections d "
                                         "LEFT JOIN classes c ON c.id = d.class_id "
                                         "WHERE d.id = ?", (det_id,)))
        if not rows:
            raise NotFound(f"no detection with id {det_id}")
        return rows[0]

    def update(self, det_id: int, **fields: Any) -> None:
        """Fill in geometry (distance_m, distance_method, distance_reason, x, y, z, bearing,
        zone) or a review verdict."""
        allowed = ("distance_m", "distance_method", "distance_reason", "x", "y", "z",
                   "bearing", "zone", "review", "score")
        bad = set(fields) - set(allowed)
        if bad:
            raise ValidationError(f"cannot update detection field(s) {', '.join(sorted(bad))}")
        if fields.get("zone") is not None and fields["zone"] not in ZONES:
            raise ValidationError(f"unknown zone {fields['zone']!r}: expected red, yellow, green")
        vals = {k: (_finite_or_none(v, k) if k in ("distance_m", "x", "y", "z", "bearing",
                                                    "score") else v)
                for k, v in fields.items()}
        if not vals:
            return
        cols = ", ".join(f"{k} = ?" for k in vals)
        if not self._core.execute(f"UPDATE detections SET {cols} WHERE id = ?",
                                  (*vals.values(), det_id)).rowcount:
            raise NotFound(f"no detection with id {det_id}")

    def update_many(self, updates: Sequence[tuple[int, dict]]) -> None:
        """Many update() calls in one transaction (a distance run over a dataset)."""
        with self._core.atomic():
            for det_id, fields in updates:
                self.update(det_id, **fields)
