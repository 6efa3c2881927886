"""Annotate's view of the picture: framing it (Show image, F) and zooming (Zoom in / out, I, O).

viser's own camera controls orbit on a drag, which turns the picture away from the viewer;
these move the camera head-on to the picture's plane, so drawing stays exact: zoom goes toward
the selected box (or the view's centre), clamped between the whole picture and ZOOM_MAX times
nearer; the right mouse button pans (viser's). A press before the browser has reported the
last camera move builds on what was asked (`page.zoom_set`), not on the stale camera.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from app.ui import scene as sn

PLANE_FOV = sn.PLANE_FOV
ZOOM_STEP = 1.5  # per press of Zoom in / I
ZOOM_MAX = 12.0  # nearest: 12x the fitted view


def fit(page: Any, force: bool = False) -> None:
    """Point this client's camera at the image plane, the whole picture framed head-on (when
    it looks elsewhere, or `force`: "Show image", F)."""
    try:
        look = np.asarray(page.client.camera.look_at)
    except AssertionError:  # camera not reported yet: the initial camera is ours
        return
    if force or np.linalg.norm(look - sn.ANNOTATE_ORIGIN) > 20.0:
        pos, look, up = sn.plane_camera(sn.ANNOTATE_ORIGIN, page.editor.width or 640,
                                        page.editor.height or 480)
        page.zoom_set = (np.asarray(look, float), float(np.linalg.norm(look - pos)),
                         page.client.camera.update_timestamp)
        page.client.camera.up_direction = tuple(up)
        page.client.camera.position = tuple(pos)
        page.client.camera.look_at = tuple(look)
        page.client.camera.fov = float(PLANE_FOV)


def zoom(page: Any, factor: float) -> None:
    """Zoom the image: factor > 1 brings the camera nearer the picture, head-on, centred on
    the selected box (else on where the view is centred now). viser's own wheel dollies
    too, but its drag orbits off the image; this keeps the view square to the picture, so
    drawing stays exact. Pan with the right mouse button; Show image (F) frames it again."""
    cam = page.client.camera
    pos, look, up = (np.asarray(v, float) for v in sn.plane_camera(
        sn.ANNOTATE_ORIGIN, page.editor.width or 640, page.editor.height or 480))
    full = float(np.linalg.norm(look - pos))
    try:
        current = np.asarray(cam.look_at, float)
        dist = float(np.linalg.norm(np.asarray(cam.position, float) - current))
        seen = cam.update_timestamp
    except AssertionError:  # camera not reported yet
        current, dist, seen = look, full, None
    if page.zoom_set is not None and page.zoom_set[2] == seen:
        current, dist = page.zoom_set[0], page.zoom_set[1]  # a press before the browser
        # reported the last one: build on what was asked, not on the stale camera
    box = page.editor.selected_box()
    target = current.copy()
    if box is not None:
        target = sn.pixel_to_world(sn.ANNOTATE_ORIGIN, page.editor.width or 640,
                                   page.editor.height or 480, (box["x1"] + box["x2"]) / 2,
                                   (box["y1"] + box["y2"]) / 2)
    target[1] = look[1]  # on the picture's plane
    dist = float(np.clip(dist / factor, full / ZOOM_MAX, full))
    page.zoom_set = (target, dist, seen)
    with page.client.atomic():
        page.client.camera.up_direction = tuple(up)
        # position first: viser's position setter carries look_at along with it
        page.client.camera.position = tuple(target + (pos - look) / full * dist)
        page.client.camera.look_at = tuple(target)
        page.client.camera.fov = float(PLANE_FOV)
