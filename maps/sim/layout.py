"""Procedural floor plans: a hall (atrium) beside a corridor with rooms on both sides.

The plan is drawn in a canonical frame (hall on the west, corridor running east) and then
mirrored / transposed by the seed, so different seeds give differently shaped and oriented
buildings. Walls are axis-aligned centre-line segments with a thickness; doorways are gaps in
them with a lintel above, and some doorways get glass doors later (maps/sim/world.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

WALL_T = 0.15
DOOR_H = 2.1


@dataclass(frozen=True)
class Rect:
    x0: float
    y0: float
    x1: float
    y1: float

    def shrink(self, m: float) -> Rect:
        return Rect(self.x0 + m, self.y0 + m, self.x1 - m, self.y1 - m)

    @property
    def w(self) -> float:
        return self.x1 - self.x0

    @property
    def h(self) -> float:
        return self.y1 - self.y0


@dataclass(frozen=True)
class Room:
    name: str
    kind: str  # "hall" | "corridor" | "room"
    rect: Rect


@dataclass(frozen=True)
class Door:
    """A doorway: centre, width, and the axis its wall runs along ('x' or 'y')."""

    x: float
    y: float
    width: float
    axis: str
    glass: bool = False


@dataclass(frozen=True)
class Wall:
    """A wall piece as a box: footprint rect (already thick), z range."""

    rect: Rect
    z0: float
    z1: float


@dataclass
class Layout:
    width: float
    height: float
    ceiling: float
    rooms: list[Room] = field(default_factory=list)
    doors: list[Door] = field(default_factory=list)
    walls: list[Wall] = field(default_factory=list)
    wall_lines: list[tuple[float, float, float, float]] = field(default_factory=list)

    def room(self, kind: str) -> list[Room]:
        return [r for r in self.rooms if r.kind == kind]


def _wall_with_doors(x0, y0, x1, y1, doors: list[Door], ceiling: float) -> list[Wall]:
    """Boxes for one axis-aligned wall line minus its doorways (plus lintels over them)."""
    horizontal = abs(y1 - y0) < 1e-9
    a0, a1 = (min(x0, x1), max(x0, x1)) if horizontal else (min(y0, y1), max(y0, y1))
    fixed = y0 if horizontal else x0
    gaps = sorted(((d.x if horizontal else d.y) - d.width / 2,
                   (d.x if horizontal else d.y) + d.width / 2) for d in doors)
    out = []
    t = WALL_T / 2

    def rect(p, q):
        return (Rect(p, fixed - t, q, fixed + t) if horizontal else Rect(fixed - t, p, fixed + t, q))

    cur = a0 - t
    for g0, g1 in gaps:
        if g0 > cur:
            out.append(Wall(rect(cur, g0), 0.0, ceiling))
        out.append(Wall(rect(g0, g1), DOOR_H, ceiling))
        cur = g1
    end = a1 + t
    if end > cur:
        out.append(Wall(rect(cur, end), 0.0, ceiling))
    return out


def generate_layout(rng: np.random.Generator) -> Layout:
    """A building of 26-36 x 18-26 m: hall, corridor, 4-10 rooms; mirrored by the seed."""
    big_w = float(rng.uniform(26, 36))
    big_h = float(rng.uniform(18, 26))
    ceiling = 3.0
    hall_w = float(rng.uniform(11, 15))
    cw = float(rng.uniform(2.4, 3.4))
    yc = float(rng.uniform(0.35, 0.5) * big_h)
    rooms = [Room("hall", "hall", Rect(0, 0, hall_w, big_h)),
             Room("corridor", "corridor", Rect(hall_w, yc, big_w, yc + cw))]
    doors: list[Door] = []
    lines: list[tuple[float, float, float, float, list[Door]]] = []
    # hall <-> corridor: a glass double door in a wall across the corridor mouth (or open)
    mouth_w = min(float(rng.uniform(1.6, 2.0)), cw - 0.4)
    mouth = Door(hall_w, yc + cw / 2, mouth_w, "y", glass=bool(rng.random() < 0.75))
    doors.append(mouth)
    lines.append((hall_w, 0.0, hall_w, big_h, [mouth]))
    south, north = [], []
    for y_lo, y_hi, bucket, wall_y in ((0.0, yc, south, yc), (yc + cw, big_h, north, yc + cw)):
        x = hall_w
        k = 0
        while x < big_w - 2.5:
            rw = float(rng.uniform(4.0, 7.0))
            x_end = min(x + rw, big_w)
            if big_w - x_end < 3.0:
                x_end = big_w
            name = f"room_{'s' if bucket is south else 'n'}{k}"
            rooms.append(Room(name, "room", Rect(x, y_lo, x_end, y_hi)))
            dw = float(rng.uniform(0.9, 1.4))
            dx = float(rng.uniform(x + dw / 2 + 0.4, x_end - dw / 2 - 0.4))
            d = Door(dx, wall_y, dw, "x", glass=bool(rng.random() < 0.5))
            doors.append(d)
            bucket.append(d)
            if x_end < big_w:
                lines.append((x_end, y_lo, x_end, y_hi, []))
            x = x_end
            k += 1
    lines.append((hall_w, yc, big_w, yc, south))
    lines.append((hall_w, yc + cw, big_w, yc + cw, north))
    lines += [(0, 0, big_w, 0, []), (0, big_h, big_w, big_h, []), (0, 0, 0, big_h, []),
              (big_w, 0, big_w, big_h, [])]
    lay = Layout(big_w, big_h, ceiling, rooms, doors)
    for x0, y0, x1, y1, ds in lines:
        lay.walls += _wall_with_doors(x0, y0, x1, y1, ds, ceiling)
        lay.wall_lines.append((x0, y0, x1, y1))
    return _transform(lay, mirror_x=bool(rng.random() < 0.5), mirror_y=bool(rng.random() < 0.5),
                      transpose=bool(rng.random() < 0.5))


def _transform(lay: Layout, *, mirror_x: bool, mirror_y: bool, transpose: bool) -> Layout:
    w, h = lay.width, lay.height

    def pt(x: float, y: float) -> tuple[float, float]:
        if mirror_x:
            x = w - x
        if mirror_y:
            y = h - y
        return (y, x) if transpose else (x, y)

    def rect(r: Rect) -> Rect:
        ax, ay = pt(r.x0, r.y0)
        bx, by = pt(r.x1, r.y1)
        return Rect(min(ax, bx), min(ay, by), max(ax, bx), max(ay, by))

    out = Layout(h if transpose else w, w if transpose else h, lay.ceiling)
    out.rooms = [Room(r.name, r.kind, rect(r.rect)) for r in lay.rooms]
    for d in lay.doors:
        x, y = pt(d.x, d.y)
        axis = d.axis if not transpose else ("y" if d.axis == "x" else "x")
        out.doors.append(Door(x, y, d.width, axis, d.glass))
    out.walls = [Wall(rect(wl.rect), wl.z0, wl.z1) for wl in lay.walls]
    for x0, y0, x1, y1 in lay.wall_lines:
        a, b = pt(x0, y0), pt(x1, y1)
        out.wall_lines.append((a[0], a[1], b[0], b[1]))
    return out
