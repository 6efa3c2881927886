"""Faces packed as flat arrays and lit: the form every renderer pass consumes.

The builders (`maps.sim.shapes`) produce a list of `Face` polygons per object; drawing them
one Python object at a time would cost more than the drawing. `compile_faces` packs (face,
instance id) pairs into padded numpy arrays once per world (and once per frame for people),
and bakes the static lighting (ambient, a directional fill, the nearest ceiling lights) into
each face's colour, so a frame only gathers colours by face index. Kept apart from the
rasteriser so the world can compile its faces without importing any renderer code.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from maps.sim.shapes import Face, face_normal

MAX_VERTS = 8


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
