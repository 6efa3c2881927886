"""Hazard objects as planar convex faces: what the z-buffer renderer draws and the grid rasterises.

Every object is a set of convex polygons (`Face`) in world metres, grouped under one instance id
and one class. Closed parts (boxes, prisms) have outward normals so the renderer can cull back
faces; panes (glass, thin panels) are two-sided. Builders take an `rng` so colours, sizes and
details vary per instance and per seed, and a pose (x, y, yaw, z) that places the local frame
(x forward along the object's length, y left, z up, origin on the floor at the object's centre).
`SceneObject.mesh()` gives the trimesh form for export and for the geometry tests.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

# Texture ids (maps/sim/render.py builds the tiles). 0 = plain colour.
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
        """The faces fan-triangulated into one trimesh (no vertex merging: exact planes)."""
        verts, tris = [], []
        base = 0
        for f in self.faces:
            n = len(f.verts)
            verts.append(f.verts)
            tris.extend([base, base + i, base + i + 1] for i in range(1, n - 1))
            base += n
        return trimesh.Trimesh(np.concatenate(verts), np.array(tris), process=False)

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


# --- colours -----------------------------------------------------------------------------------


def hsv(h: float, s: float, v: float) -> tuple[float, float, float]:
    i = int(h * 6.0) % 6
    f = h * 6.0 - int(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    return [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]


def any_colour(rng: np.random.Generator, s=(0.1, 0.9), v=(0.2, 0.95)) -> tuple[float, float, float]:
    return hsv(rng.random(), rng.uniform(*s), rng.uniform(*v))


def metal(rng: np.random.Generator) -> tuple[float, float, float]:
    g = rng.uniform(0.45, 0.85)
    tint = rng.uniform(-0.04, 0.04, 3)
    return tuple(float(np.clip(g + t, 0, 1)) for t in tint)


def dark(rng: np.random.Generator) -> tuple[float, float, float]:
    g = rng.uniform(0.05, 0.2)
    return (g, g, g * rng.uniform(0.9, 1.2))


def glass_tint(rng: np.random.Generator) -> tuple[float, float, float]:
    return hsv(rng.uniform(0.45, 0.6), rng.uniform(0.1, 0.35), rng.uniform(0.6, 0.9))


def wood(rng: np.random.Generator) -> tuple[float, float, float]:
    return hsv(rng.uniform(0.05, 0.11), rng.uniform(0.35, 0.7), rng.uniform(0.3, 0.85))


# --- hazard builders ---------------------------------------------------------------------------
# Local frame: x along the object's length (travel direction for escalators, stairs, walkways;
# the outward normal for wall-mounted objects), y across, z up; origin on the floor.


def escalator(rng: np.random.Generator, obj_id: int, x: float, y: float, yaw: float, *,
              ceiling: float = 3.0) -> SceneObject:
    """An escalator rising at ~30 degrees from a flat entry into the ceiling (the upper floor)."""
    b = Builder()
    w = rng.uniform(1.0, 1.4)
    angle = np.deg2rad(rng.uniform(27.0, 35.0))
    rise = ceiling + 0.3
    entry = rng.uniform(0.8, 1.3)
    run = rise / np.tan(angle)
    length = entry + run
    x0 = -length / 2
    xa = x0 + entry
    xe = length / 2
    side_c = rng.choice([metal(rng), any_colour(rng, (0.0, 0.3), (0.6, 0.95)), dark(rng)])
    step_c = metal(rng)
    rail_c = dark(rng)
    wi = w / 2 - 0.1
    b.box((x0, -wi, 0.0), (xa, wi, 0.04), metal(rng), TEX_GROOVES, tex_scale=0.2)
    n = int(np.ceil(rise / 0.2))
    h = rise / n
    d = h / np.tan(angle)
    for k in range(1, n + 1):
        xr = xa + (k - 1) * d
        b.quad([(xr, -wi, (k - 1) * h), (xr, wi, (k - 1) * h), (xr, wi, k * h), (xr, -wi, k * h)],
               step_c, TEX_GROOVES, outward=(-1, 0, 0), tex_scale=0.15)
        b.quad([(xr, -wi, k * h), (xr + d, -wi, k * h), (xr + d, wi, k * h), (xr, wi, k * h)],
               step_c, TEX_GROOVES, outward=(0, 0, 1), tex_scale=0.15)
    # soffit under the incline
    b.quad([(xa, -wi, 0.0), (xe, -wi, rise - 0.5), (xe, wi, rise - 0.5), (xa, wi, 0.0)],
           side_c, outward=(np.sin(angle), 0, -np.cos(angle)))
    for sgn in (-1.0, 1.0):
        y0, y1 = sorted((sgn * wi, sgn * w / 2))
        b.box((x0, y0, 0.0), (xa, y1, 1.0), side_c, TEX_METAL, tex_scale=0.6)
        b.prism_y([(xa, 0.0), (xe, rise - 0.5), (xe, rise + 1.0), (xa, 1.0)], y0, y1, side_c,
                  TEX_METAL, tex_scale=0.6)
        ry0, ry1 = sorted((sgn * (w / 2 - 0.09), sgn * (w / 2 + 0.01)))
        b.box((x0 - 0.05, ry0, 1.0), (xa, ry1, 1.08), rail_c, foot=False)
        b.prism_y([(xa, 1.0), (xe, rise + 1.0), (xe, rise + 1.08), (xa, 1.08)], ry0, ry1,
                  rail_c, foot=False)
    direction = str(rng.choice(["up", "down"]))
    return b.place(obj_id, "escalator", x, y, yaw, (length, w, rise), direction=direction,
                   angle_deg=float(np.rad2deg(angle)))


def staircase_up(rng: np.random.Generator, obj_id: int, x: float, y: float, yaw: float, *,
                 ceiling: float = 3.0) -> SceneObject:
    """A straight solid flight rising from the floor into the ceiling, with side walls/rails."""
    b = Builder()
    w = rng.uniform(1.0, 1.8)
    h = rng.uniform(0.15, 0.19)
    d = rng.uniform(0.26, 0.32)
    n = int(np.ceil((ceiling + 0.2) / h))
    run = n * d
    x0 = -run / 2
    tread_c = rng.choice([wood(rng), metal(rng), any_colour(rng, (0.0, 0.2), (0.3, 0.9))])
    riser_c = tuple(float(c * rng.uniform(0.6, 1.0)) for c in tread_c)
    tex = int(rng.choice([TEX_WOOD, TEX_SPECKLE, TEX_PLAIN]))
    side_c = any_colour(rng, (0.0, 0.4), (0.3, 0.9))
    wi = w / 2 - 0.08
    for k in range(1, n + 1):
        xr = x0 + (k - 1) * d
        b.quad([(xr, -wi, (k - 1) * h), (xr, wi, (k - 1) * h), (xr, wi, k * h), (xr, -wi, k * h)],
               riser_c, tex, outward=(-1, 0, 0), tex_scale=0.4)
        b.quad([(xr, -wi, k * h), (xr + d, -wi, k * h), (xr + d, wi, k * h), (xr, wi, k * h)],
               tread_c, tex, outward=(0, 0, 1), tex_scale=0.4)
    top = n * h
    b.quad([(x0 + d, -wi, 0.0), (x0 + run, -wi, top - h), (x0 + run, wi, top - h),
            (x0 + d, wi, 0.0)], side_c, outward=(h, 0, -d))
    # the first riser's foot: close the gap under the first tread
    glass = bool(rng.random() < 0.4)
    for sgn in (-1.0, 1.0):
        y0, y1 = sorted((sgn * wi, sgn * w / 2))
        b.prism_y([(x0, 0.0), (x0 + run, top - h), (x0 + run, top + 0.15), (x0, 0.15)],
                  y0, y1, side_c, TEX_PAINT, tex_scale=0.8)
        ym = sgn * (w / 2 - 0.04)
        if glass:
            b.pane([(x0, ym, 0.15), (x0 + run, ym, top + 0.15), (x0 + run, ym, top + 1.0),
                    (x0, ym, 1.0)], glass_tint(rng), glass=True)
        rc = metal(rng)
        ry0, ry1 = sorted((sgn * (w / 2 - 0.07), sgn * (w / 2 - 0.01)))
        b.prism_y([(x0, 0.95), (x0 + run, top + 0.95), (x0 + run, top + 1.0), (x0, 1.0)],
                  ry0, ry1, rc, foot=False)
        if not glass:
            for j in range(0, n, 4):
                px = x0 + j * d + d / 2
                b.box((px - 0.02, ry0, (j + 1) * h), (px + 0.02, ry1, (j + 1) * h + 0.95), rc,
                      foot=False)
    return b.place(obj_id, "staircase", x, y, yaw, (run, w, top), direction="up", steps=n)


def staircase_down(rng: np.random.Generator, obj_id: int, x: float, y: float, yaw: float, *,
                   depth: float = 3.0) -> SceneObject:
    """A flight descending in +x into a pit cut out of the floor, guarded by railings on three
    sides (the entry side at -x is open). yaw must be a multiple of 90 degrees (axis-aligned
    floor cut-out)."""
    b = Builder()
    w = rng.uniform(1.1, 1.8)
    h = rng.uniform(0.15, 0.19)
    d = rng.uniform(0.26, 0.32)
    n = int(np.ceil(depth / h))
    run = n * d + 0.6
    x0, x1 = -run / 2, run / 2
    tread_c = rng.choice([wood(rng), metal(rng), any_colour(rng, (0.0, 0.2), (0.3, 0.9))])
    tex = int(rng.choice([TEX_WOOD, TEX_SPECKLE, TEX_PLAIN]))
    wall_c = any_colour(rng, (0.0, 0.3), (0.4, 0.9))
    for k in range(1, n + 1):
        xs = x0 + (k - 1) * d
        b.quad([(xs, -w / 2, -(k - 1) * h), (xs, w / 2, -(k - 1) * h), (xs, w / 2, -k * h),
                (xs, -w / 2, -k * h)], tread_c, tex, outward=(1, 0, 0), tex_scale=0.4)
        b.quad([(xs, -w / 2, -k * h), (xs + d, -w / 2, -k * h), (xs + d, w / 2, -k * h),
                (xs, w / 2, -k * h)], tread_c, tex, outward=(0, 0, 1), tex_scale=0.4)
    bottom = -n * h
    xb = x0 + n * d
    b.quad([(xb, -w / 2, bottom), (x1, -w / 2, bottom), (x1, w / 2, bottom), (xb, w / 2, bottom)],
           tread_c, tex, outward=(0, 0, 1), tex_scale=0.4)
    # pit walls, facing into the pit
    for sgn in (-1.0, 1.0):
        b.quad([(x0, sgn * w / 2, 0.0), (x1, sgn * w / 2, 0.0), (x1, sgn * w / 2, bottom),
                (x0, sgn * w / 2, bottom)], wall_c, TEX_PAINT, outward=(0, -sgn, 0), tex_scale=0.8)
    b.quad([(x1, -w / 2, 0.0), (x1, w / 2, 0.0), (x1, w / 2, bottom), (x1, -w / 2, bottom)],
           wall_c, TEX_PAINT, outward=(-1, 0, 0), tex_scale=0.8)
    b.foot.append(np.array([(x0, -w / 2), (x1, -w / 2), (x1, w / 2), (x0, w / 2)]))
    rc = metal(rng)
    glass = bool(rng.random() < 0.5)
    t = 0.05
    for sgn in (-1.0, 1.0):
        yy0, yy1 = sorted((sgn * w / 2, sgn * (w / 2 + t)))
        b.box((x0, yy0, 0.95), (x1 + t, yy1, 1.0), rc)
        for px in np.linspace(x0, x1, max(2, int(run / 1.2) + 1)):
            b.box((px, yy0, 0.0), (px + t, yy1, 0.95), rc)
        if glass:
            ym = sgn * (w / 2 + t / 2)
            b.pane([(x0, ym, 0.05), (x1, ym, 0.05), (x1, ym, 0.95), (x0, ym, 0.95)],
                   glass_tint(rng), glass=True)
    b.box((x1, -w / 2, 0.95), (x1 + t, w / 2, 1.0), rc)
    b.box((x1, -w / 2 - t, 0.0), (x1 + t, -w / 2, 0.95), rc)
    b.box((x1, w / 2, 0.0), (x1 + t, w / 2 + t, 0.95), rc)
    if glass:
        b.pane([(x1 + t / 2, -w / 2, 0.05), (x1 + t / 2, w / 2, 0.05), (x1 + t / 2, w / 2, 0.95),
                (x1 + t / 2, -w / 2, 0.95)], glass_tint(rng), glass=True)
    obj = b.place(obj_id, "staircase", x, y, yaw, (run, w, depth), direction="down", steps=n)
    c, s = np.cos(yaw), np.sin(yaw)
    corners = np.array([(x0, -w / 2), (x1, -w / 2), (x1, w / 2), (x0, w / 2)]) @ \
        np.array([[c, -s], [s, c]]).T + (x, y)
    obj.cutouts.append((float(corners[:, 0].min()), float(corners[:, 0].max()),
                        float(corners[:, 1].min()), float(corners[:, 1].max())))
    return obj


def moving_walkway(rng: np.random.Generator, obj_id: int, x: float, y: float, yaw: float
                   ) -> SceneObject:
    """A flat travelator: low belt platform, glass balustrades with black handrails."""
    b = Builder()
    length = rng.uniform(4.0, 8.0)
    w = rng.uniform(1.0, 1.5)
    hp = rng.uniform(0.08, 0.15)
    x0, x1 = -length / 2, length / 2
    belt = dark(rng)
    plate = metal(rng)
    b.box((x0, -w / 2, 0.0), (x0 + 0.4, w / 2, hp), plate, TEX_GROOVES, tex_scale=0.15)
    b.box((x1 - 0.4, -w / 2, 0.0), (x1, w / 2, hp), plate, TEX_GROOVES, tex_scale=0.15)
    b.box((x0 + 0.4, -w / 2 + 0.12, 0.0), (x1 - 0.4, w / 2 - 0.12, hp), belt, TEX_GROOVES,
          tex_scale=0.12)
    skirt = rng.choice([metal(rng), dark(rng), any_colour(rng, (0.0, 0.3), (0.5, 0.95))])
    tint = glass_tint(rng)
    rail = dark(rng)
    for sgn in (-1.0, 1.0):
        y0, y1 = sorted((sgn * (w / 2 - 0.12), sgn * w / 2))
        b.box((x0 + 0.3, y0, 0.0), (x1 - 0.3, y1, hp + 0.15), skirt, TEX_METAL, tex_scale=0.5)
        ym = sgn * (w / 2 - 0.06)
        b.pane([(x0 + 0.35, ym, hp + 0.15), (x1 - 0.35, ym, hp + 0.15),
                (x1 - 0.35, ym, hp + 0.95), (x0 + 0.35, ym, hp + 0.95)], tint, glass=True)
        b.box((x0 + 0.25, y0 + 0.02, hp + 0.95), (x1 - 0.25, y1 - 0.02, hp + 1.03), rail,
              foot=False)
        for ex in (x0 + 0.25, x1 - 0.45):
            b.box((ex, y0, 0.0), (ex + 0.2, y1, hp + 1.03), skirt, TEX_METAL, tex_scale=0.5)
    return b.place(obj_id, "moving_walkway", x, y, yaw, (length, w, hp + 1.03),
                   direction=str(rng.choice(["forward", "backward"])))


def elevator(rng: np.random.Generator, obj_id: int, x: float, y: float, yaw: float
             ) -> SceneObject:
    """Elevator doors on a wall: frame, two sliding panels (maybe ajar), indicator and call
    panel. Local +x is the wall's outward normal; x = 0 is the wall surface."""
    b = Builder()
    w = rng.uniform(0.9, 1.3)
    hd = rng.uniform(2.0, 2.3)
    fc = rng.choice([metal(rng), dark(rng), any_colour(rng, (0.0, 0.4), (0.4, 0.9))])
    dc = metal(rng) if rng.random() < 0.7 else any_colour(rng, (0.0, 0.5), (0.3, 0.9))
    fw = rng.uniform(0.08, 0.15)
    fd = rng.uniform(0.04, 0.1)
    b.box((0.0, -w / 2 - fw, 0.0), (fd, -w / 2, hd + fw), fc)
    b.box((0.0, w / 2, 0.0), (fd, w / 2 + fw, hd + fw), fc)
    b.box((0.0, -w / 2, hd), (fd, w / 2, hd + fw), fc)
    ajar = float(rng.choice([0.0, 0.0, rng.uniform(0.05, 0.45)]))
    gap = ajar * w
    if gap > 0:
        b.pane([(0.004, -w / 2, 0.0), (0.004, w / 2, 0.0), (0.004, w / 2, hd),
                (0.004, -w / 2, hd)], dark(rng))
    half = w / 2
    b.box((0.008, -half, 0.0), (0.025, -gap / 2, hd), dc, TEX_METAL, tex_scale=0.6)
    b.box((0.008, gap / 2, 0.0), (0.025, half, hd), dc, TEX_METAL, tex_scale=0.6)
    b.box((0.0, -0.2, hd + fw + 0.05), (0.04, 0.2, hd + fw + 0.2), dark(rng), foot=False)
    b.box((0.041, -0.12, hd + fw + 0.09), (0.045, 0.12, hd + fw + 0.16),
          hsv(rng.uniform(0, 0.15), 0.9, 1.0), foot=False)
    side = float(rng.choice([-1.0, 1.0]))
    yb = side * (w / 2 + fw + 0.25)
    b.box((0.0, yb - 0.06, 0.95), (0.03, yb + 0.06, 1.25), metal(rng), foot=False)
    return b.place(obj_id, "elevator", x, y, yaw, (fd, w + 2 * fw, hd + fw), ajar=ajar)


def glass_door(rng: np.random.Generator, obj_id: int, x: float, y: float, yaw: float, *,
               width: float, wall: float = 0.15, door_h: float = 2.1) -> SceneObject:
    """A closed glass door filling a doorway: frame, one or two panes, rails and a push bar.
    Local x crosses the doorway (the wall normal), y runs along the wall."""
    b = Builder()
    fc = rng.choice([metal(rng), dark(rng), any_colour(rng, (0.0, 0.5), (0.3, 0.9))])
    fw = rng.uniform(0.04, 0.08)
    t = min(wall, 0.08)
    hw = width / 2
    b.box((-t / 2, -hw, 0.0), (t / 2, -hw + fw, door_h), fc)
    b.box((-t / 2, hw - fw, 0.0), (t / 2, hw, door_h), fc)
    b.box((-t / 2, -hw + fw, door_h - fw), (t / 2, hw - fw, door_h), fc, foot=False)
    rail = rng.uniform(0.0, 0.12)
    if rail > 0.03:
        b.box((-t / 4, -hw + fw, 0.0), (t / 4, hw - fw, rail), fc)
    leaves = 2 if width > 1.4 and rng.random() < 0.7 else 1
    tint = glass_tint(rng)
    edges = np.linspace(-hw + fw, hw - fw, leaves + 1)
    for i in range(leaves):
        a, c = edges[i], edges[i + 1]
        if leaves == 2:
            a, c = (a, c - 0.01) if i == 0 else (a + 0.01, c)
        z0 = max(rail, 0.01)
        b.pane([(0.0, a, z0), (0.0, c, z0), (0.0, c, door_h - fw), (0.0, a, door_h - fw)], tint,
               glass=True)
        if rng.random() < 0.6:
            hc = metal(rng)
            bar_y = (c - 0.1, c - 0.05) if i == 0 else (a + 0.05, a + 0.1)
            for sx in (-1.0, 1.0):
                x0, x1 = sorted((sx * 0.01, sx * 0.05))
                b.box((x0, bar_y[0], 0.9), (x1, bar_y[1], 1.3), hc, foot=False)
    # the closed pane itself blocks the doorway
    b.foot.append(np.array([(-t / 2, -hw), (t / 2, -hw), (t / 2, hw), (-t / 2, hw)]))
    return b.place(obj_id, "glass_door", x, y, yaw, (t, width, door_h), leaves=leaves)


def display_cabinet(rng: np.random.Generator, obj_id: int, x: float, y: float, yaw: float
                    ) -> SceneObject:
    """A glass display case on an opaque base with a few goods inside."""
    b = Builder()
    length = rng.uniform(0.6, 1.8)
    w = rng.uniform(0.4, 0.8)
    hb = rng.uniform(0.3, 0.9)
    hg = rng.uniform(0.4, 1.1)
    base_c = rng.choice([wood(rng), any_colour(rng, (0.0, 0.3), (0.2, 0.95)), dark(rng)])
    b.box((-length / 2, -w / 2, 0.0), (length / 2, w / 2, hb), base_c,
          int(rng.choice([TEX_WOOD, TEX_PLAIN, TEX_PAINT])), tex_scale=0.5)
    top = hb + hg
    tint = glass_tint(rng)
    xs, ys = (-length / 2, length / 2), (-w / 2, w / 2)
    for xx in xs:
        b.pane([(xx, ys[0], hb), (xx, ys[1], hb), (xx, ys[1], top), (xx, ys[0], top)], tint,
               glass=True)
    for yy in ys:
        b.pane([(xs[0], yy, hb), (xs[1], yy, hb), (xs[1], yy, top), (xs[0], yy, top)], tint,
               glass=True)
    b.pane([(xs[0], ys[0], top), (xs[1], ys[0], top), (xs[1], ys[1], top), (xs[0], ys[1], top)],
           tint, glass=True)
    pc = metal(rng) if rng.random() < 0.6 else dark(rng)
    p = 0.025
    for xx in xs:
        for yy in ys:
            b.box((xx - p, yy - p, hb), (xx + p, yy + p, top), pc, foot=False)
    for _ in range(int(rng.integers(1, 5))):
        sx, sy = rng.uniform(0.08, 0.25), rng.uniform(0.08, 0.2)
        sz = rng.uniform(0.05, min(0.35, hg - 0.05))
        cx = rng.uniform(-length / 2 + sx, length / 2 - sx)
        cy = rng.uniform(-w / 2 + sy, w / 2 - sy)
        b.box((cx - sx / 2, cy - sy / 2, hb), (cx + sx / 2, cy + sy / 2, hb + sz),
              any_colour(rng, (0.5, 1.0), (0.5, 1.0)), foot=False)
    return b.place(obj_id, "display_cabinet", x, y, yaw, (length, w, top))


def furniture(rng: np.random.Generator, obj_id: int, x: float, y: float, yaw: float,
              kind: str | None = None) -> SceneObject:
    """Modern furniture: sofa, table, desk, shelf, bench, armchair, chair or planter."""
    kind = kind or str(rng.choice(["sofa", "table", "desk", "shelf", "bench", "armchair",
                                   "chair", "planter"]))
    b = Builder()
    c1 = rng.choice([any_colour(rng), wood(rng), dark(rng)])
    c2 = rng.choice([metal(rng), dark(rng), wood(rng)])
    if kind in ("sofa", "armchair"):
        length = rng.uniform(1.6, 2.4) if kind == "sofa" else rng.uniform(0.7, 1.0)
        w = rng.uniform(0.75, 0.95)
        hs = rng.uniform(0.38, 0.48)
        hb = rng.uniform(0.7, 0.9)
        tex = int(rng.choice([TEX_FABRIC, TEX_PLAIN, TEX_SPECKLE]))
        a = 0.15
        b.box((-length / 2 + a, -w / 2 + 0.2, 0.08), (length / 2 - a, w / 2, hs), c1, tex,
              tex_scale=0.3)
        b.box((-length / 2, -w / 2, 0.08), (length / 2, -w / 2 + 0.2, hb), c1, tex, tex_scale=0.3)
        for sx in (-1, 1):
            x0, x1 = sorted((sx * length / 2, sx * (length / 2 - a)))
            b.box((x0, -w / 2 + 0.2, 0.08), (x1, w / 2, hs + 0.15), c1, tex, tex_scale=0.3)
        b.box((-length / 2, -w / 2, 0.0), (length / 2, w / 2, 0.08), c2, foot=False)
        ext = (length, w, hb)
    elif kind in ("table", "desk"):
        length = rng.uniform(0.8, 1.8)
        w = rng.uniform(0.6, 1.0)
        ht = rng.uniform(0.7, 0.78)
        b.box((-length / 2, -w / 2, ht - 0.04), (length / 2, w / 2, ht), c1,
              int(rng.choice([TEX_WOOD, TEX_PLAIN])), tex_scale=0.6, foot=True)
        lg = 0.05
        for sx in (-1, 1):
            for sy in (-1, 1):
                lx, ly = sx * (length / 2 - 0.08), sy * (w / 2 - 0.08)
                b.box((lx - lg / 2, ly - lg / 2, 0.0), (lx + lg / 2, ly + lg / 2, ht - 0.04), c2)
        if kind == "desk":
            b.box((length / 2 - 0.5, -w / 2 + 0.05, 0.1), (length / 2 - 0.1, w / 2 - 0.05,
                  ht - 0.04), c1)
        ext = (length, w, ht)
    elif kind == "shelf":
        length = rng.uniform(0.8, 2.0)
        w = rng.uniform(0.3, 0.5)
        hh = rng.uniform(1.0, 2.0)
        t = 0.03
        b.box((-length / 2, w / 2 - t, 0.0), (length / 2, w / 2, hh), c1)
        for sx in (-1, 1):
            x0, x1 = sorted((sx * length / 2, sx * (length / 2 - t)))
            b.box((x0, -w / 2, 0.0), (x1, w / 2 - t, hh), c1)
        for z in np.linspace(0.05, hh - t, int(hh / 0.4) + 1):
            b.box((-length / 2 + t, -w / 2, z), (length / 2 - t, w / 2 - t, z + t), c1,
                  foot=False)
            if rng.random() < 0.6 and z < hh - 0.2:
                bx = rng.uniform(-length / 2 + 0.2, length / 2 - 0.3)
                b.box((bx, -w / 2 + 0.05, z + t), (bx + rng.uniform(0.1, 0.3), w / 2 - 0.05,
                      z + t + rng.uniform(0.1, 0.3)), any_colour(rng), foot=False)
        ext = (length, w, hh)
    elif kind == "bench":
        length = rng.uniform(1.2, 2.4)
        w = rng.uniform(0.35, 0.5)
        hs = rng.uniform(0.4, 0.48)
        b.box((-length / 2, -w / 2, hs - 0.06), (length / 2, w / 2, hs), c1,
              int(rng.choice([TEX_WOOD, TEX_PLAIN])), tex_scale=0.5)
        for sx in (-1, 1):
            lx = sx * (length / 2 - 0.15)
            b.box((lx - 0.04, -w / 2 + 0.03, 0.0), (lx + 0.04, w / 2 - 0.03, hs - 0.06), c2)
        ext = (length, w, hs)
    elif kind == "chair":
        s = rng.uniform(0.4, 0.5)
        hs = rng.uniform(0.42, 0.48)
        b.box((-s / 2, -s / 2, hs - 0.05), (s / 2, s / 2, hs), c1)
        b.box((-s / 2, s / 2 - 0.05, hs), (s / 2, s / 2, hs + rng.uniform(0.35, 0.5)), c1,
              foot=False)
        for sx in (-1, 1):
            for sy in (-1, 1):
                lx, ly = sx * (s / 2 - 0.03), sy * (s / 2 - 0.03)
                b.box((lx - 0.02, ly - 0.02, 0.0), (lx + 0.02, ly + 0.02, hs - 0.05), c2)
        ext = (s, s, hs + 0.45)
    else:  # planter
        r = rng.uniform(0.2, 0.4)
        hp = rng.uniform(0.4, 0.8)
        ang = np.linspace(0, 2 * np.pi, 9)[:-1]
        b.prism_z(np.column_stack([r * np.cos(ang), r * np.sin(ang)]), 0.0, hp, c1)
        green = hsv(rng.uniform(0.22, 0.4), rng.uniform(0.5, 0.9), rng.uniform(0.25, 0.6))
        hl = rng.uniform(0.5, 1.2)
        b.prism_z(np.column_stack([0.9 * r * np.cos(ang + 0.3), 0.9 * r * np.sin(ang + 0.3)]),
                  hp, hp + hl, green, TEX_SPECKLE, foot=False, tex_scale=0.2)
        ext = (2 * r, 2 * r, hp + hl)
    return b.place(obj_id, "furniture", x, y, yaw, ext, kind=kind)


def clutter(rng: np.random.Generator, obj_id: int, x: float, y: float, yaw: float,
            kind: str | None = None) -> SceneObject:
    """Floor clutter that is an obstacle but no hazard class: cardboard boxes, bins, a cone."""
    kind = kind or str(rng.choice(["box", "box", "bin", "cone"]))
    b = Builder()
    if kind == "box":
        sx, sy, sz = rng.uniform(0.25, 0.7), rng.uniform(0.25, 0.6), rng.uniform(0.15, 0.6)
        col = hsv(rng.uniform(0.07, 0.11), rng.uniform(0.3, 0.6), rng.uniform(0.45, 0.8))
        b.box((-sx / 2, -sy / 2, 0.0), (sx / 2, sy / 2, sz), col, TEX_CARDBOARD, tex_scale=0.4)
        if rng.random() < 0.4:
            s2 = rng.uniform(0.5, 0.9)
            b.box((-sx * s2 / 2, -sy * s2 / 2, sz), (sx * s2 / 2, sy * s2 / 2,
                  sz + rng.uniform(0.1, 0.4)), col, TEX_CARDBOARD, foot=False, tex_scale=0.4)
        ext = (sx, sy, sz)
    elif kind == "bin":
        r = rng.uniform(0.15, 0.3)
        hb = rng.uniform(0.4, 0.9)
        ang = np.linspace(0, 2 * np.pi, 9)[:-1]
        b.prism_z(np.column_stack([r * np.cos(ang), r * np.sin(ang)]), 0.0, hb,
                  rng.choice([any_colour(rng), metal(rng), dark(rng)]))
        ext = (2 * r, 2 * r, hb)
    else:
        r = rng.uniform(0.12, 0.2)
        hc = rng.uniform(0.4, 0.75)
        ang = np.linspace(0, 2 * np.pi, 7)[:-1]
        col = hsv(rng.uniform(0.0, 0.12), 0.9, rng.uniform(0.7, 1.0))
        b.box((-r - 0.04, -r - 0.04, 0.0), (r + 0.04, r + 0.04, 0.03), dark(rng))
        b.prism_z(np.column_stack([r * np.cos(ang), r * np.sin(ang)]), 0.03, hc * 0.5, col,
                  foot=False)
        b.prism_z(np.column_stack([0.5 * r * np.cos(ang), 0.5 * r * np.sin(ang)]), hc * 0.5, hc,
                  (0.95, 0.95, 0.95), foot=False)
        ext = (2 * r, 2 * r, hc)
    return b.place(obj_id, CLUTTER, x, y, yaw, ext, kind=kind)


@dataclass
class PersonLook:
    """What stays the same about a person while they walk: sizes and clothes."""

    height: float
    shoulders: float
    skin: tuple[float, float, float]
    shirt: tuple[float, float, float]
    trousers: tuple[float, float, float]
    hair: tuple[float, float, float]
    shirt_tex: int

    @classmethod
    def random(cls, rng: np.random.Generator) -> PersonLook:
        skin = hsv(rng.uniform(0.03, 0.09), rng.uniform(0.3, 0.6), rng.uniform(0.35, 0.95))
        return cls(float(rng.uniform(1.5, 1.95)), float(rng.uniform(0.36, 0.48)), skin,
                   any_colour(rng), any_colour(rng, (0.0, 0.7), (0.1, 0.7)),
                   hsv(rng.uniform(0.0, 0.12), rng.uniform(0.2, 0.8), rng.uniform(0.05, 0.6)),
                   int(rng.choice([TEX_PLAIN, TEX_FABRIC, TEX_CHECKER])))


def person(look: PersonLook, obj_id: int, x: float, y: float, heading: float,
           phase: float = 0.0) -> SceneObject:
    """A walking person as boxes; `phase` (radians) swings legs and arms."""
    b = Builder()
    h = look.height
    leg_h = 0.47 * h
    sw = look.shoulders
    swing = 0.18 * np.sin(phase)
    for side, sgn in ((-1.0, 1.0), (1.0, -1.0)):
        off = sgn * swing
        y0, y1 = sorted((side * 0.02, side * (sw / 2 - 0.04)))
        b.box((-0.07 + off, y0, 0.0), (0.07 + off, y1, leg_h), look.trousers,
              foot=(sgn > 0))
        b.box((0.0 + off - 0.07, y0, 0.0), (0.1 + off, y1, 0.07), (0.1, 0.1, 0.1), foot=False)
        ay0, ay1 = sorted((side * sw / 2, side * (sw / 2 + 0.08)))
        b.box((-0.05 - off * 0.7, ay0, leg_h + 0.05), (0.05 - off * 0.7, ay1, 0.8 * h),
              look.shirt, look.shirt_tex, foot=False, tex_scale=0.25)
    b.box((-0.11, -sw / 2, leg_h), (0.11, sw / 2, 0.82 * h), look.shirt, look.shirt_tex,
          foot=True, tex_scale=0.25)
    b.box((-0.03, -0.05, 0.82 * h), (0.05, 0.05, 0.86 * h), look.skin, foot=False)
    b.box((-0.1, -0.09, 0.86 * h), (0.1, 0.09, h - 0.03), look.skin, foot=False)
    b.box((-0.11, -0.1, h - 0.05), (0.08, 0.1, h), look.hair, foot=False)
    obj = b.place(obj_id, "person", x, y, heading, (0.3, sw + 0.16, h))
    obj.footprints = [np.array([(x + 0.25 * np.cos(a), y + 0.25 * np.sin(a))
                                for a in np.linspace(0, 2 * np.pi, 9)[:-1]])]
    return obj
