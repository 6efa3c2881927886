"""A per-polygon z-buffer renderer in numpy/OpenCV: RGB, depth, instance ids with exact edges.

Why not ray casting: trimesh without embree needs tens of seconds per 640x480 frame; a z-buffer
over a few hundred visible convex faces is a few milliseconds of numpy.

How one frame is drawn (`Renderer.render`):
1. All faces (padded (F, 8, 3) world vertices) go to the optical frame in one matrix product;
   back faces and faces entirely outside one frustum plane are culled, vectorised.
2. Each surviving face is clipped against the near plane, projected, and rasterised by pixel
   CENTRE sampling: pixel (col u, row v) belongs to the face iff the point (u, v) lies inside
   the projected polygon (per-row spans from the edge half-planes, so the rule is exact and
   adjacent faces leave no gaps). Its inverse depth at the pixel centre is affine in screen
   space, 1/z = a*u + b*v + c, from the face's plane, and the depth test runs on the face's
   bounding-box slice only. So every pixel's id is the surface its centre ray hits first, and
   (u, v, depth) back-projects through K^-1 onto that surface.
3. Glass faces are drawn in a second pass: they never write depth (a RealSense sees through
   glass) but own the front-most instance id and tint/reflect the RGB behind them.
4. Shading is deferred: per-face colours (material x lights, precomputed for static faces) are
   gathered by the face-index buffer, multiplied by textures (warped per face at reduced
   resolution), a vignette and per-frame exposure, plus sensor noise from precomputed banks.
5. Depth: 1/z -> millimetres, 0 outside 0.2-10 m; optional noise growing with z^2 and dropouts
   at depth edges and on glass.

Pixel convention: pixel (row v, col u) samples the ray through image point (u, v) with
intrinsics K, i.e. `inference.camera.backproject(intr, u, v, depth_m)` inverts it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from inference.camera import CameraMount, Intrinsics, Pose2D
from maps.sim.objects import Face, face_normal

MAX_VERTS = 8
NEAR = 0.05
DEPTH_MIN, DEPTH_MAX = 0.2, 10.0
TEX_SIZE = 64
ID_NONE = 0


@dataclass
class FaceArrays:
    """Faces as flat arrays; what the renderer consumes. `colour` is already lit (0-1)."""

    verts: np.ndarray  # (F, 8, 3) float64, padded by repeating the last vertex
    nverts: np.ndarray  # (F,) int
    normal: np.ndarray  # (F, 3)
    inst: np.ndarray  # (F,) int32 instance id
    colour: np.ndarray  # (F, 3) float32 lit colour
    texture: np.ndarray  # (F,) int
    tex_scale: np.ndarray  # (F,)
    glass: np.ndarray  # (F,) bool
    two_sided: np.ndarray  # (F,) bool
    tex_u: np.ndarray  # (F, 3) unit texture axis in the face plane (first edge)
    tex_v: np.ndarray  # (F, 3) normal x tex_u

    @property
    def n(self) -> int:
        return int(self.nverts.shape[0])

    @staticmethod
    def concat(parts: list[FaceArrays]) -> FaceArrays:
        parts = [p for p in parts if p.n]
        if len(parts) == 1:
            return parts[0]
        return FaceArrays(*(np.concatenate([getattr(p, f) for p in parts])
                            for f in FaceArrays.__dataclass_fields__))

    @staticmethod
    def empty() -> FaceArrays:
        return FaceArrays(np.zeros((0, MAX_VERTS, 3)), np.zeros(0, int), np.zeros((0, 3)),
                          np.zeros(0, np.int32), np.zeros((0, 3), np.float32), np.zeros(0, int),
                          np.zeros(0), np.zeros(0, bool), np.zeros(0, bool), np.zeros((0, 3)),
                          np.zeros((0, 3)))


@dataclass(frozen=True)
class Lights:
    """Ceiling lights (world xyz) and a soft directional fill; ambient keeps shadows readable."""

    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    ambient: float = 0.42
    direction: tuple[float, float, float] = (0.3, 0.2, 1.0)
    fill: float = 0.3
    point_gain: float = 0.55
    point_radius: float = 4.0


def compile_faces(faces: list[tuple[Face, int]], lights: Lights) -> FaceArrays:
    """Pack (face, instance id) pairs into arrays and light them (static light: done once)."""
    if not faces:
        return FaceArrays.empty()
    n = len(faces)
    verts = np.zeros((n, MAX_VERTS, 3))
    nv = np.zeros(n, int)
    normal = np.zeros((n, 3))
    for i, (f, _) in enumerate(faces):
        k = len(f.verts)
        if k > MAX_VERTS:
            raise ValueError(f"face with {k} vertices; the renderer takes at most {MAX_VERTS}")
        verts[i, :k] = f.verts
        verts[i, k:] = f.verts[-1]
        nv[i] = k
        normal[i] = face_normal(f.verts)
    colour = np.array([f.colour for f, _ in faces], np.float32)
    e1 = verts[:, 1] - verts[:, 0]
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True) + 1e-12
    arr = FaceArrays(verts, nv, normal, np.array([i for _, i in faces], np.int32), colour,
                     np.array([f.texture for f, _ in faces], int),
                     np.array([f.tex_scale for f, _ in faces], float),
                     np.array([f.glass for f, _ in faces], bool),
                     np.array([f.two_sided for f, _ in faces], bool), e1, np.cross(normal, e1))
    arr.colour = light_colours(arr, lights)
    return arr


def light_colours(arr: FaceArrays, lights: Lights) -> np.ndarray:
    """Lambert fill + nearest ceiling lights per face centre; two-sided faces take |n.l|."""
    d = np.asarray(lights.direction, float)
    d = d / np.linalg.norm(d)
    nl = arr.normal @ d
    nl = np.where(arr.two_sided, np.abs(nl), np.maximum(nl, 0.0))
    k = np.maximum(arr.nverts, 1)
    idx = np.arange(MAX_VERTS)[None, :] < arr.nverts[:, None]
    centre = (arr.verts * idx[..., None]).sum(1) / k[:, None]
    bright = lights.ambient + lights.fill * nl
    if len(lights.points):
        diff = lights.points[None, :, :] - centre[:, None, :]
        dist2 = (diff ** 2).sum(-1)
        dirs = diff / np.sqrt(dist2)[..., None]
        cos = np.einsum("fk,flk->fl", arr.normal, dirs)
        cos = np.where(arr.two_sided[:, None], np.abs(cos), np.maximum(cos, 0.0))
        fall = np.exp(-dist2 / lights.point_radius ** 2)
        bright = bright + lights.point_gain * ((0.35 + 0.65 * cos) * fall).sum(1).clip(0, 1.5)
    return (arr.colour * bright[:, None]).astype(np.float32)


# --- textures and noise ------------------------------------------------------------------------


def make_textures(seed: int = 0) -> np.ndarray:
    """(10, 64, 64) uint8 luminance tiles, 128 = unchanged; index = objects.TEX_*."""
    rng = np.random.default_rng(seed)
    s = TEX_SIZE
    yy, xx = np.mgrid[0:s, 0:s].astype(float)
    out = np.full((10, s, s), 128.0)

    def smooth(sigma: float) -> np.ndarray:
        n = rng.standard_normal((s, s))
        n = cv2.GaussianBlur(np.tile(n, (3, 3)), (0, 0), sigma)[s:2 * s, s:2 * s]
        return n / (n.std() + 1e-9)

    # 1 floor tiles: grout lines and a brightness per tile (2x2 tiles per texture)
    tiles = np.full((s, s), 128.0)
    h = s // 2
    for i in range(2):
        for j in range(2):
            tiles[i * h:(i + 1) * h, j * h:(j + 1) * h] += rng.uniform(-14, 14)
    tiles += 5 * smooth(1.5)
    tiles[(yy % h < 1.5) | (xx % h < 1.5)] = 80
    out[1] = tiles
    # 2 wood grain
    out[2] = 128 + 18 * np.sin(xx * 2 * np.pi / s * 6 + 3 * smooth(6.0)) + 6 * smooth(1.0)
    # 3 fabric weave
    out[3] = 128 + 10 * (((xx // 2) + (yy // 2)) % 2 - 0.5) + 8 * smooth(2.0)
    # 4 brushed metal: horizontal streaks
    streak = cv2.GaussianBlur(np.tile(rng.standard_normal((s, s)), (1, 3)), (0, 0), sigmaX=8,
                              sigmaY=0.5)[:, s:2 * s]
    out[4] = 128 + 14 * streak / (streak.std() + 1e-9)
    # 5 grooves (escalator steps, walkway belts)
    out[5] = 128 + 30 * np.where(xx % 8 < 3, -1.0, 0.4)
    # 6 speckle (terrazzo, carpet, leaves)
    out[6] = 128 + 16 * smooth(0.7) + 8 * smooth(4.0)
    # 7 cardboard: tape strip and fibres
    cb = 128 + 8 * smooth(3.0)
    cb[(yy > s * 0.45) & (yy < s * 0.55)] = 165
    out[7] = cb
    # 8 wall paint: low-frequency blotches
    out[8] = 128 + 7 * smooth(8.0) + 3 * smooth(1.0)
    # 9 checker (shirts)
    out[9] = 128 + 22 * (((xx // 16) + (yy // 16)) % 2 - 0.5)
    return np.clip(out, 0, 255).astype(np.uint8)


class NoiseBank:
    """Precomputed sensor noise so a frame pays a slice, not a random draw (deterministic)."""

    def __init__(self, h: int, w: int, seed: int = 0, n: int = 4) -> None:
        rng = np.random.default_rng(seed)
        self.n = n
        rgb = rng.normal(0.0, 4.0, (n, h, w, 3)).round()
        self.rgb_pos = np.clip(rgb, 0, 255).astype(np.uint8)
        self.rgb_neg = np.clip(-rgb, 0, 255).astype(np.uint8)
        self.depth = rng.standard_normal((n, h, w)).astype(np.float32)
        self.uniform = rng.random((n, h, w)).astype(np.float32)
        blob = rng.standard_normal((n, h // 8, w // 8)).astype(np.float32)
        self.blobs = np.stack([cv2.resize(cv2.GaussianBlur(b, (0, 0), 1.2), (w, h))
                               for b in blob])
        self._thr: dict = {}

    def _cached(self, key, make):
        if key not in self._thr:
            self._thr[key] = make()
        return self._thr[key]

    def edge_drop(self, j: int, p: float) -> np.ndarray:
        """uint8 mask (255 = drop) of pixels that lose their return when on a depth edge."""
        return self._cached(("edge", j, p), lambda: np.where(
            self.uniform[(j + 1) % self.n] < p, 255, 0).astype(np.uint8))

    def glass_drop(self, j: int, fraction: float) -> np.ndarray:
        return self._cached(("glass", j, fraction), lambda: np.where(
            self.blobs[j] > self.blob_thr(j, fraction), 255, 0).astype(np.uint8))

    def depth_scaled(self, j: int, k: float) -> np.ndarray:
        return self._cached(("depth", j, k), lambda: (self.depth[j] * k).astype(np.float32))

    def blob_thr(self, j: int, fraction: float) -> float:
        """Threshold above which `fraction` of blob bank j lies (glass dropout patches)."""
        key = (j, fraction)
        if key not in self._thr:
            self._thr[key] = float(np.quantile(self.blobs[j], 1 - fraction))
        return self._thr[key]


def vignette(h: int, w: int, strength: float = 0.25) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
    v = 1.0 - strength * r2 / 2.0
    return (v * 255).clip(0, 255).astype(np.uint8)


def reflections(h: int, w: int) -> np.ndarray:
    """Diagonal specular streaks added on glass (offset per pane so panes differ)."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    s = 0.5 + 0.5 * np.sin(yy * 0.021 + xx * 0.037) * np.sin(yy * 0.005 - xx * 0.009 + 1.0)
    v = (40.0 * s ** 6).astype(np.uint8)
    return np.repeat(v[..., None], 3, axis=2)


# --- frame ------------------------------------------------------------------------------------


@dataclass
class RenderOptions:
    """What to add beyond exact geometry. Tests turn noise off to check the geometry exactly."""

    textures: bool = True
    texture_downscale: int = 3  # textures are warped at 1/k resolution then upsampled
    rgb_noise: bool = True
    depth_noise: bool = True
    depth_noise_k: float = 0.0025  # sigma = k * z^2 metres (~1 cm at 2 m)
    edge_dropout: float = 0.5  # probability a depth-edge pixel reads 0
    glass_dropout: float = 0.25  # fraction of glass pixels with no return
    exposure_jitter: float = 0.15
    max_textured: int = 16  # the largest textured faces in view get textures, the rest flat


@dataclass
class RawFrame:
    """One rendered view.

    - rgb: uint8 (H, W, 3), RGB order.
    - depth: uint16 mm (0 = no return, outside 0.2-10 m), noisy if enabled; inv_depth: exact
      float32 1/z of the opaque surface hit (0 = none); `depth_m` converts it to metres.
    - instances: int32 front-most instance id INCLUDING glass panes (what a labeller sees).
    - surface_ids: int32 id of the opaque surface the depth camera measured (through glass).
    - face_index: int32 index into the frame's face arrays of the opaque surface (-1 = none).
    - glass_index: int32 index of the front-most glass face in front of it (-1 = none).
    """

    rgb: np.ndarray
    depth: np.ndarray
    inv_depth: np.ndarray
    instances: np.ndarray
    surface_ids: np.ndarray
    face_index: np.ndarray
    glass_index: np.ndarray
    pose: Pose2D
    mount: CameraMount
    intrinsics: Intrinsics
    faces: FaceArrays
    drawn: np.ndarray  # indices of faces that survived culling (opaque then glass)
    drawn_boxes: dict  # face index -> (r0, r1, c0, c1) inclusive screen bbox of its spans

    @property
    def depth_m(self) -> np.ndarray:
        """Exact float32 metres of the opaque surface hit (0 = none), no noise, no range cut."""
        out = np.zeros_like(self.inv_depth)
        np.divide(1.0, self.inv_depth, out=out, where=self.inv_depth > 0)
        return out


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


class Renderer:
    """Draws a world's faces for any camera pose. Textures/noise banks are built once."""

    def __init__(self, static: FaceArrays, intr: Intrinsics | None = None, *,
                 options: RenderOptions | None = None, seed: int = 0) -> None:
        self.static = static
        self.intr = intr or Intrinsics.d435i()
        self.options = options or RenderOptions()
        h, w = self.intr.height, self.intr.width
        self.textures = make_textures(seed)
        self._noise: NoiseBank | None = None
        self.vignette = vignette(h, w)
        self.reflection = reflections(h + 200, w + 200)
        self.seed = seed
        self._rows = np.arange(h, dtype=np.float64)[:, None]
        self._rows32 = self._rows.astype(np.float32)
        self._cols = np.arange(w, dtype=np.float64)
        self._cols32 = self._cols.astype(np.float32)
        self._cols16 = self._cols.astype(np.int16)

    @property
    def noise(self) -> NoiseBank:
        """Built on first use: exact (noise-free) renderers never pay for it."""
        if self._noise is None:
            self._noise = NoiseBank(self.intr.height, self.intr.width, self.seed)
        return self._noise

    # -- geometry pass -------------------------------------------------------------------------

    def cull(self, faces: FaceArrays, r: np.ndarray, t: np.ndarray):
        """Faces that may cover a pixel: front-facing (or two-sided), not wholly outside one
        frustum plane. Returns (kept indices, optical-frame vertices, optical normals)."""
        # one 2-D product over all F*8 vertices (same values as the stacked (F, 8, 3) @ (3, 3),
        # which pays numpy's per-face batch loop)
        vc = (faces.verts.reshape(-1, 3) @ r.T).reshape(faces.verts.shape) + t  # (F, 8, 3)
        nc = faces.normal @ r.T
        front = faces.two_sided | (np.einsum("fk,fk->f", nc, vc[:, 0]) < 0)
        intr = self.intr
        x, y, z = vc[..., 0], vc[..., 1], vc[..., 2]
        h, w = intr.height, intr.width
        out = (all_rows(z < NEAR)
               | all_rows((intr.fx * x + (intr.cx + 0.5) * z) < 0)
               | all_rows((intr.fx * x + (intr.cx - w + 0.5) * z) > 0)
               | all_rows((intr.fy * y + (intr.cy + 0.5) * z) < 0)
               | all_rows((intr.fy * y + (intr.cy - h + 0.5) * z) > 0))
        keep = np.nonzero(front & ~out)[0]
        return keep, vc, nc

    @staticmethod
    def span_table(st: Setup, sel: np.ndarray) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Per-row [lo, hi] column bounds (int16, inclusive) of the faces `sel`, computed for
        all of them in one vectorised pass (numpy's per-call cost, not pixels, dominates small
        faces); returns {set-up index: (lo (n, 1), hi (n, 1))}."""
        if not len(sel):
            return {}
        box = st.box[sel]
        heights = box[:, 1] - box[:, 0] + 1
        starts = np.concatenate([[0], np.cumsum(heights)[:-1]])
        owner = np.repeat(np.arange(len(sel)), heights)
        rows = (box[owner, 0] + np.arange(int(heights.sum())) - starts[owner]).astype(float)
        bl, cl = compact_edges(st.bl[sel], st.cl[sel], -1e9)
        bh, ch = compact_edges(st.bh[sel], st.ch[sel], 1e9)
        # per edge column, folded with maximum/minimum: the same values as one (n, E) array
        # reduced along its short axis, which numpy does slowly row by row
        lo = edge_fold(rows, owner, bl, cl, np.maximum)
        hi = edge_fold(rows, owner, bh, ch, np.minimum)
        lo = np.ceil(lo).clip(-1, 32000)
        hi = np.floor(hi).clip(-1, 32000)
        empty = hi < lo
        # coverage is (col - lo) <= (hi - lo) compared as uint16: one subtraction and one
        # comparison per pixel; an empty row gets lo = 32767 (col - lo wraps to >= 32769)
        lo = np.where(empty, 32767, lo).astype(np.int16)[:, None]
        span = np.where(empty, 0, hi - lo[:, 0]).astype(np.uint16)[:, None]
        out = {}
        for i, j in enumerate(sel.tolist()):
            a, b = int(starts[i]), int(starts[i] + heights[i])
            out[j] = (lo[a:b], span[a:b])
        return out

    def _cover(self, st: Setup, j: int, table: dict | None = None):
        """Coverage mask of set-up face j over its bbox, and the bbox."""
        r0, r1, c0, c1 = st.box[j].tolist()
        if table is None:
            table = self.span_table(st, np.array([j]))
        lo16, span = table[j]
        m = np.subtract(self._cols16[c0:c1 + 1], lo16).view(np.uint16) <= span
        return m, r0, r1, c0, c1

    def _invz(self, st: Setup, j: int, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
        a, b, c = st.plane[j].tolist()
        return self._cols32[c0:c1 + 1] * np.float32(a) + (self._rows32[r0:r1 + 1] * np.float32(b)
                                                          + np.float32(c))

    def rasterise(self, faces: FaceArrays, pose: Pose2D, mount: CameraMount):
        """Geometry only: inverse-depth buffer, opaque/glass face-index buffers, instance ids."""
        h, w = self.intr.height, self.intr.width
        r, t = camera_transform(pose, mount)
        keep, vc, nc = self.cull(faces, r, t)
        st = setup_faces(faces, keep, vc, nc, self.intr)
        zbuf = np.zeros((h, w), np.float32)
        fbuf = np.full((h, w), -1, np.int32)
        gz = np.zeros((h, w), np.float32)
        gbuf = np.full((h, w), -1, np.int32)
        boxes: dict[int, tuple[int, int, int, int]] = {}
        glass_draws = []
        inst = faces.inst[st.idx]
        glass = faces.glass[st.idx]
        structure = np.nonzero(~glass & (inst <= STRUCTURE_MAX_ID))[0]

        cols16, cols32, rows32 = self._cols16, self._cols32, self._rows32
        box_l, idx_l = st.box.tolist(), st.idx.tolist()
        plane32 = st.plane.astype(np.float32)  # the float32 coefficients _invz uses

        def draw(j: int, table: dict) -> None:
            r0, r1, c0, c1 = box_l[j]
            k = idx_l[j]
            boxes[k] = (r0, r1, c0, c1)
            lo16, span = table[j]
            a, b, c = plane32[j]
            for ra, rb, ca, cb in bands(lo16, span, r0, c0, c1):
                # every pixel outside the band rectangles is outside the face (per-row spans),
                # so drawing the rectangles alone changes no pixel; values are elementwise
                sl = slice(ra - r0, rb - r0 + 1)
                m = np.subtract(cols16[ca:cb + 1], lo16[sl]).view(np.uint16) <= span[sl]
                iz = cols32[ca:cb + 1] * a + (rows32[ra:rb + 1] * b + c)
                zs = zbuf[ra:rb + 1, ca:cb + 1]
                # OpenCV writes these views in place (same size and type); its masked
                # compare/copy beat numpy's where= loops
                upd = cv2.compare(iz, zs, cv2.CMP_GT)
                cv2.bitwise_and(upd, m.view(np.uint8), dst=upd)
                cv2.copyTo(iz, upd, zs)
                np.copyto(fbuf[ra:rb + 1, ca:cb + 1], k, where=upd.view(bool))

        table = self.span_table(st, structure)
        for j in structure:
            draw(int(j), table)
        # occlusion culling per object: skip objects wholly behind what is already drawn
        rest = np.nonzero(~glass & (inst > STRUCTURE_MAX_ID))[0]
        if len(rest):
            tmin = tile_min(zbuf)
            order = np.argsort(inst[rest], kind="stable")
            rest = rest[order]
            ids = inst[rest]
            starts = np.concatenate([[0], np.nonzero(np.diff(ids))[0] + 1])
            bx = st.box[rest]
            r0s = np.minimum.reduceat(bx[:, 0], starts) // TILE
            r1s = np.maximum.reduceat(bx[:, 1], starts) // TILE
            c0s = np.minimum.reduceat(bx[:, 2], starts) // TILE
            c1s = np.maximum.reduceat(bx[:, 3], starts) // TILE
            nz = np.maximum.reduceat(st.near_invz[rest], starts)
            ends = np.append(starts[1:], len(rest))
            live = [rest[starts[g]:ends[g]] for g in range(len(starts))
                    if nz[g] >= tmin[r0s[g]:r1s[g] + 1, c0s[g]:c1s[g] + 1].min()]
            if live:
                live = np.concatenate(live)
                # then per face: steps hidden behind their own balustrade, far sides, ...
                fb = st.box[live] // TILE
                fz = st.near_invz[live]
                live = live[[bool(fz[i] >= tmin[b[0]:b[1] + 1, b[2]:b[3] + 1].min())
                             for i, b in enumerate(fb.tolist())]]
                table = self.span_table(st, live)
                for j in live:
                    draw(int(j), table)
        gsel = np.nonzero(glass)[0]
        table = self.span_table(st, gsel)
        for j in gsel:
            m, r0, r1, c0, c1 = self._cover(st, int(j), table)
            iz = self._invz(st, int(j), r0, r1, c0, c1)
            front = m & (iz > zbuf[r0:r1 + 1, c0:c1 + 1])
            if not front.any():
                continue
            k = int(st.idx[j])
            boxes[k] = (r0, r1, c0, c1)
            gs = gz[r0:r1 + 1, c0:c1 + 1]
            upd = front & (iz > gs)
            cv2.copyTo(iz, upd.view(np.uint8), gs)  # in place into the gz view
            np.copyto(gbuf[r0:r1 + 1, c0:c1 + 1], k, where=upd)
            glass_draws.append((k, r0, r1, c0, c1, front))
        # one gather beats a per-face id write over every face's bbox
        # (mode="wrap": -1 still takes the last entry, minus the bounds check's cost)
        ibuf = np.take(np.append(faces.inst, np.int32(ID_NONE)), fbuf, mode="wrap")
        return zbuf, fbuf, ibuf, gbuf, boxes, glass_draws, (r, t), st

    def coverage(self, faces: FaceArrays, face_idx: np.ndarray, pose: Pose2D,
                 mount: CameraMount) -> tuple[int, tuple[int, int, int, int] | None]:
        """Pixels covered by these faces drawn alone (their union) and its bbox: the area an
        object would have with nothing in front of it (occlusion fraction denominator)."""
        r, t = camera_transform(pose, mount)
        sub = FaceArrays(*(getattr(faces, f)[face_idx] for f in FaceArrays.__dataclass_fields__))
        keep, vc, nc = self.cull(sub, r, t)
        if not len(keep):
            return 0, None
        st = setup_faces(sub, keep, vc, nc, self.intr)
        if not len(st.idx):
            return 0, None
        r0, c0 = int(st.box[:, 0].min()), int(st.box[:, 2].min())
        r1, c1 = int(st.box[:, 1].max()), int(st.box[:, 3].max())
        acc = np.zeros((r1 - r0 + 1, c1 - c0 + 1), bool)
        table = self.span_table(st, np.arange(len(st.idx)))
        for j in range(len(st.idx)):
            m, a0, a1, b0, b1 = self._cover(st, j, table)
            acc[a0 - r0:a1 - r0 + 1, b0 - c0:b1 - c0 + 1] |= m
        n = int(acc.sum())
        if n == 0:
            return 0, None
        rr = np.nonzero(acc.any(1))[0]
        cc = np.nonzero(acc.any(0))[0]
        return n, (r0 + int(rr[0]), r0 + int(rr[-1]), c0 + int(cc[0]), c0 + int(cc[-1]))

    # -- shading ------------------------------------------------------------------------------

    def _texture(self, faces: FaceArrays, fbuf: np.ndarray, boxes: dict, rt) -> np.ndarray:
        """Luminance (H, W) uint8, 128 = 1.0: each textured face's tile warped at 1/k res."""
        h, w = fbuf.shape
        k = max(1, self.options.texture_downscale)
        hl, wl = (h + k - 1) // k, (w + k - 1) // k
        fl = fbuf[::k, ::k]
        out = np.full((hl, wl), 128, np.uint8)
        r, t = rt
        i = self.intr
        kmat = np.array([[i.fx / k, 0, i.cx / k], [0, i.fy / k, i.cy / k], [0, 0, 1.0]])
        cand = [(f, b) for f, b in boxes.items() if faces.texture[f] and not faces.glass[f]]
        cand.sort(key=lambda fb: -(fb[1][1] - fb[1][0] + 1) * (fb[1][3] - fb[1][2] + 1))
        for f, (r0, r1, c0, c1) in cand[:self.options.max_textured]:
            lr0, lr1, lc0, lc1 = -(-r0 // k), r1 // k, -(-c0 // k), c1 // k
            if lr1 < lr0 or lc1 < lc0:
                continue
            m = fl[lr0:lr1 + 1, lc0:lc1 + 1] == f
            sc = faces.tex_scale[f] / TEX_SIZE
            hmat = kmat @ np.column_stack([r @ (faces.tex_u[f] * sc), r @ (faces.tex_v[f] * sc),
                                           r @ faces.verts[f, 0] + t])
            hmat = np.array([[1, 0, -lc0], [0, 1, -lr0], [0, 0, 1.0]]) @ hmat
            warped = cv2.warpPerspective(self.textures[faces.texture[f]], hmat,
                                         (lc1 - lc0 + 1, lr1 - lr0 + 1), flags=cv2.INTER_NEAREST,
                                         borderMode=cv2.BORDER_WRAP)
            np.copyto(out[lr0:lr1 + 1, lc0:lc1 + 1], warped, where=m)
        out = cv2.multiply(out, self._vignette_lo(k, out.shape), scale=1.0 / 255.0)
        if k > 1:
            out = cv2.resize(out, (w, h), interpolation=cv2.INTER_LINEAR)
        return out

    def _vignette_lo(self, k: int, shape: tuple[int, int]) -> np.ndarray:
        key = (k, shape)
        if getattr(self, "_vig_key", None) != key:
            self._vig_key = key
            self._vig_lo = cv2.resize(self.vignette, (shape[1], shape[0]),
                                      interpolation=cv2.INTER_AREA)
        return self._vig_lo

    def shade(self, faces: FaceArrays, fbuf: np.ndarray, boxes: dict, glass_draws: list, rt,
              rng: np.random.Generator, frame_key: int) -> np.ndarray:
        opt = self.options
        gain = 1.0 + opt.exposure_jitter * rng.uniform(-1, 1)
        wb = 1.0 + 0.06 * rng.uniform(-1, 1, 3)
        lut = np.zeros((faces.n + 1, 4), np.uint8)
        lut[:faces.n, :3] = np.clip(faces.colour * (gain * wb * 255.0), 0, 255).astype(np.uint8)
        lut[faces.n, :3] = (20, 20, 24)
        packed = lut.view(np.uint32).ravel()
        rgba = np.take(packed, fbuf, mode="wrap").view(np.uint8).reshape(fbuf.shape + (4,))
        rgb = cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB)  # -1 (no surface) took the last row
        if opt.textures:
            tex = self._texture(faces, fbuf, boxes, rt)  # vignette included
            rgb = cv2.multiply(rgb, cv2.cvtColor(tex, cv2.COLOR_GRAY2RGB), scale=1.0 / 128.0)
        else:
            rgb = cv2.multiply(rgb, cv2.merge([self.vignette] * 3), scale=1.0 / 255.0)
        for k, r0, r1, c0, c1, front in glass_draws:
            tint = np.clip(faces.colour[k] * gain * 255.0, 0, 255)
            sl = rgb[r0:r1 + 1, c0:c1 + 1]
            a = 0.28 + 0.04 * (k % 5)
            mixed = cv2.addWeighted(sl, 1.0 - a, sl, 0.0, 0.0)
            mixed = cv2.add(mixed, (float(tint[0] * a), float(tint[1] * a), float(tint[2] * a),
                                    0.0))
            ro, co = (k * 37) % 200, (k * 53) % 200
            mixed = cv2.add(mixed, self.reflection[ro + r0:ro + r1 + 1, co + c0:co + c1 + 1])
            cv2.copyTo(mixed, front.view(np.uint8), sl)  # in place into the rgb view
        if opt.rgb_noise:
            j = frame_key % self.noise.n
            rgb = cv2.add(rgb, self.noise.rgb_pos[j])
            rgb = cv2.subtract(rgb, self.noise.rgb_neg[j])
        return rgb

    def depth_image(self, zbuf: np.ndarray, gbuf: np.ndarray, frame_key: int) -> np.ndarray:
        """uint16 mm from the inverse-depth buffer, with the noise model when enabled:
        z += k z^2 N(0, 1) (precomputed normals), dropouts on depth edges (relative jump
        > 4 % to a horizontal neighbour, with probability `edge_dropout`) and in blotches on
        glass (`glass_dropout` of glass pixels), range 0.2-10 m else 0."""
        opt = self.options
        mm = cv2.divide(1000.0, zbuf)  # 0 where zbuf == 0 (no surface)
        valid = cv2.inRange(mm, DEPTH_MIN * 1000.0, DEPTH_MAX * 1000.0)
        if opt.depth_noise:
            nb = self.noise
            j = frame_key % nb.n
            grad = cv2.morphologyEx(mm, cv2.MORPH_GRADIENT, np.ones((1, 3), np.uint8))
            edge = cv2.compare(grad, cv2.multiply(mm, 0.04), cv2.CMP_GT)
            valid = cv2.subtract(valid, cv2.bitwise_and(edge, nb.edge_drop(j, opt.edge_dropout)))
            if opt.glass_dropout > 0 and glass_present(gbuf):
                g = cv2.compare(gbuf, -1, cv2.CMP_GT)
                valid = cv2.subtract(valid, cv2.bitwise_and(g, nb.glass_drop(j, opt.glass_dropout)))
            noise = cv2.multiply(mm, nb.depth_scaled(j, opt.depth_noise_k / 1000.0))
            cv2.accumulateProduct(noise, mm, mm)  # mm += k/1000 * mm^2 * N
        depth = cv2.min(cv2.add(mm, 0.5), 65535.0).astype(np.uint16)
        return cv2.bitwise_and(depth, depth, mask=valid)

    def render(self, pose: Pose2D, mount: CameraMount, *, dynamic: FaceArrays | None = None,
               frame_key: int = 0) -> RawFrame:
        """Draw the static faces plus `dynamic` ones (people) from `pose`; deterministic in
        (renderer seed, frame_key)."""
        faces = self.static if dynamic is None or dynamic.n == 0 else \
            FaceArrays.concat([self.static, dynamic])
        zbuf, fbuf, ibuf, gbuf, boxes, glass_draws, rt, _ = self.rasterise(faces, pose, mount)
        rng = np.random.default_rng([self.seed, frame_key])
        rgb = self.shade(faces, fbuf, boxes, glass_draws, rt, rng, frame_key)
        depth = self.depth_image(zbuf, gbuf, frame_key)
        instances = ibuf
        if glass_draws:
            instances = ibuf.copy()
            g = gbuf >= 0
            instances[g] = faces.inst[gbuf[g]]
        return RawFrame(rgb, depth, zbuf, instances, ibuf, fbuf, gbuf, pose, mount,
                        self.intr, faces, np.array(sorted(boxes), int), boxes)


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
