"""Model-assisted labelling for the Annotate editor: the active detector's boxes (and masks) on
the current image shown as suggestions the annotator accepts, edits then accepts, or rejects.

Where suggestions come from, and how a rejection persists without a schema change: Suggest
reads the model's newest finished run on this image among its "pre-annotate" runs
(app/pre_annotate.py) and its one-image "suggest" runs. When there is none, it runs the model
live on the image and stores the output as a one-image run of kind "suggest" (its params name
the image, so an image where the model finds nothing is still covered and not run again). Its
kind is "suggest", not "pre-annotate", on purpose: labeling/ranking.py ranks images by the
newest pre-annotate or detect run, and a one-image run must not become the ranking. Every
suggestion is a row of store.detections: a reject sets that row's review to "rejected", an
accept to "accepted" ("corrected" when it was edited first), and neither comes back for that
image and model; a suggestion of a newer run that repeats a rejected one (same class, IoU >=
SAME_IOU) stays hidden too, as does one that repeats a box already on the image. Accepting adds
a normal, undoable box with source "model:<id>", the suggestion's score and mask and review
"accepted" (labeling/ranking.py counts such boxes as labels); a suggestion never accepted
writes no box. Only suggestions scoring at least the operator's threshold are shown. A
suggestion is a dict like a box whose "id" is minus its detection's id (never a box id), so the
editor's Select tool and drags handle it like a box (app/annotate/editor.py).
"""

from __future__ import annotations

from typing import Any

from app.annotate import assist
from app.annotate.edits import COORDS, EDIT_FIELDS, Dirty, Update, snapshot
from app.annotate.polygon import refit, rings_of

SUGGEST_KIND = "suggest"
SOURCE_KINDS = ("pre-annotate", SUGGEST_KIND)  # runs whose rows are suggestions
DEFAULT_THRESHOLD = 0.5
LIVE_SCORE_MIN = 0.3  # a live run keeps suggestions down to min(this, the threshold)
SAME_IOU = 0.7  # a suggestion this close to a rejected one or to a box (same class) is hidden
DONE_REVIEWS = ("accepted", "corrected", "rejected")


def latest_run(store: Any, model_id: int, image_id: int) -> int | None:
    """The newest finished pre-annotate or suggest run of the model that covers the image (has
    detections on it, or names it in its params), or None."""
    kinds = ", ".join("?" * len(SOURCE_KINDS))
    with_rows = store.core.scalar(
        "SELECT MAX(r.id) FROM runs r JOIN detections d ON d.run_id = r.id "
        f"WHERE r.model_id = ? AND d.image_id = ? AND r.state = 'done' AND r.kind IN ({kinds})",
        (int(model_id), int(image_id), *SOURCE_KINDS))
    named = [r["id"] for r in store.runs.find(model_id=int(model_id))
             if r["kind"] in SOURCE_KINDS and r["state"] == "done"
             and int(image_id) in ((r.get("params") or {}).get("image_ids") or [])]
    found = [int(x) for x in (with_rows, *named) if x is not None]
    return max(found) if found else None


def rejected_boxes(store: Any, model_id: int, image_id: int) -> list[dict]:
    """(class_name, x1, y1, x2, y2) of every suggestion of the model on the image that a
    person rejected, in any of its suggestion runs."""
    kinds = ", ".join("?" * len(SOURCE_KINDS))
    return [dict(r) for r in store.core.rows(
        "SELECT c.name AS class_name, d.x1, d.y1, d.x2, d.y2 FROM detections d "
        "JOIN runs r ON r.id = d.run_id LEFT JOIN classes c ON c.id = d.class_id "
        f"WHERE r.model_id = ? AND d.image_id = ? AND d.review = 'rejected' AND r.kind IN "
        f"({kinds})", (int(model_id), int(image_id), *SOURCE_KINDS))]


def _repeats(s: dict, others: list[dict]) -> bool:
    xyxy = [s[k] for k in COORDS]
    return any(o["class_name"] == s["class_name"] and
               assist.iou(xyxy, [o[k] for k in COORDS]) >= SAME_IOU for o in others)


class SuggestEditing:
    """The editor's suggestion state and calls (mixed into app.annotate.editor.Editor, which
    provides the store, the image, the boxes, the undo history and `_transition`)."""

    store: Any
    image_id: int | None
    width: int
    height: int
    boxes: list[dict]
    selected: int | None
    lock: Any
    author: str
    class_names: list[str]
    draw_class: str

    def _init_suggestions(self) -> None:
        self.threshold = DEFAULT_THRESHOLD
        self.suggestions: list[dict] = []  # of the current image, not yet accepted or rejected
        self.suggest_model: int | None = None
        self.suggest_selected: int | None = None  # a suggestion's "id" (minus its det id)
        self._nets: dict[int, tuple[Any, list[str]]] = {}

    def _reset_suggestions(self) -> None:
        self.suggestions, self.suggest_selected = [], None

    # ---- queries ----------------------------------------------------------------------
    def visible_suggestions(self) -> list[dict]:
        """The suggestions shown: scoring at least the threshold (an edited one always)."""
        return [s for s in self.suggestions
                if s["edited"] or (s["score"] or 0.0) >= self.threshold]

    def selected_suggestion(self) -> dict | None:
        return next((s for s in self.visible_suggestions() if s["id"] == self.suggest_selected),
                    None)

    def suggestion_at(self, u: float, v: float) -> dict | None:
        inside = [s for s in self.visible_suggestions()
                  if s["x1"] <= u <= s["x2"] and s["y1"] <= v <= s["y2"]]
        return min(inside, key=lambda s: (s["x2"] - s["x1"]) * (s["y2"] - s["y1"]),
                   default=None)

    # ---- loading ----------------------------------------------------------------------
    def suggest(self, threshold: float | None = None) -> Update:
        """Show the active detector's suggestions on this image (from its latest run here, or
        a live run stored as one; see the module docstring)."""
        if threshold is not None:
            self.threshold = float(threshold)
        if self.image_id is None:
            return Update(notice=("No image", "Open an image first."))
        active = self.store.models.active("detector")
        if active is None:
            return Update(notice=("No active detector", "Train or activate a detector to get "
                                  "suggestions."))
        mid, image_id = int(active["id"]), int(self.image_id)
        run_id = latest_run(self.store, mid, image_id)
        if run_id is None:
            try:
                run_id = self._live_run(mid, image_id)
            except Exception as e:  # noqa: BLE001 - a model that will not load or run
                return Update(notice=("Model failed", f"{type(e).__name__}: {e}"))
        rejected = rejected_boxes(self.store, mid, image_id)
        out = []
        for d in self.store.detections.of_run(run_id, image_id):
            if d.get("review") in DONE_REVIEWS or not d.get("class_name"):
                continue
            s = {"id": -int(d["id"]), "det_id": int(d["id"]), "class_name": d["class_name"],
                 **{k: float(d[k]) for k in COORDS}, "score": d.get("score"),
                 "mask": d.get("mask"), "model_id": mid, "run_id": run_id, "edited": False}
            if not _repeats(s, rejected) and not _repeats(s, self.boxes):
                out.append(s)
        with self.lock:
            self.suggestions = sorted(out, key=lambda s: -(s["score"] or 0.0))
            self.suggest_model, self.suggest_selected = mid, None
        n, shown = len(out), len(self.visible_suggestions())
        return Update(Dirty.SUGGESTIONS, notice=(
            f"{shown} suggestions", f"model {mid}: {shown} of {n} score at least "
            f"{self.threshold:.2f}" + ("" if n else " (nothing found)")))

    def _live_run(self, model_id: int, image_id: int) -> int:
        """Run the model on the image now and store its output as a one-image suggest run."""
        import torch

        from inference.detection import service
        from inference.detection.builders import set_inference_options
        from inference.detection.data import to_tensor

        floor = min(LIVE_SCORE_MIN, self.threshold)
        if model_id not in self._nets:
            self._nets[model_id] = service.load_model(self.store, model_id)
        net, classes = self._nets[model_id]
        set_inference_options(net, score_thresh=floor)
        run_id = self.store.runs.add(model_id, SUGGEST_KIND, name=SUGGEST_KIND,
                                     params={"image_ids": [image_id], "score_min": floor})
        try:
            with torch.inference_mode():
                (out,) = net([to_tensor(self.store.images.load_rgb(image_id))])
            n = self.store.detections.add(run_id, image_id,
                                          service.detections_of(out, classes, floor))
        except BaseException:
            self.store.runs.finish(run_id, {"interrupted": True}, state="failed")
            raise
        self.store.runs.finish(run_id, {"suggestions": n})
        return run_id

    # ---- operator calls -----------------------------------------------------------------
    def set_threshold(self, threshold: float) -> Update:
        self.threshold = float(threshold)
        if self.selected_suggestion() is None:
            self.suggest_selected = None
        return Update(Dirty.SUGGESTIONS)

    def select_suggestion(self, sid: int | None) -> Update:
        """Select a suggestion by its id (negative; None: none); it deselects the box."""
        ids = {s["id"] for s in self.visible_suggestions()}
        self.suggest_selected = sid if sid in ids else None
        sel = self.selected_suggestion()
        if sel is not None:
            self.selected = None
            if sel["class_name"] in self.class_names:
                self.draw_class = sel["class_name"]
        return Update(Dirty.SUGGESTIONS | Dirty.SELECTION | Dirty.CLASS)

    def edit_suggestion(self, sid: int, **changes: Any) -> Update:
        """Change a suggestion before accepting it: its class or coordinates (its mask follows
        the box). Nothing is stored."""
        s = next((s for s in self.suggestions if s["id"] == sid), None)
        if s is None:
            return NOTHING_SUGGESTED
        if "class_name" in changes:
            s["class_name"] = changes["class_name"]
        new = {k: round(float(changes[k]), 1) for k in COORDS if k in changes}
        if new:
            before = [s[k] for k in COORDS]
            s.update(new)
            if s.get("mask"):
                rings = rings_of(s["mask"], self.height, self.width)
                s["mask"] = {"polygons": refit(rings, before, [s[k] for k in COORDS])}
        s["edited"] = True
        return Update(Dirty.SUGGESTIONS)

    def accept_suggestion(self, sid: int | None = None) -> Update:
        """The selected (or given) suggestion becomes a box, selected; undo removes it."""
        s = (next((s for s in self.suggestions if s["id"] == sid), None) if sid is not None
             else self.selected_suggestion())
        if s is None:
            return NOTHING_SUGGESTED
        new = self._accept(s)
        self.suggest_selected = None
        self.selected = new["id"] if new else None
        return Update(Dirty.BOXES | Dirty.SELECTION | Dirty.SUGGESTIONS, box=new)

    def accept_all(self) -> Update:
        shown = self.visible_suggestions()
        if not shown:
            return NOTHING_SUGGESTED
        for s in shown:
            self._accept(s)
        self.suggest_selected = None
        return Update(Dirty.BOXES | Dirty.SELECTION | Dirty.SUGGESTIONS,
                      notice=("Accepted", f"{len(shown)} suggestions are boxes now."))

    def reject_suggestion(self, sid: int | None = None) -> Update:
        s = (next((s for s in self.suggestions if s["id"] == sid), None) if sid is not None
             else self.selected_suggestion())
        if s is None:
            return NOTHING_SUGGESTED
        self._reject([s])
        return Update(Dirty.SUGGESTIONS | Dirty.SELECTION)

    def reject_all(self) -> Update:
        shown = self.visible_suggestions()
        if not shown:
            return NOTHING_SUGGESTED
        self._reject(shown)
        return Update(Dirty.SUGGESTIONS | Dirty.SELECTION,
                      notice=("Rejected", f"{len(shown)} suggestions will not come back."))

    def _reject(self, rows: list[dict]) -> None:
        with self.lock:
            for s in rows:
                self.store.detections.update(s["det_id"], review="rejected")
            gone = {s["id"] for s in rows}
            self.suggestions = [s for s in self.suggestions if s["id"] not in gone]
            if self.suggest_selected in gone:
                self.suggest_selected = None

    def _accept(self, s: dict) -> dict | None:
        review = "corrected" if s["edited"] else "accepted"
        target = {"class_name": s["class_name"], **{k: round(s[k], 1) for k in COORDS},
                  "occlusion": "unknown", "occlusion_fraction": None, "review": review,
                  "source": f"model:{s['model_id']}", "score": s["score"],
                  "author": self.author, "mask": s.get("mask")}
        with self.lock:
            key = next(self._keys)  # type: ignore[attr-defined]
            self._current[key] = None  # type: ignore[attr-defined]
            new = self._transition(key, target, EDIT_FIELDS)  # type: ignore[attr-defined]
            self._record(key, None, snapshot(new), suggestion=s)  # type: ignore[attr-defined]
            self.store.detections.update(s["det_id"], review=review)
            self.suggestions = [x for x in self.suggestions if x["id"] != s["id"]]
        return new


    def _replay_suggestion(self, edit: Any, undo: bool) -> None:
        """Undo of an accept: the suggestion is unreviewed and shown again (on this image);
        redo: accepted again and hidden."""
        s = edit.suggestion
        with self.lock:
            self.suggestions = [x for x in self.suggestions if x["id"] != s["id"]]
            if undo:
                self.store.detections.update(s["det_id"], review="unreviewed")
                self.suggestions = sorted([*self.suggestions, s],
                                          key=lambda x: -(x["score"] or 0.0))
            else:
                self.store.detections.update(
                    s["det_id"], review="corrected" if s["edited"] else "accepted")


NOTHING_SUGGESTED = Update(notice=("No suggestion", "Press Suggest (G), then click a "
                                   "suggestion with the Select tool."))
