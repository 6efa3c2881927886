"""Walking people as boxes: a look that stays fixed per person and a pose-and-gait builder.

People are the one dynamic class: the world keeps each walker's `PersonLook` (height,
shoulders, clothes) and rebuilds the body every frame at its position, heading and gait phase,
so legs and arms swing while the clothes stay the same person.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maps.sim.colours import any_colour, hsv
from maps.sim.shapes import TEX_CHECKER, TEX_FABRIC, TEX_PLAIN, Builder, SceneObject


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
