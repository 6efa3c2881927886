"""Scene node names and where each page lives in the 3D scene.

The pages share one viser scene, so each has its own region: the Live map sits at the world
origin (z up, metres), the Annotate and Review image planes stand upright far away along +x,
facing a camera at -y. A page "shows itself" by moving the camera to its region, which works
without any tab-change event (viser 1.1 has none).
"""

from __future__ import annotations

from typing import Any

import numpy as np

# World units per image pixel on the image planes (640 px -> 6.4 units).
PX = 0.01

ANNOTATE_ORIGIN = np.array([1000.0, 0.0, 0.0])
REVIEW_ORIGIN = np.array([2000.0, 0.0, 0.0])

ANNOTATE = "/annotate"
# The picture and its depth overlay hang under one pointer-handling parent: viser outlines a
# hovered clickable mesh (a 10-px yellow hull that, on a flat picture, washed it yellow and
# looked shifted); a parent without a mesh of its own takes the children's clicks and drags
# with no outline drawn.
ANNOTATE_PLANE = "/annotate/plane"
ANNOTATE_IMAGE = "/annotate/plane/image"
ANNOTATE_DEPTH = "/annotate/plane/depth"
ANNOTATE_BOXES = "/annotate/boxes"
ANNOTATE_SELECTED = "/annotate/selected"
ANNOTATE_PENDING = "/annotate/pending"
ANNOTATE_MASKS = "/annotate/masks"  # translucent fills, an RGBA picture just over the image
ANNOTATE_MASK_LINES = "/annotate/mask_lines"
ANNOTATE_POLYGON = "/annotate/polygon"  # the draft, the edited polygon or a proposal
ANNOTATE_VERTICES = "/annotate/vertices"
ANNOTATE_SUGGESTIONS = "/annotate/suggestions"  # dashed outlines of the model's suggestions
ANNOTATE_SUGGESTION_FILL = "/annotate/suggestion_fill"  # their translucent fills (RGBA)
ANNOTATE_SUGGESTION_SELECTED = "/annotate/suggestion_selected"
ANNOTATE_LABELS = "/annotate/labels"  # class (and score) labels: /annotate/labels/<n>
ANNOTATE_STIXEL_GUIDES = "/annotate/stixel_guides"
ANNOTATE_STIXELS = "/annotate/stixels"
ANNOTATE_MODEL_STIXELS = "/annotate/model_stixels"

REVIEW = "/review"
REVIEW_IMAGE = "/review/image"
REVIEW_BOXES = "/review/boxes"
REVIEW_MASKS = "/review/masks"
MAX_LABELS = 60  # text labels on a picture (DOM elements: a few dozen at most)
REVIEW_LABELS = "/review/labels"  # each item's kind, class and score: /review/labels/<n>
REVIEW_SELECTED = "/review/selected"

LIVE = "/live"
LIVE_MAP = "/live/map"
LIVE_ROBOT = "/live/robot"
LIVE_HEADING = "/live/robot/heading"
LIVE_TRAIL = "/live/trail"
LIVE_PATH = "/live/path"
LIVE_HAZARDS = "/live/hazards"
LIVE_GOAL = "/live/goal"
LIVE_FRUSTUM = "/live/frustum"
LIVE_STIXELS = "/live/stixel_points"

# The plane stands upright: image x -> world +x, image up -> world +z, facing -y. viser draws
# an image in its node's frame OpenCV-style (x right, y DOWN: the top row at local -y), so the
# node is turned -90 degrees about x (local y -> world -z). +90 degrees drew every picture upside
# down under boxes and clicks that were right side up (tests/test_ui_orientation.py).
PLANE_WXYZ = (float(np.cos(-np.pi / 4)), float(np.sin(-np.pi / 4)), 0.0, 0.0)
PLANE_FOV = np.deg2rad(30.0)


def pixel_to_world(origin: np.ndarray, width: int, height: int, u, v) -> np.ndarray:
    """Image pixel (u right, v down) -> world point on an image plane centred at `origin`."""
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    x = origin[0] + (u - width / 2.0) * PX
    z = origin[2] + (height / 2.0 - v) * PX
    y = np.full_like(x, origin[1])
    return np.stack([x, y, z], axis=-1)


def world_to_pixel(origin: np.ndarray, width: int, height: int, point) -> tuple[float, float]:
    """World point on (or near) an image plane -> image pixel (u, v)."""
    p = np.asarray(point, dtype=float)
    u = (p[0] - origin[0]) / PX + width / 2.0
    v = height / 2.0 - (p[2] - origin[2]) / PX
    return float(u), float(v)


def ray_to_pixel(origin: np.ndarray, width: int, height: int, ray_origin, ray_direction):
    """Intersect a click ray with the plane y = origin.y; None when parallel or behind."""
    o = np.asarray(ray_origin, dtype=float)
    d = np.asarray(ray_direction, dtype=float)
    if abs(d[1]) < 1e-9:
        return None
    t = (origin[1] - o[1]) / d[1]
    if t <= 0:
        return None
    return world_to_pixel(origin, width, height, o + t * d)


def plane_camera(origin: np.ndarray, width: int, height: int, fov: float = PLANE_FOV):
    """Camera (position, look_at, up) that frames a width x height image plane head-on.

    The view is shifted so the image sits left of centre, clear of viser's control panel on
    the right of the canvas.
    """
    half_h = max(height, width * 0.75) * PX / 2.0 * 1.5
    dist = half_h / np.tan(fov / 2.0)
    shift = np.array([0.23 * width * PX, 0.0, 0.0])
    look = origin + shift
    pos = origin + shift + np.array([0.0, -dist, 0.0])
    return pos, look, np.array([0.0, 0.0, 1.0])


def project_to_screen(position, look_at, up, fov: float, width: int, height: int, point
                      ) -> tuple[float, float]:
    """World point -> canvas pixel for a viser (perspective) camera; tests use it to click."""
    pos = np.asarray(position, float)
    f = np.asarray(look_at, float) - pos
    f /= np.linalg.norm(f)
    r = np.cross(f, np.asarray(up, float))
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    d = np.asarray(point, float) - pos
    x, y, z = d @ r, d @ u, d @ f
    focal = (height / 2.0) / np.tan(fov / 2.0)
    return float(width / 2.0 + focal * x / z), float(height / 2.0 - focal * y / z)


def place_labels(scene: Any, root: str, origin: np.ndarray, width: int, height: int,
                 handles: dict[int, Any], want: list[tuple[float, float, str]]) -> None:
    """Text labels just above image pixels (u, v) of the picture at `origin`, as nodes
    ROOT/0, ROOT/1, ... (each page has its own root); `handles` (label number -> handle) is
    updated in place and labels past the end of `want` are removed. The caller skips the
    call when nothing changed: every label is re-sent."""
    for k, (u, v, text) in enumerate(want):
        p = pixel_to_world(origin, width, height, np.array([u]), np.array([v]))[0]
        handles[k] = scene.add_label(f"{root}/{k}", text,
                                     position=(float(p[0]), float(p[1]) - 0.006, float(p[2])),
                                     anchor="bottom-left", font_screen_scale=0.8)
    for k in [k for k in handles if k >= len(want)]:
        handles.pop(k).remove()
