"""The safe-distance reference experiment: every ground-truth box of the stored synthetic
frames through `estimate_distances`, scored against the simulated scene itself.

Ground truth per object: its nearest visible point (`nearest_visible_point`), from the frame
re-rendered exactly (`rerender_frame`): the quantity a depth camera can measure and a safety
distance is about. (The footprint-only truth used before counted footprint points hidden
behind occluders or inside the object, and had none for the people and occluders the
generator places, a third of the boxes.) Estimated: `estimate_distances` on the stored noisy
depth and the true box, in the map frame. `summarise` groups the records per class,
occlusion level, method and true range; the headline is the plain MSE over all boxes with a
distance, printed beside the count of boxes without one; a trimmed MSE is given only beside it.

The truth and the oracles are app/experiments/distance_truth.py, the fits of the learned
layer scorer and the refusal predictor app/experiments/distance_fit.py. No click here: `app/cli/experiments_geometry.py` is the command and prints what this returns.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any, NamedTuple

import numpy as np

from app.experiments.distance_truth import (
    REACH_M,
    object_truth,
    oracle_errors,
    rerender_frame,
)
from inference.distance import DistanceSettings

MIN_VISIBLE_PX = 40  # objects the generator labels with fewer visible pixels are not scored
ORACLE_BINS: tuple[tuple[float, float], ...] = ((0.0, 2.0), (2.0, 5.0), (5.0, REACH_M))


def _image_pose(image: dict) -> Any:
    """The image's robot pose (map frame), as the distance job reads it."""
    from app.jobs.kinds.perception import pose_for

    return pose_for(image)


def oracle_summary(recs: list[dict]) -> dict[str, dict[str, dict]]:
    """Per oracle variant and true-range bin (0-2, 2-5, 5-10 m, all within the reach, all):
    boxes it reads, its MSE, and the estimator's MSE on those of them it gave a distance
    (so the two are compared on the same boxes)."""
    out: dict[str, dict[str, dict]] = {}
    bins = [(f"range {lo:g}-{hi:g} m", lo, hi) for lo, hi in ORACLE_BINS]
    bins += [(f"range <{REACH_M:g} m (reach)", 0.0, REACH_M), ("all", 0.0, np.inf)]
    variants = list(dict.fromkeys(k for r in recs for k in (r.get("oracle") or {})))
    for name in variants:
        rows: dict[str, dict] = {}
        for label, lo, hi in bins:
            sel = [r for r in recs if lo <= r["true_m"] < hi and (r.get("oracle") or {}).get(name) is not None]
            both = [r for r in sel if r["sq_m2"] is not None]
            rows[label] = {
                "n": len(sel),
                "oracle_mse_m2": float(np.mean([r["oracle"][name] for r in sel])) if sel else None,
                "n_estimated": len(both),
                "oracle_mse_on_estimated_m2": (float(np.mean([r["oracle"][name] for r in both]))
                                               if both else None),
                "estimator_mse_m2": float(np.mean([r["sq_m2"] for r in both])) if both else None,
            }
        out[name] = rows
    return out


def range_bin(d: float) -> str:
    """True-range bin; 10 m is the simulated depth camera's reach (no returns beyond)."""
    for lo, hi in ((0, 2), (2, 4), (4, 6), (6, REACH_M)):
        if d < hi:
            return f"range {lo}-{hi:g} m"
    return f"range {REACH_M:g}+ m"


class ScoredFrame(NamedTuple):
    """One stored synthetic frame as the distance experiment and the scorer's fit read it:
    its scored objects (enough visible pixels), the exact re-render (None: it did not
    reproduce its labels), and the estimator's inputs."""

    image_id: int
    objects: list[dict]
    frame: Any | None
    world: Any = None
    intr: Any = None
    mount: Any = None
    pose: Any = None
    depth: np.ndarray | None = None
    boxes: np.ndarray | None = None


def scored_frames(store: Any, progress: Callable[[float, str], None] | None = None) -> Iterator[ScoredFrame]:
    """The store's synthetic frames with objects to score, each re-rendered for its ground
    truth (one simulator per world, kept between frames), with progress per stored image."""
    from app.jobs.kinds.perception import camera_mount_for
    from inference.depth import to_metres
    from inference.intrinsics_io import from_store

    cache: dict[int, tuple] = {}
    ids = store.images.ids(source="synthetic")
    for n_done, iid in enumerate(ids):
        if progress is not None:
            progress((n_done + 1) / len(ids), f"image {iid}")
        img = store.images.get(iid)
        meta = img.get("meta") or {}
        objs = [o for o in meta.get("objects", []) if o.get("visible_px", 0) >= MIN_VISIBLE_PX]
        if not objs or meta.get("world_seed") is None:
            continue
        frame = rerender_frame(meta, cache)
        if frame is None:
            yield ScoredFrame(iid, objs, None)
            continue
        boxes = np.array([o["box"] for o in objs], float)
        boxes[:, 2:] += 1  # the sim's boxes are inclusive pixel bounds
        yield ScoredFrame(iid, objs, frame, cache[int(meta["world_seed"])][0].world, from_store(img["intrinsics"]),
                          camera_mount_for(img), _image_pose(img),
                          to_metres(store.images.load_depth(iid), scale=float(img["depth_scale"] or 1000.0)), boxes)


def collect_records(store: Any, settings: DistanceSettings,
                    progress: Callable[[float, str], None] | None = None,
                    oracle: bool = True) -> tuple[list[dict], int, int, int]:
    """One record per scored box of the store's synthetic frames: image, object id, class,
    occlusion level, method, true and estimated range, signed range error and squared map
    position error (None without a distance), the no-distance reason, box, and (with
    `oracle`) the perfect-layer-choice errors of `oracle_errors`. Also returns the number of frames, the
    objects with nothing measurable and the frames that did not re-render to their labels."""
    from inference.distance import estimate_distances, range_factor

    recs: list[dict] = []
    skipped = mismatched = 0
    for sf in scored_frames(store, progress):
        if sf.frame is None:
            mismatched += 1
            continue
        iid, objs, frame, world, intr, mount, pose, depth, boxes = sf
        assert depth is not None and boxes is not None  # (every reproduced frame has both)
        res = estimate_distances(boxes, [o["class"] for o in objs], depth, intr, mount, settings)
        est_xy = pose.base_to_map(res.point_base)[:, :2]
        rfac = range_factor(intr, mount)
        for j, o in enumerate(objs):
            gt = object_truth(frame, world, int(o["id"]), pose, rfac)
            if gt is None:
                skipped += 1
                continue
            ok = res.method[j] != "none"
            orc = (oracle_errors(frame, int(o["id"]), boxes[j], depth, gt, pose, rfac, settings)
                   if oracle else None)
            recs.append({"image": iid, "id": int(o["id"]), "class": o["class"],
                         "level": o.get("level", "?"), "method": str(res.method[j]),
                         "true_m": gt[1], "est_m": float(res.distance_m[j]) if ok else None,
                         "err_m": float(res.distance_m[j] - gt[1]) if ok else None,
                         "sq_m2": float(np.sum((est_xy[j] - gt[0]) ** 2)) if ok else None,
                         "reason": None if ok else str(res.reason[j]),
                         "box": [int(x) for x in o["box"]], "oracle": orc})
    return recs, len(store.images.ids(source="synthetic")), skipped, mismatched


# Macias-Garcia et al.'s ("CNN Based Perception System for Collision Avoidance ... Stereo
# Vision") rule for a correct position (section VI.C): squared error below 0.1 m^2 (its
# 47 of 54 obstacles, 87 %); reported beside the MSE, which one gross miss dominates
STEREO_CORRECT_M2 = 0.1


def group_stats(rs: list[dict]) -> dict:
    """Counts and error figures of a group of records (None where it has no distance)."""
    got = [r for r in rs if r["sq_m2"] is not None]
    sq = np.array([r["sq_m2"] for r in got])
    err = np.array([r["err_m"] for r in got])
    return {"n": len(rs), "no_distance": len(rs) - len(got),
            "floor_plane": sum(r["method"] == "floor_plane" for r in rs),
            "mean_err_m": float(err.mean()) if len(err) else None,
            "median_abs_err_m": float(np.median(np.abs(err))) if len(err) else None,
            "p95_abs_err_m": float(np.percentile(np.abs(err), 95)) if len(err) else None,
            "position_mse_m2": float(sq.mean()) if len(sq) else None,
            "within_0_1m2": float(np.mean(sq < STEREO_CORRECT_M2)) if len(sq) else None}


def _reason_counts(recs: list[dict]) -> dict[str, dict[str, int]]:
    out: dict[str, dict[str, int]] = {}
    for r in recs:
        key = (r.get("reason") or "?").split(":")[0].split(" (")[0]
        c = out.setdefault(key, {"n": 0, "within_reach": 0})
        c["n"] += 1
        c["within_reach"] += int(r["true_m"] < REACH_M)
    return dict(sorted(out.items(), key=lambda kv: -kv[1]["n"]))


def summarise(recs: list[dict], skipped: int, mismatched: int, settings: dict
              ) -> tuple[dict, dict[str, dict], list[dict]]:
    """The experiment's figures (its JSON line): per group (class, occlusion, method, true
    range, with "range <10 m (reach)" over all boxes within the reach) and overall: MSE over
    the boxes with a distance, beside the no-distance count; trimmed MSE (without the worst
    5 %), the median squared error, the five worst boxes and the 20 worst within the reach.
    Also every group's stats in
    table order, and the worst records (at least the worst 5 %), for the CLI's table."""
    keyed: dict[str, dict[str, list]] = {"class": {}, "occlusion": {}, "method": {}, "range": {}}
    for r in recs:
        keyed["class"].setdefault(r["class"], []).append(r)
        keyed["occlusion"].setdefault(f"occlusion {r['level']}", []).append(r)
        keyed["method"].setdefault(f"method {r['method']}", []).append(r)
        keyed["range"].setdefault(range_bin(r["true_m"]), []).append(r)
        if r["true_m"] < REACH_M:
            keyed["range"].setdefault(f"range <{REACH_M:g} m (reach)", []).append(r)
    out: dict[str, dict] = {}
    for g in keyed.values():
        for k in sorted(g):
            out[k] = group_stats(g[k])
    got = [r for r in recs if r["sq_m2"] is not None]
    sq = np.sort([r["sq_m2"] for r in got])
    overall = float(sq.mean()) if len(sq) else None
    keep = int(np.floor(0.95 * len(sq)))
    trimmed = float(sq[:keep].mean()) if keep else None
    err = np.abs([r["err_m"] for r in got])
    ranked = sorted(got, key=lambda r: -r["sq_m2"])
    worst = ranked[: max(5, len(sq) - keep)]
    fields = ("image", "class", "level", "method", "true_m", "est_m", "sq_m2")
    per_class = {k: v for k, v in out.items() if not k.startswith(("occlusion", "method", "range"))}
    figures = {
        "per_class": {**per_class, **{k: v for k, v in out.items() if k.startswith("occlusion")}},
        "per_method": {k: v for k, v in out.items() if k.startswith("method")},
        "per_range": {k: v for k, v in out.items() if k.startswith("range")},
        "position_mse_m2": overall, "position_mse_without_worst5pct_m2": trimmed,
        "median_position_sq_m2": float(np.median(sq)) if len(sq) else None,
        "median_abs_err_m": float(np.median(err)) if len(err) else None,
        "within_25cm": float(np.mean(err <= 0.25)) if len(err) else None,
        "within_0_1m2": float(np.mean(sq < STEREO_CORRECT_M2)) if len(sq) else None,
        "boxes": len(recs), "no_distance": len(recs) - len(got),
        # why, by the reason's first clause (e.g. "the box's floor contact is beyond ... reach"),
        # with how many of those boxes truly lie within the reach
        "no_distance_reasons": _reason_counts([r for r in recs if r["sq_m2"] is None]),
        "skipped": skipped,
        "not_reproducible": mismatched,
        "worst": [{k: r[k] for k in fields} for r in worst[:5]],
        # what is left once the beyond-reach boxes are set aside: the estimator's own errors
        "worst_within_reach": [{k: r[k] for k in fields} for r in ranked if r["true_m"] < REACH_M][:20],
        "settings": settings,
    }
    if any(r.get("oracle") for r in recs):
        # what a perfect layer choice reaches under this sensor's noise (see oracle_errors)
        figures["oracle"] = oracle_summary(recs)
    return figures, out, worst
