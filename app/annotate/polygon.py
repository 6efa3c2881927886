"""Polygon geometry for the Annotate editor's mask tool, as pure functions on rings.

A ring is the flat [x0, y0, x1, y1, ...] list labeling.masks stores (image pixels, closed
implicitly: the last vertex joins the first). These functions find the vertex or edge under the
pointer, move, insert and delete vertices, give a ring's extent, and carry a mask along when
its box is moved or resized; each returns new rings and never changes its arguments. The
stateful side (draft, proposal, active vertex, store writes) is app/annotate/masking.py.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from labeling.masks import polygons_of

Rings = list[list[float]]

VERTEX_GRAB_PX = 8.0  # a click or drag this close to a vertex takes that vertex
EDGE_GRAB_PX = 6.0  # a click this close to an edge (not near a vertex) inserts a vertex
MIN_RING = 3  # vertices a ring keeps at least
TRACE_TOLERANCE = 1.5  # px: a proposed mask's traced outline, simplified to few vertices


def points(ring: Sequence[float]) -> list[tuple[float, float]]:
    """A flat ring as (x, y) points."""
    return [(float(ring[i]), float(ring[i + 1])) for i in range(0, len(ring) - 1, 2)]


def flat(pts: Sequence[tuple[float, float]]) -> list[float]:
    """(x, y) points as a flat ring, rounded to 0.1 px as the editor stores coordinates."""
    return [round(float(c), 1) for p in pts for c in p]


def rings_of(mask: dict | None, height: int, width: int, tolerance: float = 0.5) -> Rings:
    """The editable rings of a stored mask (an RLE-only one, e.g. a model's, traced and
    simplified to `tolerance` px)."""
    if not mask:
        return []
    return [list(map(float, r)) for r in polygons_of(mask, height, width, tolerance)]


def nearest_vertex(rings: Rings, u: float, v: float, radius: float = VERTEX_GRAB_PX
                   ) -> tuple[int, int] | None:
    """(ring, vertex) of the vertex nearest (u, v) within `radius`, or None."""
    best, hit = radius, None
    for ri, ring in enumerate(rings):
        for vi, (x, y) in enumerate(points(ring)):
            d = math.hypot(x - u, y - v)
            if d <= best:
                best, hit = d, (ri, vi)
    return hit


def nearest_edge(rings: Rings, u: float, v: float, radius: float = EDGE_GRAB_PX
                 ) -> tuple[int, int, tuple[float, float]] | None:
    """(ring, i, foot) of the edge from vertex i to i + 1 nearest (u, v) within `radius`,
    with the foot of the perpendicular from (u, v) on it; None when no edge is that close."""
    best, hit = radius, None
    for ri, ring in enumerate(rings):
        pts = points(ring)
        for i, (x0, y0) in enumerate(pts):
            x1, y1 = pts[(i + 1) % len(pts)]
            dx, dy = x1 - x0, y1 - y0
            n2 = dx * dx + dy * dy
            t = 0.0 if n2 == 0 else min(max(((u - x0) * dx + (v - y0) * dy) / n2, 0.0), 1.0)
            fx, fy = x0 + t * dx, y0 + t * dy
            d = math.hypot(fx - u, fy - v)
            if d <= best:
                best, hit = d, (ri, i, (fx, fy))
    return hit


def move_vertex(rings: Rings, ri: int, vi: int, u: float, v: float) -> Rings:
    out = [list(r) for r in rings]
    out[ri][2 * vi], out[ri][2 * vi + 1] = round(float(u), 1), round(float(v), 1)
    return out


def insert_vertex(rings: Rings, ri: int, i: int, u: float, v: float) -> Rings:
    """A new vertex at (u, v) between vertex i and i + 1 of ring ri (it becomes vertex i + 1)."""
    out = [list(r) for r in rings]
    out[ri][2 * i + 2:2 * i + 2] = [round(float(u), 1), round(float(v), 1)]
    return out


def delete_vertex(rings: Rings, ri: int, vi: int) -> Rings | None:
    """Ring ri without vertex vi; None when that would leave it under MIN_RING vertices."""
    if len(rings[ri]) // 2 <= MIN_RING:
        return None
    out = [list(r) for r in rings]
    del out[ri][2 * vi:2 * vi + 2]
    return out


def extent(rings: Rings) -> tuple[float, float, float, float]:
    """The rings' bounding box (x1, y1, x2, y2): the box follows its polygon."""
    xs = [x for r in rings for x in r[0::2]]
    ys = [y for r in rings for y in r[1::2]]
    return min(xs), min(ys), max(xs), max(ys)


def area(ring: Sequence[float]) -> float:
    """A ring's enclosed area (shoelace, absolute)."""
    pts = points(ring)
    s = sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(pts, pts[1:] + pts[:1], strict=True))
    return abs(s) / 2.0


def refit(rings: Rings, old: Sequence[float], new: Sequence[float]) -> Rings:
    """The rings carried from box `old` to box `new` (x1, y1, x2, y2): shifted by a move,
    scaled about the fixed corner by a resize."""
    ox1, oy1, ox2, oy2 = map(float, old)
    nx1, ny1, nx2, ny2 = map(float, new)
    sx = (nx2 - nx1) / (ox2 - ox1) if ox2 > ox1 else 1.0
    sy = (ny2 - ny1) / (oy2 - oy1) if oy2 > oy1 else 1.0
    return [flat([(nx1 + (x - ox1) * sx, ny1 + (y - oy1) * sy) for x, y in points(r)])
            for r in rings]
