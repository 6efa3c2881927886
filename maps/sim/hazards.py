"""Builders of the fixed hazards: escalator, stairs up and down, moving walkway, elevator doors,
glass door, glass display cabinet.

These are the building's own hazard classes, each a function (rng, id, x, y, yaw) ->
`SceneObject` whose sizes, step counts, materials and details (glass or bar balustrades, ajar
doors, one or two leaves) vary with the rng so every seed shows new instances. Local frame: x
along the object's length (travel direction for escalators, stairs, walkways; the outward
normal for wall-mounted objects), y across, z up; origin on the floor.
"""

from __future__ import annotations

import numpy as np

from maps.sim.colours import any_colour, dark, glass_tint, hsv, metal, wood
from maps.sim.shapes import (
    TEX_GROOVES,
    TEX_METAL,
    TEX_PAINT,
    TEX_PLAIN,
    TEX_SPECKLE,
    TEX_WOOD,
    Builder,
    SceneObject,
)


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
