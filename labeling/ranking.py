"""Which image to label next: an image usefulness score computed from a model's suggestions.

A pre-annotate (or detect) run stores a model's detections per image (store.runs /
store.detections); nothing here writes anything. `rank_images` reads that run's detections and
the image's labels (human boxes, and model boxes a person accepted) with one query each and
scores every candidate image:

    usefulness = (1 - max suggestion score)          # how unsure the model is on the image
               + suggestions no label matches         # objects the labels may be missing
               + labels no suggestion matches         # objects the model misses

A suggestion matches a label of the same class at IoU >= `iou_min` (greedy, highest score
first; each label matched once). An image the run has no suggestion on counts as fully unsure
(1.0) plus its unmatched labels. Suggestions below `score_min` are left out. So an unlabelled
image with many suggestions, or a labelled one the model disagrees with, comes first; an image
whose labels the model reproduces with confidence comes last. Ties go to the lower image id.
`latest_suggestion_run` picks the run to rank by (the newest finished pre-annotate or detect
run of the active detector); `store.images.next(order="useful")` steps through the ranking.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

SUGGESTION_KINDS = ("pre-annotate", "detect")
IOU_MIN = 0.5


@dataclass(frozen=True)
class ImageRank:
    """One image's usefulness and the numbers it is made of."""

    image_id: int
    usefulness: float
    max_score: float | None  # None: no suggestion on the image
    suggestions: int
    unmatched_suggestions: int
    unmatched_labels: int


def _core(store: Any) -> Any:
    """A Store's StoreCore, or the StoreCore itself (store_images passes its own)."""
    return getattr(store, "core", store)


def _iou(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def latest_suggestion_run(store: Any, model_id: int | None = None) -> int | None:
    """The newest finished pre-annotate or detect run of `model_id` (default: the active
    detector); None when there is none (or no active detector)."""
    core = _core(store)
    if model_id is None:
        model_id = core.scalar("SELECT id FROM models WHERE task = 'detector' AND active = 1 "
                               "ORDER BY id DESC LIMIT 1")
        if model_id is None:
            return None
    run = core.scalar(
        f"SELECT id FROM runs WHERE model_id = ? AND state = 'done' AND kind IN "
        f"({', '.join('?' * len(SUGGESTION_KINDS))}) ORDER BY id DESC LIMIT 1",
        (int(model_id), *SUGGESTION_KINDS))
    return None if run is None else int(run)


def _score(dets: list[tuple], labels: list[tuple], iou_min: float) -> tuple[int, int]:
    """(suggestions no label matches, labels no suggestion matches); rows are
    (class_id, x1, y1, x2, y2, score)."""
    used: set[int] = set()
    unmatched = 0
    for d in sorted(dets, key=lambda r: -(r[5] or 0.0)):
        best, best_j = iou_min, -1
        for j, g in enumerate(labels):
            if j in used or g[0] != d[0]:
                continue
            o = _iou(d[1:5], g[1:5])
            if o >= best:
                best, best_j = o, j
        if best_j < 0:
            unmatched += 1
        else:
            used.add(best_j)
    return unmatched, len(labels) - len(used)


def rank_images(store: Any, run_id: int, *, image_ids: Iterable[int] | None = None,
                iou_min: float = IOU_MIN, score_min: float = 0.0,
                limit: int | None = None) -> list[ImageRank]:
    """The candidate images, most useful to label first (see the module docstring).

    `image_ids`: the candidates (e.g. `store.images.ids(split="train")`); default: the images
    the run has suggestions on. `limit`: keep the first N."""
    core = _core(store)
    dets: dict[int, list[tuple]] = {}
    for r in core.rows("SELECT image_id, class_id, x1, y1, x2, y2, score FROM detections "
                       "WHERE run_id = ? AND COALESCE(score, 1.0) >= ?",
                       (int(run_id), float(score_min))):
        dets.setdefault(int(r["image_id"]), []).append(
            (r["class_id"], r["x1"], r["y1"], r["x2"], r["y2"], r["score"]))
    ids = sorted(dets) if image_ids is None else sorted({int(i) for i in image_ids})
    labels: dict[int, list[tuple]] = {}
    if ids:
        # labels: human boxes and model boxes a person accepted (not pending suggestions)
        sql = ("SELECT image_id, class_id, x1, y1, x2, y2, NULL AS score FROM boxes "
               "WHERE (source NOT LIKE 'model:%' OR review = 'accepted')")
        if image_ids is not None or len(ids) < 500:
            rows = []
            for k in range(0, len(ids), 500):
                chunk = ids[k:k + 500]
                rows += core.rows(sql + f" AND image_id IN ({', '.join('?' * len(chunk))})",
                                  chunk)
        else:
            rows = core.rows(sql)
        for r in rows:
            labels.setdefault(int(r["image_id"]), []).append(
                (r["class_id"], r["x1"], r["y1"], r["x2"], r["y2"], None))
    out = []
    for iid in ids:
        ds, gs = dets.get(iid, []), labels.get(iid, [])
        top = max((float(d[5]) if d[5] is not None else 1.0 for d in ds), default=None)
        fp, fn = _score(ds, gs, iou_min)
        use = (1.0 - top if top is not None else 1.0) + fp + fn
        out.append(ImageRank(iid, round(use, 9), top, len(ds), fp, fn))
    out.sort(key=lambda r: (-r.usefulness, r.image_id))
    return out if limit is None else out[:int(limit)]
