"""The Chromium the browser tests and `hazardnav bench browser` drive: Debian's package
(apt-get install chromium), never a browser Playwright downloads, with the flags that let it
run headless in a container (software WebGL: viser renders, slowly, with a "Software WebGL"
notice)."""

from __future__ import annotations

import os
from pathlib import Path

CHROMIUM = Path(os.environ.get("HAZARDNAV_CHROMIUM", "/usr/bin/chromium"))
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
VIEWPORT = {"width": 1280, "height": 800}


def screen_point(client: object, world_point: object,
                 canvas: tuple[int, int] = (VIEWPORT["width"], VIEWPORT["height"])
                 ) -> tuple[float, float]:
    """Where a world point appears on a client's canvas (CSS pixels; `canvas`: its CSS size,
    the whole viewport here), from the camera its browser reported: how a test or benchmark
    clicks a given image pixel. The camera's image size is the render buffer's, which viser
    shrinks when frames are slow (software WebGL under load): scaled back to CSS pixels."""
    import numpy as np
    import viser.transforms as vtf

    cam = client.camera  # type: ignore[attr-defined]
    rot = vtf.SO3(np.asarray(cam.wxyz)).as_matrix()  # OpenCV camera frame: x right, y down
    d = rot.T @ (np.asarray(world_point, float) - np.asarray(cam.position, float))
    focal = (canvas[1] / 2.0) / np.tan(cam.fov / 2.0)  # fov is vertical
    return (float(canvas[0] / 2.0 + focal * d[0] / d[2]),
            float(canvas[1] / 2.0 + focal * d[1] / d[2]))
