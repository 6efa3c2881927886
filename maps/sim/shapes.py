"""Convex planar faces, placed objects and the builder that makes them: the sim's geometry kernel.

Every object is a set of convex polygons (`Face`) in world metres, grouped under one instance id
and one class (`SceneObject`). Closed parts (boxes, prisms) have outward normals so the renderer
can cull back faces; panes (glass, thin panels) are two-sided. `Builder` collects faces in an
object's local frame (x forward along the object's length, y left, z up, origin on the floor at
the object's centre) and `place` puts them in the world. The hazard, furnishing and people
builders all sit on these few primitives, so the renderer, the grid and the mesh export see one
geometry.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import trimesh

# Texture ids (maps/sim/appearance.py builds the tiles). 0 = plain colour.
TEX_PLAIN, TEX_TILES, TEX_WOOD, TEX_FABRIC, TEX_METAL, TEX_GROOVES, TEX_SPECKLE, TEX_CARDBOARD, \
    TEX_PAINT, TEX_CHECKER = range(10)

CLASSES = ("escalator", "moving_walkway", "elevator", "glass_door", "staircase",
           "display_cabinet", "furniture", "person")
CLUTTER = "clutter"  # floor obstacles that are not a hazard class (boxes, bins): no store box


@dataclass
class Face:
    """One convex planar polygon, vertices (n, 3) in order (counter-clockwise seen from outside)."""

    verts: np.ndarray
    colour: tuple[float, float, float]
    texture: int = TEX_PLAIN
    glass: bool = False
    two_sided: bool = False
    tex_scale: float = 0.5  # metres per texture tile


@dataclass
class SceneObject:
    """A placed object: class, pose, extents (length, width, height in m), faces in world frame,
    floor footprints (world xy convex polygons the robot cannot enter), floor cut-outs (holes in
    the floor, e.g. a down staircase) and free-form attributes (direction, material names)."""

    id: int
    cls: str
    pose: tuple[float, float, float]
    extents: tuple[float, float, float]
    faces: list[Face] = field(default_factory=list)
    footprints: list[np.ndarray] = field(default_factory=list)
    cutouts: list[tuple[float, float, float, float]] = field(default_factory=list)
    attrs: dict = field(default_factory=dict)

    @property
    def has_glass(self) -> bool:
        return any(f.glass for f in self.faces)

    def mesh(self) -> trimesh.Trimesh:
        """The faces fan-triangulated into one trimesh (see `maps.sim.meshes.faces_mesh`)."""
        from maps.sim.meshes import faces_mesh

        return faces_mesh(self.faces)

    def moved(self, dx: float, dy: float) -> SceneObject:
        """The same object shifted on the floor (placement tries positions without rebuilding)."""
        d3 = np.array([dx, dy, 0.0])
        faces = [Face(f.verts + d3, f.colour, f.texture, f.glass, f.two_sided, f.tex_scale)
                 for f in self.faces]
        cut = [(a + dx, b + dx, c + dy, e + dy) for a, b, c, e in self.cutouts]
        return SceneObject(self.id, self.cls, (self.pose[0] + dx, self.pose[1] + dy, self.pose[2]),
                           self.extents, faces, [p + d3[:2] for p in self.footprints], cut,
                           dict(self.attrs))

    def to_json(self) -> dict:
        return {
            "id": self.id, "class": self.cls,
            "pose": {"x": self.pose[0], "y": self.pose[1], "yaw": self.pose[2]},
            "extents": {"length": self.extents[0], "width": self.extents[1],
                        "height": self.extents[2]},
            "footprints": [np.round(p, 4).tolist() for p in self.footprints],
            "attributes": self.attrs,
        }


# --- local geometry builders (object frame) --------------------------------------------------


class Builder:
    """Collects faces in an object's local frame, then places them in the world."""

    def __init__(self) -> None:
        self.faces: list[Face] = []
        self.foot: list[np.ndarray] = []  # local xy polygons

    def box(self, lo, hi, colour, texture=TEX_PLAIN, *, foot: bool = True,
            tex_scale: float = 0.5, skip: tuple[str, ...] = ()) -> None:
        """Axis-aligned box from corner lo to corner hi (local frame); skip e.g. ('bottom',)."""
        (x0, x1), (y0, y1), (z0, z1) = (sorted((float(a), float(b))) for a, b in zip(lo, hi, strict=True))
        quads = {
            "bottom": [(x0, y0, z0), (x0, y1, z0), (x1, y1, z0), (x1, y0, z0)],
            "top": [(x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)],
            "front": [(x1, y0, z0), (x1, y1, z0), (x1, y1, z1), (x1, y0, z1)],
            "back": [(x0, y0, z0), (x0, y0, z1), (x0, y1, z1), (x0, y1, z0)],
            "left": [(x0, y1, z0), (x0, y1, z1), (x1, y1, z1), (x1, y1, z0)],
            "right": [(x0, y0, z0), (x1, y0, z0), (x1, y0, z1), (x0, y0, z1)],
        }
        # the quads above are already wound outward (lo < hi on every axis)
        for name, q in quads.items():
            if name not in skip:
                self.faces.append(Face(np.array(q, float), colour, texture, tex_scale=tex_scale))
        if foot:
            self.foot.append(np.array([(x0, y0), (x1, y0), (x1, y1), (x0, y1)], float))

    def prism_y(self, poly_xz, y0, y1, colour, texture=TEX_PLAIN, *, foot: bool = True,
                tex_scale: float = 0.5) -> None:
        """Convex polygon in the local x-z plane (CCW seen from +y), extruded over y0..y1."""
        p = np.asarray(poly_xz, float)
        if _signed_area(p) < 0:
            p = p[::-1]
        n = len(p)
        start = len(self.faces)
        left = np.column_stack([p[:, 0], np.full(n, y1), p[:, 1]])
        right = np.column_stack([p[::-1, 0], np.full(n, y0), p[::-1, 1]])
        self.faces.append(Face(left, colour, texture, tex_scale=tex_scale))
        self.faces.append(Face(right, colour, texture, tex_scale=tex_scale))
        for i in range(n):
            a, b = p[i], p[(i + 1) % n]
            q = np.array([(a[0], y0, a[1]), (b[0], y0, b[1]), (b[0], y1, b[1]),
                          (a[0], y1, a[1])])
            self.faces.append(Face(q, colour, texture, tex_scale=tex_scale))
        orient_closed(self.faces[start:], np.array([p[:, 0].mean(), (y0 + y1) / 2, p[:, 1].mean()]))
        if foot:
            xs = p[:, 0]
            self.foot.append(np.array([(xs.min(), y0), (xs.max(), y0), (xs.max(), y1),
                                       (xs.min(), y1)]))

    def prism_z(self, poly_xy, z0, z1, colour, texture=TEX_PLAIN, *, foot: bool = True,
                tex_scale: float = 0.5) -> None:
        """Convex polygon in the floor plane extruded vertically over z0..z1 (a bin, a post)."""
        p = np.asarray(poly_xy, float)
        if _signed_area(p) < 0:
            p = p[::-1]
        n = len(p)
        start = len(self.faces)
        self.faces.append(Face(np.column_stack([p, np.full(n, z1)]), colour, texture,
                               tex_scale=tex_scale))
        self.faces.append(Face(np.column_stack([p[::-1], np.full(n, z0)]), colour, texture,
                               tex_scale=tex_scale))
        for i in range(n):
            a, b = p[i], p[(i + 1) % n]
            q = np.array([(a[0], a[1], z0), (b[0], b[1], z0), (b[0], b[1], z1),
                          (a[0], a[1], z1)])
            self.faces.append(Face(q, colour, texture, tex_scale=tex_scale))
        orient_closed(self.faces[start:], np.array([p[:, 0].mean(), p[:, 1].mean(), (z0 + z1) / 2]))
        if foot:
            self.foot.append(p.copy())

    def quad(self, corners, colour, texture=TEX_PLAIN, *, outward=None,
             tex_scale: float = 0.5) -> None:
        """A one-sided quad whose normal is turned to agree with `outward` (local direction)."""
        q = np.asarray(corners, float)
        if outward is not None and np.dot(face_normal(q), outward) < 0:
            q = q[::-1].copy()
        self.faces.append(Face(q, colour, texture, tex_scale=tex_scale))

    def pane(self, corners, colour, *, glass: bool = False, texture=TEX_PLAIN) -> None:
        """A two-sided quad (glass pane, thin panel)."""
        self.faces.append(Face(np.asarray(corners, float), colour, texture, glass=glass,
                               two_sided=True))

    def place(self, obj_id: int, cls: str, x: float, y: float, yaw: float,
              extents: tuple[float, float, float], z: float = 0.0, **attrs) -> SceneObject:
        c, s = np.cos(yaw), np.sin(yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        t = np.array([x, y, z])
        faces = [Face(f.verts @ rot.T + t, f.colour, f.texture, f.glass, f.two_sided,
                      f.tex_scale) for f in self.faces]
        feet = [p @ rot[:2, :2].T + t[:2] for p in self.foot]
        return SceneObject(obj_id, cls, (float(x), float(y), float(yaw)),
                           tuple(float(e) for e in extents), faces, feet, [], dict(attrs))


def _signed_area(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def face_normal(verts: np.ndarray) -> np.ndarray:
    """Newell's normal (unit) of a planar polygon, following the vertex order (right hand).

    Plain-Python arithmetic: faces have <= 8 vertices and numpy's per-call cost dominates."""
    v = verts.tolist() if isinstance(verts, np.ndarray) else verts
    nx = ny = nz = 0.0
    n = len(v)
    for i in range(n):
        x0, y0, z0 = v[i]
        x1, y1, z1 = v[(i + 1) % n]
        nx += (y0 - y1) * (z0 + z1)
        ny += (z0 - z1) * (x0 + x1)
        nz += (x0 - x1) * (y0 + y1)
    norm = (nx * nx + ny * ny + nz * nz) ** 0.5 + 1e-12
    return np.array([nx / norm, ny / norm, nz / norm])


def orient_closed(faces: list[Face], centre) -> None:
    """Flip faces whose normal points towards `centre` (the centroid of a convex part)."""
    cx, cy, cz = (float(c) for c in centre)
    for f in faces:
        if f.two_sided:
            continue
        n = face_normal(f.verts)
        v = f.verts.tolist()
        k = len(v)
        mx = sum(p[0] for p in v) / k - cx
        my = sum(p[1] for p in v) / k - cy
        mz = sum(p[2] for p in v) / k - cz
        if n[0] * mx + n[1] * my + n[2] * mz < 0:
            f.verts = f.verts[::-1].copy()
