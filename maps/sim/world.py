"""The simulated building: layout, hazards, walking people, occupancy grid, hazard list.

`build_world(seed)` is deterministic: the same seed gives the same floor plan, objects,
colours and people, so tests, datasets and demos can name a world by its seed.

Instance ids: 0 = nothing, 1 = floor, 2 = ceiling (and its light panels), 10.. = wall pieces,
1000.. = objects (hazards, furniture, clutter), 5000.. = people.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from maps.grid import OccupancyGrid
from maps.sim import objects as ob
from maps.sim.faces import FaceArrays, Lights, compile_faces
from maps.sim.layout import WALL_T, Layout, Rect, generate_layout

FLOOR_ID, CEILING_ID, WALL_ID0, OBJECT_ID0, PERSON_ID0 = 1, 2, 10, 1000, 5000
RESOLUTION = 0.05
ROBOT_RADIUS = 0.3


@dataclass
class Walker:
    """A person walking a closed loop of waypoints at constant speed, turning at corners."""

    id: int
    look: ob.PersonLook
    waypoints: np.ndarray  # (n, 2) loop
    speed: float  # m/s
    offset: float  # metres along the loop at t = 0

    def _segments(self):
        p = self.waypoints
        q = np.roll(p, -1, axis=0)
        seg = np.linalg.norm(q - p, axis=1)
        return p, q, seg, np.concatenate([[0.0], np.cumsum(seg)])

    def state(self, t: float) -> dict:
        """Position, heading, velocity and gait phase at time t (s)."""
        p, q, seg, cum = self._segments()
        total = cum[-1]
        s = (self.offset + self.speed * t) % total
        i = int(np.searchsorted(cum, s, side="right") - 1)
        i = min(i, len(seg) - 1)
        f = (s - cum[i]) / max(seg[i], 1e-9)
        pos = p[i] + f * (q[i] - p[i])
        d = (q[i] - p[i]) / max(seg[i], 1e-9)
        heading = float(np.arctan2(d[1], d[0]))
        # turn smoothly over the last 0.4 m of a segment towards the next one
        left = seg[i] - (s - cum[i])
        if left < 0.4:
            j = (i + 1) % len(seg)
            d2 = (q[j] - p[j]) / max(seg[j], 1e-9)
            h2 = float(np.arctan2(d2[1], d2[0]))
            dh = (h2 - heading + np.pi) % (2 * np.pi) - np.pi
            heading += dh * (1 - left / 0.4) * 0.5
        v = self.speed * d
        return {"id": self.id, "x": float(pos[0]), "y": float(pos[1]), "heading": heading,
                "vx": float(v[0]), "vy": float(v[1]), "phase": float(s / 0.7 * np.pi)}


@dataclass
class World:
    seed: int
    layout: Layout
    objects: list[ob.SceneObject]
    walls: list[ob.SceneObject]
    floors: list[ob.SceneObject]
    walkers: list[Walker]
    lights: Lights
    grid: OccupancyGrid
    _static: FaceArrays | None = field(default=None, repr=False)

    @property
    def hazards(self) -> list[ob.SceneObject]:
        return [o for o in self.objects if o.cls in ob.CLASSES]

    def object(self, obj_id: int) -> ob.SceneObject:
        for o in self.objects:
            if o.id == obj_id:
                return o
        raise KeyError(obj_id)

    def static_faces(self) -> FaceArrays:
        """Floor, ceiling, walls and objects compiled and lit once."""
        if self._static is None:
            pairs = [(f, o.id) for o in self.floors + self.walls + self.objects for f in o.faces]
            self._static = compile_faces(pairs, self.lights)
        return self._static

    def people(self, t: float) -> list[ob.SceneObject]:
        out = []
        for w in self.walkers:
            s = w.state(t)
            out.append(ob.person(w.look, w.id, s["x"], s["y"], s["heading"], s["phase"]))
        return out

    def people_faces(self, people: list[ob.SceneObject]) -> FaceArrays:
        return compile_faces([(f, p.id) for p in people for f in p.faces], self.lights)

    def classes_by_id(self) -> dict[int, str]:
        d = {o.id: o.cls for o in self.objects}
        d.update({w.id: "person" for w in self.walkers})
        return d

    def hazards_json(self) -> dict:
        return {
            "seed": self.seed,
            "frame": "map",
            "units": "metres, radians",
            "building": {"width": self.layout.width, "height": self.layout.height,
                         "ceiling": self.layout.ceiling},
            "hazards": [o.to_json() for o in self.objects if o.cls in ob.CLASSES],
            "clutter": [o.to_json() for o in self.objects if o.cls == ob.CLUTTER],
            "people": [{"id": w.id, "waypoints": np.round(w.waypoints, 3).tolist(),
                        "speed": w.speed} for w in self.walkers],
        }

    def free_mask(self, radius: float = ROBOT_RADIUS) -> np.ndarray:
        """Cells where a robot of `radius` centred there touches no occupied/unknown cell."""
        free = (self.grid.data == 0).astype(np.uint8)
        dist = cv2.distanceTransform(free, cv2.DIST_L2, 5) * self.grid.resolution
        return dist > radius + self.grid.resolution

    def write(self, out_dir: str | Path) -> dict[str, Path]:
        """map.yaml + map.pgm (ROS map_server) and hazards.json into out_dir."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        yaml_path = out / "map.yaml"
        write_map(self.grid, yaml_path)
        hz = out / "hazards.json"
        hz.write_text(json.dumps(self.hazards_json(), indent=1))
        return {"yaml": yaml_path, "image": out / "map.pgm", "hazards": hz}


def write_map(grid: OccupancyGrid, yaml_path: Path) -> None:
    """ROS map_server PGM + YAML; through maps.mapserver when present (the shared writer)."""
    try:
        from maps.mapserver import save_map

        save_map(grid, yaml_path, free_thresh=0.196, occupied_thresh=0.65)
        return
    except (ImportError, AttributeError, TypeError):
        pass
    img = np.full(grid.data.shape, 205, np.uint8)
    img[grid.data == 0] = 254
    img[grid.data >= 65] = 0
    img = img[::-1]
    pgm = yaml_path.with_suffix(".pgm")
    with open(pgm, "wb") as f:
        f.write(f"P5\n{img.shape[1]} {img.shape[0]}\n255\n".encode())
        f.write(img.tobytes())
    ox, oy, yaw = grid.origin
    yaml_path.write_text(
        f"image: {pgm.name}\nresolution: {grid.resolution}\norigin: [{ox}, {oy}, {yaw}]\n"
        f"negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n")


# --- building ---------------------------------------------------------------------------------


class _GridPainter:
    """Footprints into a cell mask, conservatively (every cell a polygon touches is marked)."""

    def __init__(self, lay: Layout, res: float = RESOLUTION, pad: float = 1.0) -> None:
        self.res = res
        self.origin = (-pad, -pad)
        self.h = int(np.ceil((lay.height + 2 * pad) / res))
        self.w = int(np.ceil((lay.width + 2 * pad) / res))

    def cells(self, poly: np.ndarray) -> np.ndarray:
        """Polygon vertices (n, 2) metres -> cv2 pixel coords (col, row), fixed point 4 bits."""
        c = (poly[:, 0] - self.origin[0]) / self.res - 0.5
        r = (poly[:, 1] - self.origin[1]) / self.res - 0.5
        return np.round(np.column_stack([c, r]) * 16).astype(np.int32)

    def _window(self, poly: np.ndarray, margin: float):
        c = (poly[:, 0] - self.origin[0]) / self.res
        r = (poly[:, 1] - self.origin[1]) / self.res
        m = int(np.ceil(margin / self.res)) + 3
        c0, r0 = int(np.floor(c.min())) - m, int(np.floor(r.min())) - m
        c1, r1 = int(np.ceil(c.max())) + m, int(np.ceil(r.max())) + m
        return c0, r0, c1, r1

    def _local(self, poly: np.ndarray, margin: float, c0: int, r0: int, c1: int, r1: int,
               extra: float = 0.0) -> np.ndarray:
        sub = np.zeros((r1 - r0 + 1, c1 - c0 + 1), np.uint8)
        shifted = poly - np.array([c0 * self.res, r0 * self.res])
        cv2.fillConvexPoly(sub, self.cells(shifted), 1, lineType=cv2.LINE_8, shift=4)
        k = 1 + 2 * int(np.ceil(margin / self.res + extra))
        if k > 1:
            sub = cv2.dilate(sub, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
        return sub

    def paint(self, mask: np.ndarray, poly: np.ndarray, margin: float = 0.0) -> None:
        """Mark the polygon grown by `margin` plus one cell (conservative coverage)."""
        c0, r0, c1, r1 = self._window(poly, margin)
        sub = self._local(poly, margin, c0, r0, c1, r1, extra=0.75)
        cc0, rr0 = max(c0, 0), max(r0, 0)
        cc1, rr1 = min(c1, self.w - 1), min(r1, self.h - 1)
        mask[rr0:rr1 + 1, cc0:cc1 + 1] |= sub[rr0 - r0:rr1 - r0 + 1, cc0 - c0:cc1 - c0 + 1]

    def local_overlap(self, mask: np.ndarray, poly: np.ndarray, margin: float) -> bool:
        c0, r0, c1, r1 = self._window(poly, margin)
        if c0 < 0 or r0 < 0 or c1 >= self.w or r1 >= self.h:
            return True
        sub = self._local(poly, margin, c0, r0, c1, r1)
        return bool((sub & mask[r0:r1 + 1, c0:c1 + 1]).any())


def _rect_poly(r: Rect) -> np.ndarray:
    return np.array([(r.x0, r.y0), (r.x1, r.y0), (r.x1, r.y1), (r.x0, r.y1)], float)


def _floor_pieces(r: Rect, cutouts: list[tuple[float, float, float, float]]) -> list[Rect]:
    """Rect minus axis-aligned holes as a few rects (grid decomposition, merged along x)."""
    holes = [c for c in cutouts if c[0] < r.x1 and c[1] > r.x0 and c[2] < r.y1 and c[3] > r.y0]
    if not holes:
        return [r]
    xs = sorted({r.x0, r.x1, *[min(max(c[0], r.x0), r.x1) for c in holes],
                 *[min(max(c[1], r.x0), r.x1) for c in holes]})
    ys = sorted({r.y0, r.y1, *[min(max(c[2], r.y0), r.y1) for c in holes],
                 *[min(max(c[3], r.y0), r.y1) for c in holes]})
    out = []
    for j in range(len(ys) - 1):
        run = None
        for i in range(len(xs) - 1):
            cx, cy = (xs[i] + xs[i + 1]) / 2, (ys[j] + ys[j + 1]) / 2
            inside = any(c[0] < cx < c[1] and c[2] < cy < c[3] for c in holes)
            if not inside:
                run = (run[0], xs[i + 1]) if run else (xs[i], xs[i + 1])
            elif run:
                out.append(Rect(run[0], ys[j], run[1], ys[j + 1]))
                run = None
        if run:
            out.append(Rect(run[0], ys[j], run[1], ys[j + 1]))
    return out


def build_world(seed: int, *, n_people: int | None = None) -> World:
    """A building for `seed`: every hazard class at least once (hall), furnished rooms,
    glass doors in doorways, clutter, walking people."""
    rng = np.random.default_rng(seed)
    lay = generate_layout(rng)
    gp = _GridPainter(lay)
    walls_mask = np.zeros((gp.h, gp.w), np.uint8)
    reserved = np.zeros((gp.h, gp.w), np.uint8)
    inside = np.zeros((gp.h, gp.w), np.uint8)
    gp.paint(inside, _rect_poly(Rect(0, 0, lay.width, lay.height)))

    palette = [ob.any_colour(rng, (0.0, 0.25), (0.55, 0.95)) for _ in range(3)]
    walls = []
    for i, wl in enumerate(lay.walls):
        b = ob.Builder()
        r = wl.rect
        b.box((r.x0, r.y0, wl.z0), (r.x1, r.y1, wl.z1), palette[i % 3], ob.TEX_PAINT,
              tex_scale=1.5)
        walls.append(b.place(WALL_ID0 + i, "wall", 0.0, 0.0, 0.0, (r.w, r.h, wl.z1 - wl.z0)))
        if wl.z0 < 1.5:
            gp.paint(walls_mask, _rect_poly(r))
    reserved |= walls_mask
    for d in lay.doors:  # keep doorways passable
        clear = 1.2
        if d.axis == "x":
            poly = _rect_poly(Rect(d.x - d.width / 2, d.y - clear, d.x + d.width / 2, d.y + clear))
        else:
            poly = _rect_poly(Rect(d.x - clear, d.y - d.width / 2, d.x + clear, d.y + d.width / 2))
        gp.paint(reserved, poly)

    objects: list[ob.SceneObject] = []
    next_id = [OBJECT_ID0]

    def try_place(make, region: Rect, margin: float, yaws=None, builds: int = 3,
                  tries: int = 25, reserve_margin: float | None = None, **kw):
        """Build the object once per yaw at the origin, then try positions by moving it."""
        for _ in range(builds):
            yaw = float(rng.choice(yaws)) if yaws is not None else float(rng.uniform(-np.pi,
                                                                                    np.pi))
            proto = make(rng, next_id[0], 0.0, 0.0, yaw, **kw)
            for _ in range(tries):
                x = float(rng.uniform(region.x0, region.x1))
                y = float(rng.uniform(region.y0, region.y1))
                feet = [p + (x, y) for p in proto.footprints]
                if any(p[:, 0].min() < region.x0 or p[:, 0].max() > region.x1
                       or p[:, 1].min() < region.y0 or p[:, 1].max() > region.y1
                       or gp.local_overlap(reserved, p, margin) for p in feet):
                    continue
                obj = proto.moved(x, y)
                for p in obj.footprints:
                    gp.paint(reserved, p, margin if reserve_margin is None else reserve_margin)
                objects.append(obj)
                next_id[0] += 1
                return obj
        return None

    right = [0.0, np.pi / 2, np.pi, -np.pi / 2]
    hall = lay.room("hall")[0].rect.shrink(WALL_T / 2 + 0.05)
    ceiling = lay.ceiling
    try_place(ob.escalator, hall, 0.9, right, ceiling=ceiling)
    try_place(ob.staircase_down, hall, 0.9, right)
    try_place(ob.staircase_up, hall, 0.9, right, ceiling=ceiling)
    try_place(ob.moving_walkway, hall, 0.9, right)
    if rng.random() < 0.5:
        try_place(ob.escalator, hall, 0.9, right, ceiling=ceiling)
    for _ in range(int(rng.integers(2, 4))):
        try_place(ob.display_cabinet, hall, 0.7, right)
    for _ in range(int(rng.integers(3, 6))):
        try_place(ob.furniture, hall, 0.7)
    for _ in range(int(rng.integers(3, 6))):
        try_place(ob.clutter, hall, 0.6)

    # elevators on the hall's walls: local +x faces into the hall from a wall surface
    def place_elevator(region: Rect) -> None:
        t2 = 0.0
        sides = [("w", 0.0), ("e", np.pi), ("s", np.pi / 2), ("n", -np.pi / 2)]
        order = rng.permutation(len(sides))
        for k in order:
            side, yaw = sides[k]
            span = region.h if side in ("w", "e") else region.w
            if span < 2.6:
                continue
            for _ in range(15):
                if side in ("w", "e"):
                    y = float(rng.uniform(region.y0 + 1.2, region.y1 - 1.2))
                    x = region.x0 + t2 if side == "w" else region.x1 - t2
                else:
                    x = float(rng.uniform(region.x0 + 1.2, region.x1 - 1.2))
                    y = region.y0 + t2 if side == "s" else region.y1 - t2
                c, s = np.cos(yaw), np.sin(yaw)
                ww = 1.3
                front = np.array([(0.15, -ww), (1.6, -ww), (1.6, ww), (0.15, ww)]) @ \
                    np.array([[c, -s], [s, c]]).T + (x, y)
                if gp.local_overlap(reserved, front, 0.05):
                    continue
                obj = ob.elevator(rng, next_id[0], x, y, yaw)
                gp.paint(reserved, front)
                for p in obj.footprints:
                    gp.paint(reserved, p)
                objects.append(obj)
                next_id[0] += 1
                return True
        return False

    hall_inner = lay.room("hall")[0].rect.shrink(WALL_T / 2)
    placed = place_elevator(hall_inner)
    if rng.random() < 0.6:
        placed = place_elevator(hall_inner) or placed
    # every class at least once: fall back to the corridor and the rooms
    for room in lay.room("corridor") + lay.room("room"):
        if placed:
            break
        placed = place_elevator(room.rect.shrink(WALL_T / 2))
    if not any(o.cls == "moving_walkway" for o in objects):
        for region, margin in [(hall, 0.6)] + [(r.rect.shrink(WALL_T / 2 + 0.05), 0.5)
                                                for r in lay.room("room")]:
            if try_place(ob.moving_walkway, region, margin, right) is not None:
                break
    corridor = lay.room("corridor")[0].rect
    for _ in range(int(rng.integers(1, 4))):
        try_place(ob.clutter, corridor.shrink(WALL_T / 2 + 0.05), 0.3, reserve_margin=0.9)
    for room in lay.room("room"):
        inner = room.rect.shrink(WALL_T / 2 + 0.05)
        for _ in range(int(rng.integers(2, 5))):
            try_place(ob.furniture, inner, 0.6)
        if rng.random() < 0.35:
            try_place(ob.display_cabinet, inner, 0.6, right)
        for _ in range(int(rng.integers(1, 4))):
            try_place(ob.clutter, inner, 0.5)
        if rng.random() < 0.25:
            place_elevator(room.rect.shrink(WALL_T / 2))
    for d in lay.doors:
        if d.glass:
            yaw = -np.pi / 2 if d.axis == "x" else 0.0
            objects.append(ob.glass_door(rng, next_id[0], d.x, d.y, yaw, width=d.width))
            next_id[0] += 1

    # floors per room (minus pits), ceiling, ceiling light panels
    cutouts = [c for o in objects for c in o.cutouts]
    floors = []
    fb = ob.Builder()
    for room in lay.rooms:
        col = ob.any_colour(rng, (0.0, 0.35), (0.35, 0.85))
        tex = int(rng.choice([ob.TEX_TILES, ob.TEX_SPECKLE, ob.TEX_TILES, ob.TEX_WOOD]))
        scale = float(rng.uniform(0.5, 1.2))
        rr = room.rect
        grown = Rect(rr.x0 - WALL_T, rr.y0 - WALL_T, rr.x1 + WALL_T, rr.y1 + WALL_T)
        for piece in _floor_pieces(grown, cutouts):
            fb.quad([(piece.x0, piece.y0, 0.0), (piece.x1, piece.y0, 0.0),
                     (piece.x1, piece.y1, 0.0), (piece.x0, piece.y1, 0.0)], col, tex,
                    outward=(0, 0, 1), tex_scale=scale)
    floors.append(fb.place(FLOOR_ID, "floor", 0.0, 0.0, 0.0, (lay.width, lay.height, 0.0)))
    cb = ob.Builder()
    pad = 1.0
    cb.quad([(-pad, -pad, ceiling), (lay.width + pad, -pad, ceiling),
             (lay.width + pad, lay.height + pad, ceiling), (-pad, lay.height + pad, ceiling)],
            ob.any_colour(rng, (0.0, 0.1), (0.75, 0.95)), ob.TEX_PAINT, outward=(0, 0, -1),
            tex_scale=2.0)
    light_pts = []
    for lx in np.arange(2.0, lay.width - 1.0, 4.0):
        for ly in np.arange(2.0, lay.height - 1.0, 4.0):
            z = ceiling - 0.01
            cb.quad([(lx - 0.3, ly - 0.3, z), (lx + 0.3, ly - 0.3, z), (lx + 0.3, ly + 0.3, z),
                     (lx - 0.3, ly + 0.3, z)], (1.6, 1.6, 1.55), outward=(0, 0, -1))
            light_pts.append((lx, ly, ceiling - 0.3))
    floors.append(cb.place(CEILING_ID, "ceiling", 0.0, 0.0, 0.0, (lay.width, lay.height, 0.0)))
    lights = Lights(points=np.array(light_pts, float), ambient=float(rng.uniform(0.35, 0.5)))

    # occupancy: inside free, walls and every object footprint occupied, outside unknown
    occ = walls_mask.copy()
    for o in objects:
        for p in o.footprints:
            gp.paint(occ, p)
    data = np.full((gp.h, gp.w), -1, np.int8)
    data[inside.astype(bool)] = 0
    data[occ.astype(bool)] = 100
    grid = OccupancyGrid(data, RESOLUTION, (gp.origin[0], gp.origin[1], 0.0))

    world = World(seed, lay, objects, walls, floors, [], lights, grid)
    world.walkers = _walkers(world, rng, n_people)
    return world


def _segment_clear(clear: np.ndarray, grid: OccupancyGrid, a: np.ndarray, b: np.ndarray) -> bool:
    n = int(np.linalg.norm(b - a) / 0.05) + 2
    pts = a[None, :] + np.linspace(0, 1, n)[:, None] * (b - a)[None, :]
    r, c = grid.world_to_cell(pts[:, 0], pts[:, 1])
    ok = grid.inside(r, c)
    return bool(ok.all() and clear[r, c].all())


def _walkers(world: World, rng: np.random.Generator, n: int | None) -> list[Walker]:
    grid = world.grid
    free = (grid.data == 0).astype(np.uint8)
    clear = cv2.distanceTransform(free, cv2.DIST_L2, 5) * grid.resolution > 0.4
    n = int(rng.integers(4, 9)) if n is None else n
    regions = [r for r in world.layout.rooms if r.kind in ("hall", "corridor")]
    regions += [r for r in world.layout.rooms if r.kind == "room"]
    out = []
    for i in range(n):
        region = regions[0] if i % 3 != 2 else regions[int(rng.integers(0, len(regions)))]
        rect = region.rect.shrink(0.6)
        for _ in range(30):
            k = int(rng.integers(2, 5))
            pts = np.column_stack([rng.uniform(rect.x0, rect.x1, k),
                                   rng.uniform(rect.y0, rect.y1, k)])
            ok = all(_segment_clear(clear, grid, pts[j], pts[(j + 1) % k]) for j in range(k))
            ok = ok and float(np.linalg.norm(pts - np.roll(pts, -1, 0), axis=1).min()) > 1.0
            if ok:
                out.append(Walker(PERSON_ID0 + i, ob.PersonLook.random(rng), pts,
                                  float(rng.uniform(0.7, 1.5)), float(rng.uniform(0, 10))))
                break
    return out
