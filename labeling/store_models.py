"""Models, runs and detections in the store. Composed into `Store` (labeling/store.py).

A *model* is a trained checkpoint with what it was trained for (task, classes, config) and how
it scored (metrics); exactly one model per task may be *active* (the one the live pipeline and
pre-labelling use). A *run* is a model applied to a set of images (detect, stixels, distance);
its *detections* keep the raw outputs plus the geometry filled in later (distance, 3D point,
bearing, zone), so evaluation and the Review tab read the same rows.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from typing import Any

from labeling.errors import NotFound, ValidationError
from labeling.store_part import StorePart, where_equal

MODEL_TASKS = ("detector", "stixels")
ZONES = ("red", "yellow", "green")
_MODEL_FIELDS = ("name", "arch", "backbone", "classes", "checkpoint", "metrics", "config",
                 "parent_id", "job_id")
_MODEL_JSON = ("classes", "metrics", "config")
_RUN_JSON = ("params", "metrics")
_DET_FIELDS = ("class_id", "x1", "y1", "x2", "y2", "score", "distance_m", "distance_method",
               "distance_reason", "x", "y", "z", "bearing", "zone", "review")
_DET_COLS = ("run_id", "image_id") + _DET_FIELDS


def _dumps(v: Any) -> str | None:
    if v is None:
        return None
    from labeling.store import _json_default

    return json.dumps(v, default=_json_default)


def _parse(row: dict | None, cols: Sequence[str]) -> dict | None:
    if row is None:
        return None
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


class ModelsMixin(StorePart):
    """Methods on `models`, `runs` and `detections` (uses the core's _rows/_exec/atomic)."""

    # -------------------------------------------------------------- models
    def add_model(self, task: str, arch: str, backbone: str | None, classes: Sequence[str],
                  checkpoint: str | None, *, name: str | None = None,
                  metrics: dict | None = None, config: dict | None = None,
                  parent_id: int | None = None, job_id: int | None = None) -> int:
        """Record a trained model (not active until activate_model)."""
        if task not in MODEL_TASKS:
            raise ValidationError(f"unknown model task {task!r}: expected one of "
                                  f"{', '.join(MODEL_TASKS)}")
        if parent_id is not None:
            self.model(parent_id)
        return int(self._exec(  # type: ignore[attr-defined]
            "INSERT INTO models (task, name, arch, backbone, classes, checkpoint, metrics, "
            "config, parent_id, job_id, active, created) VALUES (?,?,?,?,?,?,?,?,?,?,0,?)",
            (task, name, arch, backbone, _dumps(list(classes)),
             None if checkpoint is None else str(checkpoint), _dumps(metrics), _dumps(config),
             parent_id, job_id, time.time()),
        ).lastrowid)

    def model(self, model_id: int) -> dict:
        row = self._row("SELECT * FROM models WHERE id = ?", (model_id,))  # type: ignore
        if row is None:
            raise NotFound(f"no model with id {model_id}")
        return _parse(row, _MODEL_JSON)  # type: ignore[return-value]

    def models(self, task: str | None = None) -> list[dict]:
        sql, params = "SELECT * FROM models", []
        if task is not None:
            sql += " WHERE task = ?"
            params.append(task)
        return [_parse(r, _MODEL_JSON) for r in  # type: ignore[misc]
                self._rows(sql + " ORDER BY id", params)]  # type: ignore[attr-defined]

    def update_model(self, model_id: int, **fields: Any) -> dict:
        """Change recorded fields (e.g. metrics after evaluation, checkpoint after a move)."""
        bad = set(fields) - set(_MODEL_FIELDS)
        if bad:
            raise ValidationError(f"cannot update model field(s) {', '.join(sorted(bad))}")
        if fields:
            vals = [_dumps(v) if k in _MODEL_JSON else v for k, v in fields.items()]
            cols = ", ".join(f"{k} = ?" for k in fields)
            if not self._exec(f"UPDATE models SET {cols} WHERE id = ?",  # type: ignore
                              (*vals, model_id)).rowcount:
                raise NotFound(f"no model with id {model_id}")
        return self.model(model_id)

    def activate_model(self, model_id: int) -> None:
        """Make this the one active model of its task (one transaction)."""
        with self.atomic():  # type: ignore[attr-defined]
            task = self.model(model_id)["task"]
            self._exec("UPDATE models SET active = 0 WHERE task = ? AND active = 1",  # type: ignore
                       (task,))
            self._exec("UPDATE models SET active = 1 WHERE id = ?", (model_id,))  # type: ignore

    def deactivate_model(self, task: str) -> None:
        self._exec("UPDATE models SET active = 0 WHERE task = ?", (task,))  # type: ignore

    def active_model(self, task: str) -> dict | None:
        row = self._row("SELECT * FROM models WHERE task = ? AND active = 1 "  # type: ignore
                        "ORDER BY id DESC LIMIT 1", (task,))
        return _parse(row, _MODEL_JSON)

    # -------------------------------------------------------------- runs
    def add_run(self, model_id: int | None, kind: str, *, name: str | None = None,
                params: dict | None = None, job_id: int | None = None) -> int:
        """Start a run (state 'running' until finish_run)."""
        if model_id is not None:
            self.model(model_id)
        return int(self._exec(  # type: ignore[attr-defined]
            "INSERT INTO runs (model_id, kind, name, params, job_id, state, created) "
            "VALUES (?,?,?,?,?,'running',?)",
            (model_id, kind, name, _dumps(params), job_id, time.time()),
        ).lastrowid)

    def run(self, run_id: int) -> dict:
        row = self._row("SELECT * FROM runs WHERE id = ?", (run_id,))  # type: ignore
        if row is None:
            raise NotFound(f"no run with id {run_id}")
        return _parse(row, _RUN_JSON)  # type: ignore[return-value]

    def runs(self, kind: str | None = None, model_id: int | None = None) -> list[dict]:
        where, params = where_equal(kind=kind, model_id=model_id)
        sql = "SELECT * FROM runs" + where
        return [_parse(r, _RUN_JSON) for r in  # type: ignore[misc]
                self._rows(sql + " ORDER BY id", params)]  # type: ignore[attr-defined]

    def finish_run(self, run_id: int, metrics: dict | None = None, *,
                   state: str = "done") -> None:
        if not self._exec(  # type: ignore[attr-defined]
            "UPDATE runs SET state = ?, finished = ?, metrics = COALESCE(?, metrics) "
            "WHERE id = ?", (state, time.time(), _dumps(metrics), run_id)
        ).rowcount:
            raise NotFound(f"no run with id {run_id}")

    # -------------------------------------------------------------- detections
    def add_detections(self, run_id: int, image_id: int, dets: Sequence[dict]) -> int:
        """Store a model's outputs for one image (one transaction). Each det has class_name
        or class_id, x1, y1, x2, y2, score, and optionally the geometry fields."""
        names = {c["name"]: c["id"] for c in self.classes()}  # type: ignore[attr-defined]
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
            rows.append((run_id, image_id, *(row[f] for f in _DET_FIELDS)))
        with self.atomic():  # type: ignore[attr-defined]
            self.run(run_id)
            if self._scalar("SELECT 1 FROM images WHERE id = ?", (image_id,)) is None:  # type: ignore
                raise NotFound(f"no image with id {image_id}")
            self._conn.executemany(  # type: ignore[attr-defined]
                f"INSERT INTO detections ({', '.join(_DET_COLS)}) "
                f"VALUES ({', '.join('?' * len(_DET_COLS))})", rows)
        return len(rows)

    def detections(self, run_id: int, image_id: int | None = None) -> list[dict]:
        """Detections of a run (optionally one image), with class_name, in id order."""
        sql = ("SELECT d.*, c.name AS class_name FROM detections d "
               "LEFT JOIN classes c ON c.id = d.class_id WHERE d.run_id = ?")
        params: list[Any] = [run_id]
        if image_id is not None:
            sql += " AND d.image_id = ?"
            params.append(image_id)
        return self._rows(sql + " ORDER BY d.id", params)  # type: ignore[attr-defined]

    def detection(self, det_id: int) -> dict:
        row = self._row("SELECT d.*, c.name AS class_name FROM detections d "  # type: ignore
                        "LEFT JOIN classes c ON c.id = d.class_id WHERE d.id = ?", (det_id,))
        if row is None:
            raise NotFound(f"no detection with id {det_id}")
        return row

    def update_detection(self, det_id: int, **fields: Any) -> None:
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
        if not self._exec(f"UPDATE detections SET {cols} WHERE id = ?",  # type: ignore
                          (*vals.values(), det_id)).rowcount:
            raise NotFound(f"no detection with id {det_id}")

    def update_detections(self, updates: Sequence[tuple[int, dict]]) -> None:
        """Many update_detection calls in one transaction (a distance run over a dataset)."""
        with self.atomic():  # type: ignore[attr-defined]
            for det_id, fields in updates:
                self.update_detection(det_id, **fields)
