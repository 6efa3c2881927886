"""Contact sheets: sample frames with their boxes (class, occlusion level) and stixel rows.

A quick way to look at what the generator makes; `hazardnav synth preview` writes one PNG.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from maps.sim import objects as ob
from maps.sim.dataset import DatasetOptions, ViewPlanner, plan_frame
from maps.sim.labels import STRIPE
from maps.sim.sim import SimFrame, Simulator
from maps.sim.world import build_world

COLOURS = {  # RGB, the store's default class colours
    "escalator": (230, 25, 75), "moving_walkway": (245, 130, 49), "elevator": (255, 225, 25),
    "glass_door": (66, 212, 244), "staircase": (60, 180, 75), "display_cabinet": (145, 30, 180),
    "furniture": (169, 116, 79), "person": (240, 50, 230),
}


def draw_frame(frame: SimFrame, min_px: int = 40) -> np.ndarray:
    """RGB with boxes, labels and stixel ticks (red) drawn on a copy."""
    img = frame.rgb.copy()
    for o in frame.objects:
        if o.visible_px < min_px:
            continue
        x1, y1, x2, y2 = o.box
        col = COLOURS.get(o.cls, (255, 255, 255))
        cv2.rectangle(img, (x1, y1), (x2 - 1, y2 - 1), col, 2)
        text = f"{o.cls} {o.level[0]}{o.occlusion:.2f}"
        cv2.putText(img, text, (x1 + 2, max(12, y1 + 12)), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(img, text, (x1 + 2, max(12, y1 + 12)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, col,
                    1, cv2.LINE_AA)
    for k, row in enumerate(frame.stixels):
        if row is not None:
            cv2.line(img, (k * STRIPE + 2, row), (k * STRIPE + STRIPE - 3, row), (255, 0, 0), 2)
    return img


def depth_colour(depth: np.ndarray) -> np.ndarray:
    d = np.clip(depth.astype(np.float32) / 8000.0 * 255, 0, 255).astype(np.uint8)
    out = cv2.applyColorMap(255 - d, cv2.COLORMAP_JET)[..., ::-1].copy()
    out[depth == 0] = 0
    return out


def contact_sheet(seed: int, n: int = 16, *, cols: int = 4, scale: float = 0.5,
                  with_depth: bool = False) -> np.ndarray:
    """`n` planned frames from world `seed`, two per class (one low, one occluded)."""
    world = build_world(seed)
    sim = Simulator(world)
    planner = ViewPlanner(world)
    opts = DatasetOptions()
    tiles = []
    for i in range(n):
        rng = np.random.default_rng([seed, 999, i])
        cls = ob.CLASSES[i % len(ob.CLASSES)]
        level = ("low", "medium", "high")[(i // len(ob.CLASSES)) % 3]
        frame, _ = plan_frame(sim, planner, rng, cls, level, opts, i)
        tile = draw_frame(frame)
        if with_depth:
            tile = np.hstack([tile, depth_colour(frame.depth)])
        tiles.append(cv2.resize(tile, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA))
    h, w = tiles[0].shape[:2]
    rows = -(-len(tiles) // cols)
    sheet = np.zeros((rows * h, cols * w, 3), np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, cols)
        sheet[r * h:(r + 1) * h, c * w:(c + 1) * w] = t
    return sheet


def write_contact_sheet(seed: int, out: str | Path, n: int = 16, **kw) -> Path:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet = contact_sheet(seed, n, **kw)
    cv2.imwrite(str(out), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    return out
