"""Ground truth from a rendered frame: per-object boxes with occlusion, and stixel rows.

Visible pixels of an object: where it is the surface the camera sees. For objects with glass
(glass doors, display cabinets, glass balustrades) that is the front-most id map `instances`
(the pane is what you see); for every other object it is `surface_ids`, so a person behind a
glass door still counts as visible through it.

Mask: exactly those visible pixels (`ObjectLabel.visible_mask`; the dataset stores it as the
box's RLE mask).

Box: the tight box of the visible pixels in pixel-edge coordinates, x1 = leftmost column,
x2 = rightmost column + 1 (same for y): a box exactly contains its pixels.

Occlusion fraction: 1 - visible / alone, where `alone` is the number of pixels the object's
faces cover when drawn with nothing else in the scene (inside the image: leaving the frame
is truncation, not occlusion). Level: low < 0.3 <= medium < 0.6 <= high.

Stixels (Macias-Garcia et al., "CNN Based Perception System for Collision Avoidance ... Stereo
Vision", StixelNet: "the nearest obstacle for every 20 pixels of width"): a pixel is an
obstacle if its id is anything but nothing (0), floor (1) or ceiling (2). In image column u the
contact row is the largest row v whose pixel is an obstacle while the pixel below it (v + 1)
is floor: where the lowest (nearest) obstacle stands on the floor; if the bottom image row is
already an obstacle, the contact is below the image and the row is H - 1. A stripe's row is
the largest contact row over its 20 columns (the nearest obstacle in the stripe), or None when
no column has one. Glass counts as an obstacle (the robot cannot drive through a glass door),
although the depth image sees through it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maps.sim.render import RawFrame, Renderer

FLOOR_ID, CEILING_ID = 1, 2
STRIPE = 20


def occlusion_level(fraction: float) -> str:
    if fraction < 0.3:
        return "low"
    if fraction < 0.6:
        return "medium"
    return "high"


@dataclass
class ObjectLabel:
    id: int
    cls: str
    box: tuple[int, int, int, int]  # x1, y1, x2, y2 pixel edges
    visible_px: int
    alone_px: int
    occlusion: float
    level: str
    glassy: bool = False  # its visible pixels are in `instances`, else in `surface_ids`

    def visible_mask(self, instances: np.ndarray, surface_ids: np.ndarray) -> np.ndarray:
        """The object's visible pixels (bool, image-sized) in the frame's id maps."""
        return (instances if self.glassy else surface_ids) == self.id

    def to_json(self) -> dict:
        return {"id": self.id, "class": self.cls, "box": list(self.box),
                "visible_px": self.visible_px, "alone_px": self.alone_px,
                "occlusion": round(self.occlusion, 4), "level": self.level}


def visible_map(raw: RawFrame, glassy: bool) -> np.ndarray:
    return raw.instances if glassy else raw.surface_ids


def label_objects(raw: RawFrame, renderer: Renderer, classes: dict[int, str],
                  glassy: set[int] | None = None) -> list[ObjectLabel]:
    """Boxes and occlusion for every object in `classes` with at least one visible pixel."""
    faces = raw.faces
    if glassy is None:
        glassy = set(np.unique(faces.inst[faces.glass]).tolist())
    top = int(max(classes, default=0)) + 1
    counts_s = np.bincount(raw.surface_ids.ravel(), minlength=top)
    counts_i = np.bincount(raw.instances.ravel(), minlength=top) if len(glassy) else counts_s
    # screen windows per instance from the faces actually drawn
    windows: dict[int, list[int]] = {}
    for k, (r0, r1, c0, c1) in raw.drawn_boxes.items():
        i = int(faces.inst[k])
        w = windows.get(i)
        windows[i] = [r0, r1, c0, c1] if w is None else [min(w[0], r0), max(w[1], r1),
                                                         min(w[2], c0), max(w[3], c1)]
    out = []
    for oid, cls in classes.items():
        if oid >= len(counts_s):
            continue
        g = oid in glassy
        n = int((counts_i if g else counts_s)[oid])
        if n == 0 or oid not in windows:
            continue
        r0, r1, c0, c1 = windows[oid]
        m = visible_map(raw, g)[r0:r1 + 1, c0:c1 + 1] == oid
        rr = np.nonzero(m.any(1))[0]
        cc = np.nonzero(m.any(0))[0]
        box = (c0 + int(cc[0]), r0 + int(rr[0]), c0 + int(cc[-1]) + 1, r0 + int(rr[-1]) + 1)
        idx = np.nonzero(faces.inst == oid)[0]
        alone, _ = renderer.coverage(faces, idx, raw.pose, raw.mount)
        alone = max(alone, n)
        occ = 1.0 - n / alone
        out.append(ObjectLabel(oid, cls, box, n, alone, occ, occlusion_level(occ), g))
    return out


def stixel_rows(ids: np.ndarray, stripe: int = STRIPE) -> list[int | None]:
    """Contact row per stripe from an id map (see the module docstring for the rule)."""
    h, w = ids.shape
    obst = ids > CEILING_ID
    floor = ids == FLOOR_ID
    contact = obst[:-1] & floor[1:]
    has = contact.any(0)
    last = (h - 2) - np.argmax(contact[::-1], axis=0)
    col = np.where(has, last, -1)
    col = np.where(obst[-1], h - 1, col)
    n = w // stripe
    best = col[:n * stripe].reshape(n, stripe).max(1)
    return [int(b) if b >= 0 else None for b in best]
