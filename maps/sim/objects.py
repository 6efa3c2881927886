"""The object catalogue: every builder and geometry primitive of the sim under one namespace.

World building, the dataset, the bench and the tests reach objects as `ob.escalator`,
`ob.Builder`, `ob.CLASSES`, `ob.TEX_PAINT`, ...; the code lives in single-job modules
(`shapes`: faces, objects, builder; `colours`: material samplers; `hazards`: the fixed hazard
classes; `furnishings`: furniture and clutter; `people`: walking people) and this module only
re-exports them, so those call sites and old imports keep working unchanged.
"""

from __future__ import annotations

from maps.sim.colours import any_colour, dark, glass_tint, hsv, metal, wood
from maps.sim.furnishings import clutter, furniture
from maps.sim.hazards import (
    display_cabinet,
    elevator,
    escalator,
    glass_door,
    moving_walkway,
    staircase_down,
    staircase_up,
)
from maps.sim.people import PersonLook, person
from maps.sim.shapes import (
    CLASSES,
    CLUTTER,
    TEX_CARDBOARD,
    TEX_CHECKER,
    TEX_FABRIC,
    TEX_GROOVES,
    TEX_METAL,
    TEX_PAINT,
    TEX_PLAIN,
    TEX_SPECKLE,
    TEX_TILES,
    TEX_WOOD,
    Builder,
    Face,
    SceneObject,
    face_normal,
    orient_closed,
)

__all__ = [
    "CLASSES", "CLUTTER", "TEX_CARDBOARD", "TEX_CHECKER", "TEX_FABRIC", "TEX_GROOVES",
    "TEX_METAL", "TEX_PAINT", "TEX_PLAIN", "TEX_SPECKLE", "TEX_TILES", "TEX_WOOD", "Builder",
    "Face", "PersonLook", "SceneObject", "any_colour", "clutter", "dark", "display_cabinet",
    "elevator", "escalator", "face_normal", "furniture", "glass_door", "glass_tint", "hsv",
    "metal", "moving_walkway", "orient_closed", "person", "staircase_down", "staircase_up",
    "wood",
]
