"""Builders of what stands on the floor besides the fixed hazards: furniture and clutter.

Furniture (sofa, table, desk, shelf, bench, armchair, chair, planter) is a hazard class the
detector must find; clutter (cardboard boxes, bins, cones) is an obstacle with no class, drawn
and mapped but never labelled, so the detector also sees objects it must not box. Both follow
the builders' convention (rng, id, x, y, yaw, kind) -> `SceneObject`.
"""

from __future__ import annotations

import numpy as np

from maps.sim.colours import any_colour, dark, hsv, metal, wood
from maps.sim.shapes import (
    CLUTTER,
    TEX_CARDBOARD,
    TEX_FABRIC,
    TEX_PLAIN,
    TEX_SPECKLE,
    TEX_WOOD,
    Builder,
    SceneObject,
)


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
