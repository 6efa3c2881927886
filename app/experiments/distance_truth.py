"""Ground truth for the distance experiment: each stored synthetic frame re-rendered exactly
from its generator record (`rerender_frame`), each boxed object's nearest visible point
(`nearest_visible_point`: the quantity a depth camera can measure and a safety distance is
about), and what estimators told the object's own pixels reach on the same noisy depth
(`oracle_errors`: the floor this sensor's noise sets). Apart from the scoring because the
layer scorer's and the refusal predictor's fits need the same truth.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from inference.distance import DistanceSettings

REACH_M = 10.0  # the simulated depth camera's reach (maps.sim.render.DEPTH_MAX)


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


def object_truth(frame: Any, world: Any, obj_id: int, pose: Any,
                 rfac: np.ndarray) -> tuple[np.ndarray, float] | None:
    """`nearest_visible_point` of a boxed object of the world (its footprints from the world;
    a walker or other object without one has none)."""
    try:
        footprints = world.object(obj_id).footprints
    except KeyError:
        footprints = []
    return nearest_visible_point(frame, obj_id, footprints, pose, rfac)
