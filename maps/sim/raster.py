"""Screen-space primitives of the z-buffer: camera transform, near clipping, edge set-up, spans.

`Renderer.rasterise` draws faces by pixel-centre sampling; what it needs per face is computed
here, vectorised over all faces of a frame: the map-to-optical transform, Sutherland-Hodgman
clipping against the near plane, the edge half-planes solved for u per row (`Setup`), the
inverse-depth plane 1/z = a*u + b*v + c, and the row bands a large face is drawn in. Also the
tile minimum used for occlusion culling. Pure functions on arrays, no state: they are the exact
geometry rule the tests check, kept apart from the drawing loop and the shading.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inference.camera import CameraMount, Intrinsics, Pose2D
from maps.sim.faces import MAX_VERTS, FaceArrays

NEAR = 0.05


def camera_transform(pose: Pose2D, mount: CameraMount) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) with p_optical = R @ p_map + t."""
    r_bo = mount.rotation_base_optical()
    c, s = np.cos(pose.yaw), np.sin(pose.yaw)
    rz_inv = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    r = r_bo.T @ rz_inv
    t = -r_bo.T @ (rz_inv @ np.array([pose.x, pose.y, 0.0]) + mount.translation())
    return r, t


def clip_near(poly: np.ndarray, near: float = NEAR) -> np.ndarray:
    """Sutherland-Hodgman against z >= near (optical frame)."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out) if out else np.zeros((0, 3))


PAD = MAX_VERTS + 2  # a near-clipped polygon gains at most one vertex (plus slack)
STRUCTURE_MAX_ID = 999  # ids below this (floor, ceiling, walls) are drawn first as occluders
TILE = 16


@dataclass
class Setup:
    """Screen-space set-up of the faces to draw, arrays aligned with `idx`.

    A pixel centre (u, v) with bbox rows r0..r1 is inside face j iff
    max_e(bl[j,e] * v + cl[j,e]) <= u <= min_e(bh[j,e] * v + ch[j,e]) (the edge half-planes
    solved for u), and its inverse depth is a*u + b*v + c."""

    idx: np.ndarray  # (K,) face indices
    box: np.ndarray  # (K, 4) int r0, r1, c0, c1 (inclusive, inside the image)
    bl: np.ndarray
    cl: np.ndarray
    bh: np.ndarray
    ch: np.ndarray
    plane: np.ndarray  # (K, 3)
    near_invz: np.ndarray  # (K,) largest 1/z over the face (inf when near-clipped)


def setup_faces(faces: FaceArrays, keep: np.ndarray, vc: np.ndarray, nc: np.ndarray,
                intr: Intrinsics) -> Setup:
    h, w = intr.height, intr.width
    v = vc[keep]
    k = len(keep)
    pu = np.empty((k, PAD))
    pv = np.empty((k, PAD))
    clip = (v[..., 2] < NEAR).any(1)
    ok = np.ones(k, bool)
    near_invz = np.full(k, np.inf)
    nc_ = ~clip
    if nc_.any():
        z = v[nc_, :, 2]
        u_ = intr.fx * v[nc_, :, 0] / z + intr.cx
        v_ = intr.fy * v[nc_, :, 1] / z + intr.cy
        pu[nc_, :MAX_VERTS] = u_
        pv[nc_, :MAX_VERTS] = v_
        pu[nc_, MAX_VERTS:] = u_[:, -1:]
        pv[nc_, MAX_VERTS:] = v_[:, -1:]
        near_invz[nc_] = (1.0 / z).max(1)
    for j in np.nonzero(clip)[0]:
        poly = clip_near(v[j, :faces.nverts[keep[j]]])
        if len(poly) < 3:
            ok[j] = False
            pu[j] = pv[j] = 0.0
            continue
        uu = intr.fx * poly[:, 0] / poly[:, 2] + intr.cx
        vv = intr.fy * poly[:, 1] / poly[:, 2] + intr.cy
        m = len(uu)
        pu[j, :m], pv[j, :m] = uu, vv
        pu[j, m:], pv[j, m:] = uu[-1], vv[-1]
    qu, qv = np.roll(pu, -1, axis=1), np.roll(pv, -1, axis=1)
    area = (pu * qv - qu * pv).sum(1)
    sgn = np.where(area < 0, -1.0, 1.0)[:, None]
    ex, ey = qu - pu, qv - pv
    a_ = -ey * sgn
    b_ = ex * sgn
    c_ = (ey * pu - ex * pv) * sgn
    pos, neg = a_ > 1e-12, a_ < -1e-12
    safe = np.where(pos | neg, a_, 1.0)
    bl = np.where(pos, -b_ / safe, 0.0)
    cl = np.where(pos, -c_ / safe - 1e-7, -1e9)
    bh = np.where(neg, -b_ / safe, 0.0)
    ch = np.where(neg, -c_ / safe + 1e-7, 1e9)
    r0 = np.maximum(np.ceil(pv.min(1) - 1e-9), 0)
    r1 = np.minimum(np.floor(pv.max(1) + 1e-9), h - 1)
    c0 = np.maximum(np.ceil(pu.min(1) - 1e-7), 0)
    c1 = np.minimum(np.floor(pu.max(1) + 1e-7), w - 1)
    n_ = nc[keep]
    d = (n_ * v[:, 0]).sum(1)
    ok &= (r1 >= r0) & (c1 >= c0) & (np.abs(area) > 1e-9) & (np.abs(d) > 1e-12)
    dd = np.where(ok, d, 1.0)
    plane = np.column_stack([n_[:, 0] / (intr.fx * dd), n_[:, 1] / (intr.fy * dd),
                             (n_[:, 2] - n_[:, 0] * intr.cx / intr.fx
                              - n_[:, 1] * intr.cy / intr.fy) / dd])
    box = np.column_stack([r0, r1, c0, c1]).astype(np.int64)
    return Setup(keep[ok], box[ok], bl[ok], cl[ok], bh[ok], ch[ok], plane[ok], near_invz[ok])


def all_rows(b: np.ndarray) -> np.ndarray:
    """b.all(1) for a (F, 8) bool array, read as one uint64 per row (all bytes 1) where the
    layout allows: numpy reduces a short last axis slowly."""
    if b.ndim == 2 and b.shape[1] == 8 and b.flags.c_contiguous and b.dtype == np.bool_:
        return b.view(np.uint64)[:, 0] == np.uint64(0x0101010101010101)
    return b.all(1)


def compact_edges(b: np.ndarray, c: np.ndarray, sentinel: float) -> tuple:
    """Drop the inert (0, sentinel) edge entries (padding, edges bounding the other side) that
    `setup_faces` leaves in its PAD columns: each face keeps its real entries first, refilled
    with the sentinel up to the largest count. max/min over a row's values is unchanged (the
    sentinel, when it could win, is still there, or loses to the clip in `span_table`)."""
    act = (b != 0.0) | (c != sentinel)
    cnt = act.sum(1)
    e = max(int(cnt.max()), 1)
    if e == b.shape[1]:
        return b, c
    order = np.argsort(~act, axis=1, kind="stable")[:, :e]
    b = np.take_along_axis(b, order, 1)
    c = np.take_along_axis(c, order, 1)
    pad = np.arange(e)[None, :] >= cnt[:, None]
    b[pad] = 0.0
    c[pad] = sentinel
    return b, c


def edge_fold(rows: np.ndarray, owner: np.ndarray, b: np.ndarray, c: np.ndarray, fold) -> np.ndarray:
    """fold over edges e of rows * b[owner, e] + c[owner, e]."""
    bt, ct = b.T.copy(), c.T.copy()
    out = rows * bt[0][owner] + ct[0][owner]
    for e in range(1, bt.shape[0]):
        fold(out, rows * bt[e][owner] + ct[e][owner], out=out)
    return out


BAND_ROWS = 16  # large faces are drawn as row bands hugging their spans, merged while it pays
BAND_MIN_AREA = 12000  # bbox pixels below which a face is drawn as one rectangle
BAND_COST_PX = 2500  # per-rectangle call overhead, in pixels' worth of per-pixel work


def bands(lo16: np.ndarray, span: np.ndarray, r0: int, c0: int, c1: int) -> list:
    """Rectangles (ra, rb, ca, cb), inclusive, covering every pixel of a face whose per-row
    spans (from `Renderer.span_table`) start at row r0 inside columns c0..c1. Small faces get
    their bbox; large ones row bands trimmed to the spans they hold (empty bands dropped),
    adjacent bands merged when one rectangle costs less than two."""
    n = lo16.shape[0]
    if n * (c1 - c0 + 1) < BAND_MIN_AREA or n < 2 * BAND_ROWS:
        return [(r0, r0 + n - 1, c0, c1)]
    lo = lo16[:, 0].astype(np.int32)
    sp = span[:, 0].astype(np.int32)
    empty = lo == 32767
    hi = np.where(empty, -1, lo + sp)
    lo = np.where(empty, 32767, lo)
    starts = np.arange(0, n, BAND_ROWS)
    blo = np.maximum(np.minimum.reduceat(lo, starts), c0).tolist()
    bhi = np.minimum(np.maximum.reduceat(hi, starts), c1).tolist()
    out: list = []
    cur = None
    for s, a, b in zip(starts.tolist(), blo, bhi, strict=True):
        e = min(s + BAND_ROWS, n) - 1
        if b < a:  # no pixel in these rows
            if cur is not None:
                out.append(cur)
                cur = None
            continue
        if cur is None:
            cur = [s, e, a, b]
            continue
        ma, mb = min(cur[2], a), max(cur[3], b)
        merged = (e - cur[0] + 1) * (mb - ma + 1)
        apart = (cur[1] - cur[0] + 1) * (cur[3] - cur[2] + 1) + (e - s + 1) * (b - a + 1)
        if merged <= apart + BAND_COST_PX:
            cur = [cur[0], e, ma, mb]
        else:
            out.append(cur)
            cur = [s, e, a, b]
    if cur is not None:
        out.append(cur)
    return [(r0 + s, r0 + e, a, b) for s, e, a, b in out]


def tile_min(zbuf: np.ndarray) -> np.ndarray:
    """Minimum of each TILE x TILE tile (edge tiles padded with 0), by strided np.minimum:
    a few dozen small calls beat one min over two non-contiguous axes several times."""
    h, w = zbuf.shape
    th, tw = (h + TILE - 1) // TILE, (w + TILE - 1) // TILE
    if h % TILE or w % TILE:
        pad = np.zeros((th * TILE, tw * TILE), np.float32)
        pad[:h, :w] = zbuf
        zbuf = pad
    m = zbuf[:, 0::TILE].copy()
    for i in range(1, TILE):
        np.minimum(m, zbuf[:, i::TILE], out=m)
    out = m[0::TILE].copy()
    for i in range(1, TILE):
        np.minimum(out, m[i::TILE], out=out)
    return out


def glass_present(gbuf: np.ndarray) -> bool:
    return bool(gbuf.max() >= 0)
