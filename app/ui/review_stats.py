"""Review's numbers, without viser: detections matched to the ground truth (TP / FP / FN /
wrong class, greedy by score at IoU 0.5; a TP under IoU 0.75 is also "low IoU"), a run's
per-class metrics, P-R curve, confusion matrix and score lists, and the run's images ranked by
their errors under the page's filters (class, occlusion level, error kind, score range), as
FiftyOne's evaluation view sorts samples by their false positives / negatives. app/ui/review.py
draws them."""

from __future__ import annotations

from typing import Any

import numpy as np

IOU_MATCH = 0.5
LOW_IOU = 0.75  # a TP below this is a localisation error ("low_iou")
# the Error type filter: one kind, "errors" (any of ERRORS) or "all"
ERROR_TYPES = ("all", "errors", "tp", "fp", "fn", "wrong_class", "low_iou")
ERRORS = ("fp", "fn", "wrong_class", "low_iou")
KINDS = ("tp", *ERRORS)
OCCLUSION = ("any", "low", "medium", "high")
ORDERS = ("most errors", "image id")


def iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise IoU of boxes a (N, 4) and b (M, 4), xyxy."""
    a = np.asarray(a, float).reshape(-1, 4)
    b = np.asarray(b, float).reshape(-1, 4)
    x1 = np.maximum(a[:, None, 0], b[None, :, 0])
    y1 = np.maximum(a[:, None, 1], b[None, :, 1])
    x2 = np.minimum(a[:, None, 2], b[None, :, 2])
    y2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-9)


def match_detections(dets: list[dict], gts: list[dict], thr: float = IOU_MATCH) -> list[dict]:
    """Greedy by score: a detection overlapping an unmatched ground-truth box by >= thr is TP
    (same class) or wrong_class; others are FP; ground truth left over is FN.

    Returns one item per detection and per missed ground-truth box: {kind, det, gt}; a
    matched one also has its iou, and low_iou (a TP whose IoU is under LOW_IOU).
    """
    order = sorted(range(len(dets)), key=lambda i: -(dets[i].get("score") or 0.0))
    used: set[int] = set()
    out: list[dict] = []
    m = iou([[d["x1"], d["y1"], d["x2"], d["y2"]] for d in dets],
            [[g["x1"], g["y1"], g["x2"], g["y2"]] for g in gts]) if dets and gts else None
    for i in order:
        d = dets[i]
        best, best_j = 0.0, -1
        if m is not None:
            for j in range(len(gts)):
                if j in used:
                    continue
                # prefer a same-class match; a different class only if nothing else fits
                score = m[i, j] + (1.0 if gts[j]["class_name"] == d["class_name"] else 0.0)
                if m[i, j] >= thr and score > best:
                    best, best_j = score, j
        if best_j < 0:
            out.append({"kind": "fp", "det": d, "gt": None})
            continue
        used.add(best_j)
        g = gts[best_j]
        kind = "tp" if g["class_name"] == d["class_name"] else "wrong_class"
        overlap = float(m[i, best_j]) if m is not None else 0.0
        out.append({"kind": kind, "det": d, "gt": g, "iou": overlap,
                    "low_iou": kind == "tp" and overlap < LOW_IOU})
    out += [{"kind": "fn", "det": None, "gt": g} for j, g in enumerate(gts) if j not in used]
    return out


def item_kinds(m: dict) -> set[str]:
    """The kinds one match counts as: its own, plus low_iou for a loosely placed TP."""
    return {m["kind"], "low_iou"} if m.get("low_iou") else {m["kind"]}


def item_passes(m: dict, class_name: str = "any", occlusion: str = "any", error: str = "all",
                score: tuple[float, float] = (0.0, 1.0)) -> bool:
    """Whether a match passes the page's filters: class (of the detection or the truth it
    matched), occlusion level of the truth, error kind ("errors": any error), score range."""
    kinds = item_kinds(m)
    if error == "errors" and not kinds & set(ERRORS):
        return False
    if error not in ("all", "errors") and error not in kinds:
        return False
    box = m["det"] or m["gt"]
    if class_name != "any" and box["class_name"] != class_name \
            and (m["gt"] or {}).get("class_name") != class_name:
        return False
    lo, hi = score
    if m["det"] is not None and not lo <= float(m["det"].get("score") or 0) <= hi:
        return False
    return occlusion == "any" or (m["gt"] or {}).get("occlusion") == occlusion


def rank_by_errors(store: Any, run_id: int, *, class_name: str = "any", occlusion: str = "any",
                   error: str = "all", score: tuple[float, float] = (0.0, 1.0),
                   order: str = "most errors") -> list[dict]:
    """The run's images (those it has detections on) with their error counts among the
    matches passing the filters, most errors first (ties: more false positives + misses, then
    the lower id; order "image id": id order). With any filter set, an image none of whose
    matches passes is left out. Each: {image_id, errors, tp, fp, fn, wrong_class, low_iou}."""
    dets = store.detections.of_run(run_id)
    by_image: dict[int, list[dict]] = {}
    for d in dets:
        by_image.setdefault(int(d["image_id"]), []).append(d)
    gts = store.boxes.for_images(list(by_image), source="human") if by_image else {}
    filtering = (class_name, occlusion, error) != ("any", "any", "all") or \
        tuple(score) != (0.0, 1.0)
    out = []
    for iid in sorted(by_image):
        items = [m for m in match_detections(by_image[iid], gts.get(iid, []))
                 if item_passes(m, class_name, occlusion, error, score)]
        if filtering and not items:
            continue
        row: dict[str, int] = {"image_id": iid, **{k: 0 for k in KINDS}}
        for m in items:
            for k in item_kinds(m):
                row[k] += 1
        row["errors"] = sum(row[k] for k in ERRORS)
        out.append(row)
    if order == "most errors":
        out.sort(key=lambda r: (-r["errors"], -(r["fp"] + r["fn"]), r["image_id"]))
    return out


def ranking_markdown(rows: list[dict], current: int | None = None, top: int = 12) -> str:
    """The page's table of ranked images (the first `top`; the current one in bold)."""
    if not rows:
        return "No image of this run matches the filters."
    lines = ["| # | image | errors | FP | FN | wrong class | low IoU |",
             "|---|---|---|---|---|---|---|"]
    for k, r in enumerate(rows[:top], 1):
        name = f"**{r['image_id']}**" if r["image_id"] == current else str(r["image_id"])
        lines.append(f"| {k} | {name} | {r['errors']} | {r['fp']} | {r['fn']} | "
                     f"{r['wrong_class']} | {r['low_iou']} |")
    more = f"\n\n{len(rows) - top} more" if len(rows) > top else ""
    return "\n".join(lines) + more


def run_statistics(store: Any, run_id: int, class_names: list[str]) -> dict:
    """Per-class TP/FP/FN, P/R/F1, P-R curve points, confusion matrix and score lists."""
    dets = store.detections.of_run(run_id)
    by_image: dict[int, list[dict]] = {}
    for d in dets:
        by_image.setdefault(int(d["image_id"]), []).append(d)
    gts = store.boxes.for_images(list(by_image), source="human") if by_image else {}
    names = list(class_names)
    idx = {n: i for i, n in enumerate(names)}
    n = len(names)
    conf = np.zeros((n + 1, n + 1), int)  # rows truth (last = background), cols predicted
    per = {c: {"tp": 0, "fp": 0, "fn": 0} for c in names}
    scored: list[tuple[float, bool, str]] = []
    for iid, ds in by_image.items():
        for item in match_detections(ds, gts.get(iid, [])):
            d, g = item["det"], item["gt"]
            if item["kind"] == "tp":
                per[d["class_name"]]["tp"] += 1
                conf[idx[g["class_name"]], idx[d["class_name"]]] += 1
                scored.append((float(d.get("score") or 0), True, d["class_name"]))
            elif item["kind"] == "wrong_class":
                per[d["class_name"]]["fp"] += 1
                per[g["class_name"]]["fn"] += 1
                conf[idx[g["class_name"]], idx[d["class_name"]]] += 1
                scored.append((float(d.get("score") or 0), False, d["class_name"]))
            elif item["kind"] == "fp":
                per[d["class_name"]]["fp"] += 1
                conf[n, idx[d["class_name"]]] += 1
                scored.append((float(d.get("score") or 0), False, d["class_name"]))
            else:
                per[g["class_name"]]["fn"] += 1
                conf[idx[g["class_name"]], n] += 1
    rows = {}
    for c, v in per.items():
        p = v["tp"] / max(v["tp"] + v["fp"], 1)
        r = v["tp"] / max(v["tp"] + v["fn"], 1)
        rows[c] = {**v, "precision": p, "recall": r, "f1": 2 * p * r / max(p + r, 1e-9)}
    n_gt = sum(v["tp"] + v["fn"] for v in per.values())
    scored.sort(key=lambda t: -t[0])
    tp_cum = np.cumsum([s[1] for s in scored]) if scored else np.zeros(0)
    k = np.arange(1, len(scored) + 1)
    return {
        "per_class": rows,
        "pr_recall": tp_cum / max(n_gt, 1),
        "pr_precision": tp_cum / np.maximum(k, 1),
        "confusion": conf,
        "scores_tp": np.array([s[0] for s in scored if s[1]]),
        "scores_fp": np.array([s[0] for s in scored if not s[1]]),
        "images": sorted(by_image),
    }


def metrics_markdown(stats: dict) -> str:
    lines = ["| class | TP | FP | FN | P | R | F1 |", "|---|---|---|---|---|---|---|"]
    for c, v in stats["per_class"].items():
        if v["tp"] + v["fp"] + v["fn"] == 0:
            continue
        lines.append(f"| {c} | {v['tp']} | {v['fp']} | {v['fn']} | {v['precision']:.2f} | "
                     f"{v['recall']:.2f} | {v['f1']:.2f} |")
    return "\n".join(lines) if len(lines) > 2 else "No detections matched yet."
