"""The simulated world as trimesh meshes: for the Live map's 3D view and for `.glb` export.

The renderer draws the world's convex faces itself (a z-buffer is far faster than trimesh ray
casting), but a person looking at the Live map wants the walls, stairs, escalators and furniture
around the hazard points, and a world should open in any glTF viewer. `world_scene(world)` packs
the same faces, in the same map frame (metres, x/y on the floor, z up: the frame of the
occupancy grid and of the Live map's 2D map, so no transform is needed), into one mesh per
category (floor, ceiling, walls, each object class, clutter, glass), coloured per vertex by the
faces' material colours (or by class colours the caller passes). Glass carries a translucent,
double-sided material; other two-sided panes are emitted in both windings. Fan triangulation
without vertex merging keeps every plane exact; a world builds in tens of milliseconds, once.
"""

from __future__ import annotations

import io
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import trimesh

from maps.sim.shapes import CLASSES, CLUTTER, Face

if TYPE_CHECKING:
    from maps.sim.world import World

EXPORT_SUFFIXES = (".glb",)
GLASS = "glass"


def _rgba(colour: Iterable[float], alpha: float = 1.0) -> np.ndarray:
    """A 0-1 (possibly over-bright) RGB colour as uint8 RGBA."""
    c = np.clip(np.asarray(tuple(colour)[:3], float), 0.0, 1.0)
    return np.round(np.append(c, alpha) * 255.0).astype(np.uint8)


def faces_mesh(faces: list[Face], colours: list[np.ndarray] | None = None, *,
               double: bool = True) -> trimesh.Trimesh:
    """The faces fan-triangulated into one trimesh (no vertex merging: exact planes), RGBA per
    vertex from `colours` (one uint8 RGBA per face; default each face's own colour, opaque).
    With `double`, two-sided faces also get the reversed triangles (seen from both sides)."""
    verts, tris, cols = [], [], []
    base = 0
    for i, f in enumerate(faces):
        n = len(f.verts)
        verts.append(np.asarray(f.verts, float))
        fan = [(base, base + k, base + k + 1) for k in range(1, n - 1)]
        tris.extend(fan)
        if double and f.two_sided:
            tris.extend((a, c, b) for a, b, c in fan)
        c = colours[i] if colours is not None else _rgba(f.colour)
        cols.append(np.repeat(c[None, :], n, axis=0))
        base += n
    if not verts:
        return trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), int), process=False)
    mesh = trimesh.Trimesh(np.concatenate(verts), np.array(tris, np.int64), process=False)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.concatenate(cols))
    return mesh


def _glass_mesh(faces: list[Face], alpha: float) -> trimesh.Trimesh:
    """Glass panes as one mesh with a translucent double-sided PBR material; each pane keeps its
    tint as a vertex colour (glTF multiplies the two)."""
    mesh = faces_mesh(faces, [_rgba(f.colour, alpha) for f in faces], double=False)
    colours = np.asarray(mesh.visual.vertex_colors)
    material = trimesh.visual.material.PBRMaterial(
        name=GLASS, baseColorFactor=[255, 255, 255, int(round(alpha * 255))],
        alphaMode="BLEND", doubleSided=True, metallicFactor=0.0, roughnessFactor=0.1)
    mesh.visual = trimesh.visual.TextureVisuals(material=material)
    mesh.visual.vertex_attributes["color"] = colours
    return mesh


def _cut_walls(faces: list[Face], height: float) -> list[Face]:
    """Wall boxes cut down to `height` (a cut-away view: the map stays visible from the side).
    Walls are axis-aligned boxes, so clamping z keeps every face planar and convex; faces that
    collapse (tops, lintels wholly above the cut) are dropped."""
    out = []
    for f in faces:
        z = f.verts[:, 2]
        if z.min() >= height:
            continue
        v = f.verts.copy()
        v[:, 2] = np.minimum(z, height)
        if np.ptp(v, axis=0).tolist().count(0.0) >= 2:  # a vertical face squashed to a line
            continue
        out.append(Face(v, f.colour, f.texture, f.glass, f.two_sided, f.tex_scale))
    return out


def world_scene(world: World, *, floor: bool = True, ceiling: bool = False,
                wall_height: float | None = None, people_at: float | None = None,
                class_colours: Mapping[str, tuple[int, int, int]] | None = None,
                glass_alpha: float = 0.3) -> trimesh.Scene:
    """The world's static geometry as a trimesh Scene, one geometry (and node) per category:
    "floor", "ceiling" (off by default: it hides everything from above), "walls", each object
    class present ("escalator", "staircase", ..., "clutter") and "glass" (every glass pane,
    translucent). `people_at` adds the walking people at that time as "person".
    `class_colours` (class -> 0-255 RGB) recolours that class's opaque faces; the rest keep
    their material colours. `wall_height` cuts the walls down to that height (metres).
    World coordinates, metres, identity node transforms."""
    groups: dict[str, list[Face]] = {}
    colours: dict[str, list[np.ndarray]] = {}
    glass: list[Face] = []

    def add(name: str, faces: Iterable[Face], cls: str | None = None) -> None:
        over = None if class_colours is None or cls not in class_colours else \
            np.append(np.asarray(class_colours[cls], np.uint8), np.uint8(255))
        for f in faces:
            if f.glass:
                glass.append(f)
                continue
            groups.setdefault(name, []).append(f)
            colours.setdefault(name, []).append(_rgba(f.colour) if over is None else over)

    for o in world.floors:
        if (o.cls == "floor" and floor) or (o.cls == "ceiling" and ceiling):
            add(o.cls, o.faces)
    for o in world.walls:
        add("walls", o.faces if wall_height is None else _cut_walls(o.faces, wall_height))
    order = {c: i for i, c in enumerate((*CLASSES, CLUTTER))}
    for o in sorted(world.objects, key=lambda o: (order.get(o.cls, len(order)), o.id)):
        add(o.cls, o.faces, o.cls)
    if people_at is not None:
        for p in world.people(people_at):
            add("person", p.faces, "person")

    scene = trimesh.Scene()
    for name, faces in groups.items():
        scene.add_geometry(faces_mesh(faces, colours[name]), node_name=name, geom_name=name)
    if glass:
        scene.add_geometry(_glass_mesh(glass, glass_alpha), node_name=GLASS, geom_name=GLASS)
    scene.metadata["seed"] = int(world.seed)
    return scene


def world_glb(world: World, **kw) -> bytes:
    """`world_scene(world, **kw)` as binary glTF (what viser's `add_glb` takes)."""
    with io.BytesIO() as buf:
        world_scene(world, **kw).export(buf, file_type="glb")
        return buf.getvalue()


def check_export_path(path: str | Path) -> Path:
    """The path as a Path if a world can be exported there; ValueError saying why not (another
    extension than .glb, a folder, a missing parent folder)."""
    p = Path(path)
    if p.suffix.lower() not in EXPORT_SUFFIXES:
        raise ValueError(f"{str(p)!r} must end in {' or '.join(EXPORT_SUFFIXES)} (the world "
                         "exports as binary glTF)")
    if p.is_dir():
        raise ValueError(f"{str(p)!r} is a folder; give a file path ending in .glb")
    if not p.parent.is_dir():
        raise ValueError(f"folder {str(p.parent)!r} does not exist")
    return p


def export_world(world: World, path: str | Path, **kw) -> Path:
    """Write `world_scene(world, **kw)` as a .glb file (ValueError: see `check_export_path`)."""
    p = check_export_path(path)
    p.write_bytes(world_glb(world, **kw))
    return p
