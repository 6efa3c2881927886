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

No click here: `app/cli/experiments_geometry.py` is the command and prints what this returns.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any, NamedTuple

import numpy as np

from inference.distance import DistanceSettings

REACH_M = 10.0  # the simulated depth camera's reach (maps.sim.render.DEPTH_MAX)
MIN_VISIBLE_PX = 40  # objects the generator labels with fewer visible pixels are not scored


def _image_pose(image: dict) -> Any:
    """The image's robot pose (map frame), as the distance job reads it."""
    from app.jobs.kinds.perception import pose_for

    return pose_for(image)


def rerender_frame(meta: dict, cache: dict) -> Any | None:
    """Re-render a stored synthetic frame from its generator record (world seed, dataset
    seed, index, planned target): the generator is deterministic, so this reproduces the
    frame, with the renderer's exact depth and per-pixel object ids. None when the render's
    labels differ from the stored ones (other generator options), so a ground truth is never
    taken from a different scene. `cache` keeps one simulator per world between calls."""
    from maps.sim.dataset import DatasetOptions, ViewPlanner, dataset_frame
    from maps.sim.sim import Simulator
    from maps.sim.world import build_world

    try:
        ws, seed, i = int(meta["world_seed"]), int(meta["seed"]), int(meta["index"])
        target_class = str(meta["plan"]["target_class"])
    except (KeyError, TypeError, ValueError):
        return None
    if ws not in cache:
        w = build_world(ws)
        cache[ws] = (Simulator(w), ViewPlanner(w))
    sim, planner = cache[ws]
    frame, _plan, _split = dataset_frame(sim, planner, seed, i, target_class, DatasetOptions())
    if [o.to_json() for o in frame.objects] != meta.get("objects"):
        return None
    return frame


def nearest_visible_point(frame: Any, obj_id: int, footprints: list, pose: Any,
                          rfac: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Ground truth for one boxed object: the point of the object the camera sees (its
    pixels in the renderer's surface-id image, at the exact noiseless depth) nearest the
    camera in horizontal range, as map (x, y), and that range. For a transparent object the
    pane returns no depth, so its visible floor line (footprint boundary points whose pixel
    shows the pane) is a candidate too. None when nothing of it is measurable."""
    from inference.camera import backproject, project

    intr, mount = frame.intrinsics, frame.mount
    cands = []
    v, u = np.nonzero(frame.surface_ids == obj_id)
    if len(v):
        z = frame.depth_m[v, u]
        r = z * rfac[v, u]
        k = int(np.argmin(r))
        p = mount.optical_to_base(backproject(intr, np.array([u[k]]), np.array([v[k]]), np.array([z[k]])))
        cands.append((float(r[k]), pose.base_to_map(p)[0, :2]))
    pane = (frame.instances == obj_id) & (frame.surface_ids != obj_id)
    if pane.any() and footprints:
        pts = []
        for poly in footprints:
            q = np.asarray(poly, float)
            for a, b in zip(q, np.roll(q, -1, axis=0), strict=True):
                t = np.linspace(0, 1, max(2, int(np.ceil(np.hypot(*(b - a)) / 0.02))), endpoint=False)[:, None]
                pts.append(a + (b - a) * t)
        xy = np.concatenate(pts)
        base = pose.map_to_base(np.column_stack([xy, np.zeros(len(xy))]))
        pu, pv, pz = project(intr, mount.base_to_optical(base))
        ok = (pz > 0.05) & (pu >= 0) & (pu < intr.width - 0.5) & (pv >= 0) & (pv < intr.height - 0.5)
        iu, iv = np.round(pu[ok]).astype(int), np.round(pv[ok]).astype(int)
        # visible: the pane owns that pixel or its neighbour above (the line is its lower edge)
        seen = pane[iv, iu] | pane[np.maximum(iv - 1, 0), iu]
        if seen.any():
            cam = mount.translation()
            d = np.hypot(base[ok, 0] - cam[0], base[ok, 1] - cam[1])[seen]
            k = int(np.argmin(d))
            cands.append((float(d[k]), xy[ok][seen][k]))
    if not cands:
        return None
    r, xy = min(cands, key=lambda c: c[0])
    return np.asarray(xy, float), r


ORACLE_BINS: tuple[tuple[float, float], ...] = ((0.0, 2.0), (2.0, 5.0), (5.0, REACH_M))
ORACLE_WINDOW_PX = 5  # the dense oracle's smoothing window (5 x 5 same-object pixels)


def _place(frame: Any, pose: Any, rfac: np.ndarray, u: int, v: int, r: float) -> np.ndarray:
    """Map (x, y) of the point at horizontal range r on pixel (u, v)'s ray, as the estimator
    places its own reading."""
    from inference.camera import backproject

    z = np.array([r / float(rfac[v, u])])
    p = frame.mount.optical_to_base(backproject(frame.intrinsics, np.array([u]), np.array([v]), z))
    return pose.base_to_map(p)[0, :2]


def oracle_errors(frame: Any, obj_id: int, box: np.ndarray, depth_m: np.ndarray, gt: tuple[np.ndarray, float],
                  pose: Any, rfac: np.ndarray, settings: DistanceSettings) -> dict[str, float | None]:
    """Squared map-position errors (m^2) that estimators told the object's own pixels (the
    re-render's surface ids: a PERFECT layer choice) reach on the measured depth `depth_m`
    (float metres, NaN = no return), against the truth `gt` (map xy, range), per variant:

    - "true_pixel": the measured range at the truth's own pixel, on its ray: the sensor's
      noise alone (no lateral error; no return there: None);
    - "object_5x5": each of the object's pixels with a return averaged with its same-object
      neighbours in a 5 x 5 window, the nearest of those: what a dense reader reaches that
      knows which pixels are the object (its lateral error is real: on a broad surface the
      nearest point moves under noise);
    - "object_grid": the estimator's grid reader (`sample_box_ranges` over the box, same-layer
      3 x 3 smoothing, the smooth_q-th percentile, `layer_near_part`) on the grid samples
      that fall on the object, without the dense re-read;
    - "object_reader": the same followed by the estimator's dense re-read
      (`refine_near_part`, with the object's samples' range as the layer): the floor of the
      present reader with its layer chosen right (None when settings turn the re-read off).

    None where the variant has nothing to read (no return on the object's pixels, or the
    truth is a glass pane's floor line, which depth cannot see). The gap between these and
    the estimator, box by box, is what its layer choice and its reader cost."""
    import cv2

    from inference.depth_layers import layer_near_part, refine_near_part
    from inference.distance import rise_factor, sample_box_ranges

    intr, mount = frame.intrinsics, frame.mount
    out: dict[str, float | None] = {"true_pixel": None, "object_5x5": None, "object_grid": None,
                                    "object_reader": None}
    own = frame.surface_ids == obj_id
    v, u = np.nonzero(own)
    if not len(v):
        return out
    r_exact = frame.depth_m[v, u] * rfac[v, u]
    k = int(np.argmin(r_exact))
    meas = depth_m * rfac  # measured horizontal range, NaN = no return
    if abs(float(r_exact[k]) - gt[1]) < 1e-6:  # the truth is this pixel (not a pane's floor line)
        x = float(meas[v[k], u[k]])
        if np.isfinite(x):
            out["true_pixel"] = float(np.sum((_place(frame, pose, rfac, int(u[k]), int(v[k]), x) - gt[0]) ** 2))
    ok = own & np.isfinite(meas)
    if ok.any():
        y0, y1, x0, x1 = v.min(), v.max() + 1, u.min(), u.max() + 1
        okc = ok[y0:y1, x0:x1]
        val = np.where(okc, meas[y0:y1, x0:x1], 0).astype(np.float64)
        win = (ORACLE_WINDOW_PX, ORACLE_WINDOW_PX)
        tot = cv2.boxFilter(val, -1, win, normalize=False, borderType=cv2.BORDER_CONSTANT)
        cnt = cv2.boxFilter(okc.astype(np.float64), -1, win, normalize=False, borderType=cv2.BORDER_CONSTANT)
        sm = np.where(okc, tot / np.maximum(cnt, 1.0), np.inf)
        i = int(np.argmin(sm))
        iy, ix = divmod(i, sm.shape[1])
        p = _place(frame, pose, rfac, int(x0 + ix), int(y0 + iy), float(sm.flat[i]))
        out["object_5x5"] = float(np.sum((p - gt[0]) ** 2))
    samples, _area, flat = sample_box_ranges(depth_m.astype(np.float32), np.asarray(box, float)[None],
                                             intr, mount, 1.0, settings.grid)
    mine = np.where(own.ravel()[flat[0]], samples[0], np.nan).astype(np.float32)
    if np.isfinite(mine).any():
        lo, hi = np.array([np.nanmin(mine)], np.float32), np.array([np.nanmax(mine)], np.float32)
        q = settings.smooth_q if settings.smooth_q is not None else settings.contact_q
        r, col = layer_near_part(mine[None], lo, hi, settings.grid, q)
        if np.isfinite(r[0]):
            px = int(flat[0, col[0]])
            p = _place(frame, pose, rfac, px % intr.width, px // intr.width, float(r[0]))
            out["object_grid"] = float(np.sum((p - gt[0]) ** 2))
            if settings.refine_cells > 0:
                b = np.asarray(box, float)
                cu, cv = (b[2] - b[0]) / settings.grid, (b[3] - b[1]) / settings.grid
                ru = np.array([min(np.ceil(settings.refine_cells * cu), settings.refine_max_px)], np.int64)
                rv = np.array([min(np.ceil(settings.refine_cells * cv), settings.refine_max_px)], np.int64)
                bi = np.array([[np.floor(b[0]), np.floor(b[1]), np.ceil(b[2]), np.ceil(b[3])]], np.int64)
                r2, px2 = refine_near_part(depth_m.astype(np.float32), rfac, rise_factor(intr, mount), mount.height,
                                           np.array([px]), lo, hi, np.array([True]), bi, ru, rv,
                                           settings.refine_half_px, settings.layer_tol_m, settings.layer_tol_rel,
                                           settings.floor_height_m, settings.floor_height_rel)
                if np.isfinite(r2[0]):
                    u2, v2 = int(px2[0]) % intr.width, int(px2[0]) // intr.width
                    p = _place(frame, pose, rfac, u2, v2, float(r2[0]))
                out["object_reader"] = float(np.sum((p - gt[0]) ** 2))
    return out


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


def object_truth(frame: Any, world: Any, obj_id: int, pose: Any,
                 rfac: np.ndarray) -> tuple[np.ndarray, float] | None:
    """`nearest_visible_point` of a boxed object of the world (its footprints from the world;
    a walker or other object without one has none)."""
    try:
        footprints = world.object(obj_id).footprints
    except KeyError:
        footprints = []
    return nearest_visible_point(frame, obj_id, footprints, pose, rfac)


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


# seed 002's rule for a correct position (section VI.C): squared error below 0.1 m^2 (its
# 47 of 54 obstacles, 87 %); reported beside the MSE, which one gross miss dominates
SEED002_CORRECT_M2 = 0.1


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
            "within_0_1m2": float(np.mean(sq < SEED002_CORRECT_M2)) if len(sq) else None}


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
        "within_0_1m2": float(np.mean(sq < SEED002_CORRECT_M2)) if len(sq) else None,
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


# The learned layer choice's fit (inference.distance.LAYER_SCORER_WEIGHTS): each candidate
# layer of each box is scored by what choosing it really costs, i.e. the squared map-position
# error of the whole estimator with that layer forced (its later rules included), and a
# linear softmax over a box's candidates is fitted to minimise the expected cost.
SCORER_LAMBDA = 1.0  # L2 penalty (leave-one-seed-out: 0.3 did worse over six seeds, 3 over ten)
SCORER_NONE_COST = 1.0  # m^2: the cost given to a forced choice that ends with no distance
SCORER_START_CHOSEN = 5.0  # the fit starts from "keep the rules' layer"


def scorer_training_data(store: Any, progress: Callable[[float, str], None] | None = None,
                         settings: DistanceSettings | None = None
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per box where the scorer chooses (two or more candidate layers, a depth reading, a
    ground truth) of the store's synthetic frames: its candidates' features (B, K, F), which
    candidates exist (B, K) and each one's cost (B, K): the squared map-position error of
    `estimate_distances` forced to take it (`force_layer`), SCORER_NONE_COST where that gives
    no distance. The rules' layer costs what the rules give (forcing it changes nothing)."""
    from dataclasses import replace

    from inference.distance import estimate_distances, range_factor

    base = replace(settings or DistanceSettings(), keep_layer_features=True, force_layer=None)
    k_max = base.layer_candidates
    feats, valid, costs = [], [], []
    for sf in scored_frames(store, progress):
        if sf.frame is None:
            continue
        _iid, objs, frame, world, intr, mount, pose, depth, boxes = sf
        classes = [o["class"] for o in objs]
        rfac = range_factor(intr, mount)
        gts = [object_truth(frame, world, int(o["id"]), pose, rfac) for o in objs]
        res = estimate_distances(boxes, classes, depth, intr, mount, base)
        rows = [j for j in range(len(objs)) if res.layer_count[j] >= 2 and gts[j] is not None]
        if not rows:
            continue
        cost = np.zeros((len(objs), k_max))
        for k in range(k_max):
            forced = estimate_distances(boxes, classes, depth, intr, mount, replace(base, force_layer=k))
            xy = pose.base_to_map(forced.point_base)[:, :2]
            for j in rows:
                if k < res.layer_count[j]:
                    ok = forced.method[j] != "none"
                    cost[j, k] = float(np.sum((xy[j] - gts[j][0]) ** 2)) if ok else SCORER_NONE_COST
        for j in rows:
            feats.append(res.layer_features[j])
            valid.append(np.arange(k_max) < res.layer_count[j])
            costs.append(cost[j])
    n_f = len(base.layer_weights or ()) or 1
    if not feats:
        return np.zeros((0, k_max, n_f)), np.zeros((0, k_max), bool), np.zeros((0, k_max))
    return np.array(feats), np.array(valid), np.array(costs)


def _expected_cost(w: np.ndarray, feats: np.ndarray, valid: np.ndarray, costs: np.ndarray,
                   lam: float) -> tuple[float, np.ndarray]:
    """Sum over boxes of the softmax-expected cost of their candidates, plus lam |w|^2, and
    its gradient."""
    s = np.where(valid, feats @ w, -1e9)
    e = np.exp(s - s.max(axis=1, keepdims=True)) * valid
    p = e / e.sum(axis=1, keepdims=True)
    expect = (p * costs).sum(axis=1)
    grad = np.einsum("nk,nkf->f", p * (costs - expect[:, None]), feats)
    return float(expect.sum() + lam * w @ w), grad + 2 * lam * w


def fit_layer_scorer(data: list[tuple[np.ndarray, np.ndarray, np.ndarray]], lam: float = SCORER_LAMBDA
                     ) -> np.ndarray:
    """The layer scorer's weights from `scorer_training_data` of one or more stores:
    minimise the expected squared position error of the softmax over each box's candidates
    (L-BFGS from "keep the rules' layer"; deterministic). Choosing by the argmax of these
    weights is what `estimate_distances` does."""
    from scipy.optimize import minimize

    from inference.depth_layers import LAYER_FEATURES

    feats, valid, costs = (np.concatenate([d[i] for d in data]) for i in range(3))
    w0 = np.zeros(feats.shape[2])
    w0[LAYER_FEATURES.index("chosen")] = SCORER_START_CHOSEN
    if not len(feats):
        return w0
    costs = np.where(valid, costs, 0.0)
    return minimize(_expected_cost, w0, args=(feats, valid, costs, lam), jac=True, method="L-BFGS-B").x


def scorer_cost(w: np.ndarray, data: tuple[np.ndarray, np.ndarray, np.ndarray]) -> tuple[float, float]:
    """Total squared error (m^2) over the boxes of `data` choosing by `w`'s argmax, and
    keeping the rules' layer: what the fit buys, box for box."""
    from inference.depth_layers import LAYER_FEATURES

    feats, valid, costs = data
    if not len(feats):
        return 0.0, 0.0
    rows = np.arange(len(feats))
    pick = np.where(valid, feats @ w, -np.inf).argmax(axis=1)
    chosen = feats[..., LAYER_FEATURES.index("chosen")] > 0
    # the scorer keeps the rules' layer unless its best candidate is another one
    cost = np.where(chosen[rows, pick], costs[rows, np.argmax(chosen & valid, axis=1)], costs[rows, pick])
    keep = costs[rows, np.argmax(chosen & valid, axis=1)]
    return float(cost.sum()), float(keep.sum())


# The refusal predictor's fit (inference.distance_refusal.REFUSAL_WEIGHTS): each reading's squared
# map-position error, from the estimator's own view of its box (`refusal_features`), by a
# log-linear mean (quasi-Poisson deviance, so exp of the fit is an expected squared error,
# not a median, and refusing above 1 m^2 is refusing an expected error above 1 m^2).
REFUSAL_LAMBDA = 100.0  # L2 penalty on standardised features (leave-one-seed-out deviance: 0.3-100 alike)
GROSS_SQ_M2 = 1.0  # a reading off by more than this is a gross miss: 1 m cannot tell the zones apart


def refusal_training_data(store: Any, progress: Callable[[float, str], None] | None = None,
                          settings: DistanceSettings | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per box of the store's synthetic frames with a reading (refusal off) and a ground
    truth: its REFUSAL_FEATURES (B, F) and its squared map-position error (B,)."""
    from dataclasses import replace

    from inference.distance import estimate_distances, range_factor
    from inference.distance_refusal import REFUSAL_FEATURES

    base = replace(settings or DistanceSettings(), keep_layer_features=True, force_layer=None,
                   refuse_unreliable=False)
    xs, ys = [], []
    for sf in scored_frames(store, progress):
        if sf.frame is None:
            continue
        _iid, objs, frame, world, intr, mount, pose, depth, boxes = sf
        res = estimate_distances(boxes, [o["class"] for o in objs], depth, intr, mount, base)
        if res.refusal_features is None:
            continue
        xy = pose.base_to_map(res.point_base)[:, :2]
        rfac = range_factor(intr, mount)
        for j, o in enumerate(objs):
            gt = object_truth(frame, world, int(o["id"]), pose, rfac)
            if gt is None or res.method[j] == "none":
                continue
            xs.append(res.refusal_features[j])
            ys.append(float(np.sum((xy[j] - gt[0]) ** 2)))
    if not xs:
        return np.zeros((0, len(REFUSAL_FEATURES))), np.zeros(0)
    return np.array(xs), np.array(ys)


def fit_refusal(data: list[tuple[np.ndarray, np.ndarray]], lam: float = REFUSAL_LAMBDA) -> np.ndarray:
    """The refusal predictor's weights from `refusal_training_data` of one or more stores:
    log E[squared error] linear in the features, by minimising the quasi-Poisson deviance
    (sum exp(eta) - y eta) plus lam |w|^2 on standardised features (the bias unpenalised),
    L-BFGS from the mean; returned in the raw features' units (`predicted_sq_error` takes
    them as they are). Deterministic."""
    from scipy.optimize import minimize

    x = np.concatenate([d[0] for d in data])
    y = np.concatenate([d[1] for d in data])
    w = np.zeros(x.shape[1])
    if not len(y):
        return w
    mu, sd = x.mean(axis=0), x.std(axis=0)
    mu[0], sd[0] = 0.0, 1.0  # the bias column
    sd[sd < 1e-9] = 1.0
    z = (x - mu) / sd
    pen = np.ones(len(w))
    pen[0] = 0.0

    def obj(v: np.ndarray) -> tuple[float, np.ndarray]:
        eta = np.clip(z @ v, -30.0, 30.0)
        e = np.exp(eta)
        return float((e - y * eta).sum() + lam * (pen * v) @ v), z.T @ (e - y) + 2 * lam * pen * v

    w[0] = np.log(max(float(y.mean()), 1e-9))
    v = minimize(obj, w, jac=True, method="L-BFGS-B", options={"maxiter": 5000}).x
    raw = v / sd
    raw[0] -= float(mu @ raw)
    return raw


def refusal_figures(w: np.ndarray, data: tuple[np.ndarray, np.ndarray], threshold: float = 1.0) -> dict:
    """What refusing the readings `w` predicts worse than `threshold` m^2 does on `data`:
    readings before and after, refused, how many of those were really gross misses (over
    GROSS_SQ_M2; the precision), gross misses before and left, MSE before and after."""
    from inference.distance_refusal import predicted_sq_error

    x, y = data
    ref = predicted_sq_error(x, w) > threshold if len(y) else np.zeros(0, bool)
    gross = y > GROSS_SQ_M2
    return {"readings": len(y), "kept": int((~ref).sum()), "refused": int(ref.sum()),
            "refused_gross": int((ref & gross).sum()),
            "precision": float((ref & gross).sum() / ref.sum()) if ref.any() else None,
            "gross": int(gross.sum()), "gross_left": int((gross & ~ref).sum()),
            "mse_m2": float(y.mean()) if len(y) else None,
            "mse_kept_m2": float(y[~ref].mean()) if (~ref).any() else None}
