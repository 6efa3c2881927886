"""Random material colours for the builders: paint, metal, dark trim, glass tint, wood.

Each builder draws its colours from the world's rng through these few samplers, so a seed fixes
every colour and the families stay plausible (metal greys, wood browns, faint blue-green glass)
while varying per instance: the detector must not learn a class from one colour.
"""

from __future__ import annotations

import numpy as np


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
