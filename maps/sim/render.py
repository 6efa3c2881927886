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
                          np.zeros(0), np.zeros(0, bool), np.zeros(0, bool))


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
    arr = FaceArrays(verts, nv, normal, np.array([i for _, i in faces], np.int32), colour,
                     np.array([f.texture for f, _ in faces], int),
                     np.array([f.tex_scale for f, _ in faces], float),
                     np.array([f.glass for f, _ in faces], bool),
                     np.array([f.two_sided for f, _ in faces], bool))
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


def vignette(h: int, w: int, strength: float = 0.25) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
    v = 1.0 - strength * r2 / 2.0
    return np.repeat((v * 255).clip(0, 255).astype(np.uint8)[..., None], 3, axis=2)


# --- frame ------------------------------------------------------------------------------------


@dataclass
class RenderOptions:
    """What to add beyond exact geometry. Tests turn noise off to check the geometry exactly."""

    textures: bool = True
    texture_downscale: int = 2  # textures are warped at 1/k resolution then upsampled
    rgb_noise: bool = True
    depth_noise: bool = True
    depth_noise_k: float = 0.0025  # sigma = k * z^2 metres (~1 cm at 2 m)
    edge_dropout: float = 0.5  # probability a depth-edge pixel reads 0
    glass_dropout: float = 0.25  # fraction of glass pixels with no return
    exposure_jitter: float = 0.15


@dataclass
class RawFrame:
    """One rendered view.

    - rgb: uint8 (H, W, 3), RGB order.
    - depth: uint16 mm (0 = no return), noisy if enabled; depth_m: exact float32 metres of the
      opaque surface hit (0 = none), what `depth` would read without noise and range limits.
    - instances: int32 front-most instance id INCLUDING glass panes (what a labeller sees).
    - surface_ids: int32 id of the opaque surface the depth camera measured (through glass).
    - face_index: int32 index into the frame's face arrays of the opaque surface (-1 = none).
    - glass_index: int32 index of the front-most glass face in front of it (-1 = none).
    """

    rgb: np.ndarray
    depth: np.ndarray
    depth_m: np.ndarray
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


def spans(pu: np.ndarray, pv: np.ndarray, h: int, w: int):
    """Pixel-centre coverage of a convex screen polygon as per-row [lo, hi] column spans.

    Returns (r0, lo, hi) with rows r0.. r0+len(lo)-1, or None when no pixel centre is inside.
    Both bounds are inclusive; a centre exactly on an edge counts as inside (shared edges are
    covered by both faces, never by neither)."""
    vmin, vmax = pv.min(), pv.max()
    r0 = max(int(np.ceil(vmin - 1e-9)), 0)
    r1 = min(int(np.floor(vmax + 1e-9)), h - 1)
    if r1 < r0 or pu.max() < -0.5 or pu.min() > w - 0.5:
        return None
    qu, qv = np.roll(pu, -1), np.roll(pv, -1)
    area = float(np.sum(pu * qv - qu * pv))
    if abs(area) < 1e-9:
        return None
    if area < 0:
        pu, pv, qu, qv = qu, qv, pu, pv
    ex, ey = qu - pu, qv - pv
    a = -ey
    b = ex
    c = ey * pu - ex * pv
    rows = np.arange(r0, r1 + 1, dtype=float)
    pos, neg = a > 1e-12, a < -1e-12
    lo = np.zeros(len(rows))
    hi = np.full(len(rows), w - 1.0)
    if pos.any():
        bound = -(np.outer(rows, b[pos]) + c[pos]) / a[pos]
        lo = np.maximum(np.ceil(bound.max(axis=1) - 1e-7), 0.0)
    if neg.any():
        bound = -(np.outer(rows, b[neg]) + c[neg]) / a[neg]
        hi = np.minimum(np.floor(bound.min(axis=1) + 1e-7), w - 1.0)
    ok = lo <= hi
    if not ok.any():
        return None
    first = int(np.argmax(ok))
    last = len(ok) - int(np.argmax(ok[::-1]))
    lo, hi = lo[first:last], hi[first:last]
    empty = lo > hi
    if empty.any():  # a row inside the vertical range with no centre: keep it empty
        lo = lo.copy()
        lo[empty] = w
        hi = hi.copy()
        hi[empty] = -1
    return r0 + first, lo.astype(np.int32), hi.astype(np.int32)


def span_mask(lo: np.ndarray, hi: np.ndarray, c0: int, c1: int) -> np.ndarray:
    cols = np.arange(c0, c1 + 1, dtype=np.int32)[None, :]
    return (cols >= lo[:, None]) & (cols <= hi[:, None])


class Renderer:
    """Draws a world's faces for any camera pose. Textures/noise banks are built once."""

    def __init__(self, static: FaceArrays, intr: Intrinsics | None = None, *,
                 options: RenderOptions | None = None, lights: Lights | None = None,
                 seed: int = 0) -> None:
        self.static = static
        self.intr = intr or Intrinsics.d435i()
        self.options = options or RenderOptions()
        self.lights = lights or Lights()
        h, w = self.intr.height, self.intr.width
        self.textures = make_textures(seed)
        self.noise = NoiseBank(h, w, seed)
        self.vignette = vignette(h, w)
        self.seed = seed

    # -- geometry pass -------------------------------------------------------------------------

    def _cull(self, faces: FaceArrays, r: np.ndarray, t: np.ndarray):
        vc = faces.verts @ r.T + t  # (F, 8, 3)
        nc = faces.normal @ r.T
        front = faces.two_sided | (np.einsum("fk,fk->f", nc, vc[:, 0]) < 0)
        intr = self.intr
        x, y, z = vc[..., 0], vc[..., 1], vc[..., 2]
        h, w = intr.height, intr.width
        out = ((z < NEAR).all(1)
               | ((intr.fx * x + (intr.cx + 0.5) * z) < 0).all(1)
               | ((intr.fx * x + (intr.cx - w + 0.5) * z) > 0).all(1)
               | ((intr.fy * y + (intr.cy + 0.5) * z) < 0).all(1)
               | ((intr.fy * y + (intr.cy - h + 0.5) * z) > 0).all(1))
        keep = np.nonzero(front & ~out)[0]
        return keep, vc, nc

    def _plane(self, n: np.ndarray, p0: np.ndarray) -> tuple[float, float, float] | None:
        d = float(n @ p0)
        if abs(d) < 1e-9:
            return None
        i = self.intr
        return (n[0] / (i.fx * d), n[1] / (i.fy * d),
                (n[2] - n[0] * i.cx / i.fx - n[1] * i.cy / i.fy) / d)

    def _raster_face(self, k: int, faces: FaceArrays, vc: np.ndarray, nc: np.ndarray):
        """Spans and inverse-depth plane of face k, or None if it covers no pixel centre."""
        i = self.intr
        poly = vc[k, :faces.nverts[k]]
        if (poly[:, 2] < NEAR).any():
            poly = clip_near(poly)
            if len(poly) < 3:
                return None
        pu = i.fx * poly[:, 0] / poly[:, 2] + i.cx
        pv = i.fy * poly[:, 1] / poly[:, 2] + i.cy
        sp = spans(pu, pv, i.height, i.width)
        if sp is None:
            return None
        plane = self._plane(nc[k], vc[k, 0])
        if plane is None:
            return None
        r0, lo, hi = sp
        c0, c1 = int(lo.min()), int(hi.max())
        if c1 < c0:
            return None
        return r0, lo, hi, c0, c1, plane

    def rasterise(self, faces: FaceArrays, pose: Pose2D, mount: CameraMount):
        """Geometry only: inverse-depth buffer, opaque/glass face-index buffers, drawn faces."""
        h, w = self.intr.height, self.intr.width
        r, t = camera_transform(pose, mount)
        keep, vc, nc = self._cull(faces, r, t)
        zbuf = np.zeros((h, w), np.float32)
        fbuf = np.full((h, w), -1, np.int32)
        gz = np.zeros((h, w), np.float32)
        gbuf = np.full((h, w), -1, np.int32)
        boxes: dict[int, tuple[int, int, int, int]] = {}
        glass_draws = []
        colsf = np.arange(w, dtype=np.float32)
        opaque = keep[~faces.glass[keep]]
        glass = keep[faces.glass[keep]]
        for k in opaque:
            ras = self._raster_face(int(k), faces, vc, nc)
            if ras is None:
                continue
            r0, lo, hi, c0, c1, (a, b, c) = ras
            r1 = r0 + len(lo) - 1
            boxes[int(k)] = (r0, r1, c0, c1)
            m = span_mask(lo, hi, c0, c1)
            rows = np.arange(r0, r1 + 1, dtype=np.float32)
            iz = (a * colsf[c0:c1 + 1])[None, :] + (b * rows + c)[:, None]
            zs = zbuf[r0:r1 + 1, c0:c1 + 1]
            upd = m & (iz > zs)
            np.copyto(zs, iz, where=upd)
            np.copyto(fbuf[r0:r1 + 1, c0:c1 + 1], k, where=upd)
        for k in glass:
            ras = self._raster_face(int(k), faces, vc, nc)
            if ras is None:
                continue
            r0, lo, hi, c0, c1, (a, b, c) = ras
            r1 = r0 + len(lo) - 1
            boxes[int(k)] = (r0, r1, c0, c1)
            m = span_mask(lo, hi, c0, c1)
            rows = np.arange(r0, r1 + 1, dtype=np.float32)
            iz = (a * colsf[c0:c1 + 1])[None, :] + (b * rows + c)[:, None]
            front = m & (iz > zbuf[r0:r1 + 1, c0:c1 + 1])
            if not front.any():
                continue
            gs = gz[r0:r1 + 1, c0:c1 + 1]
            upd = front & (iz > gs)
            np.copyto(gs, iz, where=upd)
            np.copyto(gbuf[r0:r1 + 1, c0:c1 + 1], k, where=upd)
            glass_draws.append((int(k), r0, r1, c0, c1, front))
        return zbuf, fbuf, gbuf, boxes, glass_draws, (r, t)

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
        for f, (r0, r1, c0, c1) in boxes.items():
            tex = faces.texture[f]
            if tex == 0 or faces.glass[f]:
                continue
            lr0, lr1, lc0, lc1 = -(-r0 // k), r1 // k, -(-c0 // k), c1 // k
            if lr1 < lr0 or lc1 < lc0:
                continue
            sub = fl[lr0:lr1 + 1, lc0:lc1 + 1]
            m = sub == f
            if not m.any():
                continue
            v = faces.verts[f]
            o = v[0]
            e1 = v[1] - v[0]
            e1 /= np.linalg.norm(e1) + 1e-12
            e2 = np.cross(faces.normal[f], e1)
            sc = faces.tex_scale[f] / TEX_SIZE
            hmat = kmat @ np.column_stack([r @ (e1 * sc), r @ (e2 * sc), r @ o + t])
            hmat = np.array([[1, 0, -lc0], [0, 1, -lr0], [0, 0, 1.0]]) @ hmat
            warped = cv2.warpPerspective(self.textures[tex], hmat, (lc1 - lc0 + 1, lr1 - lr0 + 1),
                                         flags=cv2.INTER_NEAREST,
                                         borderMode=cv2.BORDER_WRAP)
            np.copyto(out[lr0:lr1 + 1, lc0:lc1 + 1], warped, where=m)
        if k > 1:
            out = cv2.resize(out, (w, h), interpolation=cv2.INTER_LINEAR)
        return out

    def shade(self, faces: FaceArrays, fbuf: np.ndarray, boxes: dict, glass_draws: list, rt,
              rng: np.random.Generator, frame_key: int) -> np.ndarray:
        opt = self.options
        gain = 1.0 + opt.exposure_jitter * rng.uniform(-1, 1)
        wb = 1.0 + 0.06 * rng.uniform(-1, 1, 3)
        lut = np.zeros((faces.n + 1, 3), np.uint8)
        lut[:faces.n] = np.clip(faces.colour * (gain * wb * 255.0), 0, 255).astype(np.uint8)
        lut[faces.n] = (20, 20, 24)
        rgb = np.take(lut, fbuf, axis=0)  # -1 (no surface) takes the last row
        if opt.textures:
            tex = self._texture(faces, fbuf, boxes, rt)
            rgb = cv2.multiply(rgb, cv2.merge([tex, tex, tex]), scale=1.0 / 128.0)
        rgb = cv2.multiply(rgb, self.vignette, scale=1.0 / 255.0)
        for k, r0, r1, c0, c1, front in glass_draws:
            tint = np.clip(faces.colour[k] * gain * 255.0, 0, 255)
            sl = rgb[r0:r1 + 1, c0:c1 + 1]
            px = sl[front].astype(np.float32)
            vv = np.nonzero(front)
            streak = 0.5 + 0.5 * np.sin((vv[0] + r0) * 0.02 + (vv[1] + c0) * 0.035 + k)
            alpha = (0.22 + 0.18 * streak)[:, None]
            sl[front] = np.clip(px * (1 - alpha) + tint * alpha + 25 * streak[:, None] ** 8,
                                0, 255).astype(np.uint8)
        if opt.rgb_noise:
            j = frame_key % self.noise.n
            rgb = cv2.add(rgb, self.noise.rgb_pos[j])
            rgb = cv2.subtract(rgb, self.noise.rgb_neg[j])
        return rgb

    def depth_image(self, zbuf: np.ndarray, gbuf: np.ndarray, frame_key: int
                    ) -> tuple[np.ndarray, np.ndarray]:
        opt = self.options
        depth_m = np.zeros_like(zbuf)
        np.divide(1.0, zbuf, out=depth_m, where=zbuf > 0)
        z = depth_m
        if opt.depth_noise:
            j = frame_key % self.noise.n
            z = depth_m + (opt.depth_noise_k * depth_m * depth_m) * self.noise.depth[j]
        mm = z * 1000.0
        mm[(depth_m < DEPTH_MIN) | (depth_m > DEPTH_MAX)] = 0
        depth = mm.astype(np.uint16)
        if opt.depth_noise:
            j = frame_key % self.noise.n
            u = self.noise.uniform[(j + 1) % self.noise.n]
            dz = np.abs(np.diff(depth_m, axis=1))
            edge = np.zeros(depth_m.shape, bool)
            e = dz > 0.04 * np.maximum(depth_m[:, 1:], 0.2)
            edge[:, 1:] |= e
            edge[:, :-1] |= e
            depth[edge & (u < opt.edge_dropout)] = 0
            if opt.glass_dropout > 0:
                g = gbuf >= 0
                if g.any():
                    thr = np.quantile(self.noise.blobs[j], 1 - opt.glass_dropout)
                    depth[g & (self.noise.blobs[j] > thr)] = 0
        return depth, depth_m

    def render(self, pose: Pose2D, mount: CameraMount, *, dynamic: FaceArrays | None = None,
               frame_key: int = 0) -> RawFrame:
        """Draw the static faces plus `dynamic` ones (people) from `pose`; deterministic in
        (renderer seed, frame_key)."""
        faces = self.static if dynamic is None or dynamic.n == 0 else \
            FaceArrays.concat([self.static, dynamic])
        zbuf, fbuf, gbuf, boxes, glass_draws, rt = self.rasterise(faces, pose, mount)
        rng = np.random.default_rng([self.seed, frame_key])
        rgb = self.shade(faces, fbuf, boxes, glass_draws, rt, rng, frame_key)
        depth, depth_m = self.depth_image(zbuf, gbuf, frame_key)
        inst_lut = np.append(faces.inst, np.int32(ID_NONE))
        surface = np.take(inst_lut, fbuf)
        instances = surface.copy()
        g = gbuf >= 0
        if g.any():
            instances[g] = faces.inst[gbuf[g]]
        drawn = np.array(sorted(boxes), int)
        return RawFrame(rgb, depth, depth_m, instances, surface, fbuf, gbuf, pose, mount,
                        self.intr, faces, drawn, boxes)
