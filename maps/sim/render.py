"""A per-polygon z-buffer renderer in numpy/OpenCV: RGB, depth, instance ids with exact edges.

Why not ray casting: trimesh without embree needs tens of seconds per 640x480 frame; a z-buffer
over a few hundred visible convex faces is a few milliseconds of numpy. This module is the
drawing loop and the shading; the packed faces and their lighting live in `maps.sim.faces`,
the per-face screen set-up in `maps.sim.raster`, textures and noise banks in
`maps.sim.appearance` (their public names are re-exported here).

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

from dataclasses import dataclass

import cv2
import numpy as np

from inference.camera import CameraMount, Intrinsics, Pose2D
from maps.sim.appearance import TEX_SIZE, NoiseBank, make_textures, reflections, vignette
from maps.sim.faces import MAX_VERTS, FaceArrays, Lights, compile_faces, light_colours
from maps.sim.raster import (
    NEAR,
    STRUCTURE_MAX_ID,
    TILE,
    Setup,
    all_rows,
    bands,
    camera_transform,
    compact_edges,
    edge_fold,
    glass_present,
    setup_faces,
    tile_min,
)

# the faces' and the rasteriser's names stay importable from here (their old home)
__all__ = ["DEPTH_MAX", "DEPTH_MIN", "ID_NONE", "MAX_VERTS", "NEAR", "FaceArrays", "Lights",
           "RawFrame", "RenderOptions", "Renderer", "camera_transform", "compile_faces",
           "light_colours"]

DEPTH_MIN, DEPTH_MAX = 0.2, 10.0
ID_NONE = 0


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
