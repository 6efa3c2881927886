"""Pure drawing helpers: arrays in, arrays out, no viser and no store.

Kept pure so that the pages stay short and the drawing can be tested (and benchmarked) alone.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from app.ui.scene import PX

PALETTE = np.array(
    [
        [230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48],
        [145, 30, 180], [70, 240, 240], [240, 50, 230], [210, 245, 60], [250, 190, 212],
        [0, 128, 128], [170, 110, 40],
    ],
    dtype=np.uint8,
)
ZONE_COLOURS = {
    "green": (40, 200, 60),
    "yellow": (250, 210, 20),
    "red": (230, 30, 30),
}
REVIEW_COLOURS = {
    "tp": (40, 200, 60),
    "fp": (230, 30, 30),
    "fn": (250, 150, 20),
    "wrong_class": (180, 60, 230),
    "gt": (255, 255, 255),
}


def hex_to_rgb(colour: str | None, index: int = 0) -> tuple[int, int, int]:
    """'#rrggbb' -> (r, g, b); None or malformed -> a palette colour picked by index."""
    if isinstance(colour, str) and colour.startswith("#") and len(colour) == 7:
        try:
            return tuple(int(colour[i : i + 2], 16) for i in (1, 3, 5))  # type: ignore[return-value]
        except ValueError:
            pass
    return tuple(int(c) for c in PALETTE[index % len(PALETTE)])  # type: ignore[return-value]


def depth_colormap(depth: np.ndarray, max_mm: float = 6000.0) -> np.ndarray:
    """uint16 millimetres -> RGB uint8 (turbo); no return (0) is black, so glass holes show."""
    d = np.asarray(depth, dtype=np.float32)
    scaled = np.clip(d / max_mm * 255.0, 0, 255).astype(np.uint8)
    rgb = cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO)[..., ::-1].copy()
    rgb[d <= 0] = 0
    return rgb


def render_overlay(
    image: np.ndarray,
    boxes: Sequence[dict],
    colours: Sequence[tuple[int, int, int]] | None = None,
    thickness: int = 2,
) -> np.ndarray:
    """Draw boxes ({x1, y1, x2, y2, label?}) onto a copy of an RGB image."""
    out = np.ascontiguousarray(image[..., :3]).copy()
    for i, b in enumerate(boxes):
        c = tuple(int(v) for v in (colours[i] if colours else PALETTE[i % len(PALETTE)]))
        p1 = (int(round(b["x1"])), int(round(b["y1"])))
        p2 = (int(round(b["x2"])), int(round(b["y2"])))
        cv2.rectangle(out, p1, p2, c, thickness)
        label = b.get("label")
        if label:
            cv2.putText(out, str(label), (p1[0] + 2, max(p1[1] - 4, 10)),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.45, c, 1, cv2.LINE_AA)
    return out


def box_segments(
    origin: np.ndarray,
    width: int,
    height: int,
    boxes: Sequence[Sequence[float]],
    colours: Sequence[tuple[int, int, int]],
    lift: float = 0.002,
) -> tuple[np.ndarray, np.ndarray]:
    """Boxes in pixels -> (N*4, 2, 3) world segments on the image plane + (N*4, 2, 3) colours.

    One line-segments node for all boxes keeps an image with many boxes to one scene update.
    """
    if len(boxes) == 0:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)
    b = np.asarray(boxes, dtype=float).reshape(-1, 4)
    x1, y1, x2, y2 = b.T
    corners_u = np.stack([x1, x2, x2, x1], axis=1)
    corners_v = np.stack([y1, y1, y2, y2], axis=1)
    starts_u, starts_v = corners_u, corners_v
    ends_u, ends_v = np.roll(corners_u, -1, axis=1), np.roll(corners_v, -1, axis=1)
    p0 = _plane_points(origin, width, height, starts_u.ravel(), starts_v.ravel(), lift)
    p1 = _plane_points(origin, width, height, ends_u.ravel(), ends_v.ravel(), lift)
    segs = np.stack([p0, p1], axis=1).astype(np.float32)
    col = np.repeat(np.asarray(colours, dtype=np.uint8).reshape(-1, 3), 4, axis=0)
    return segs, np.stack([col, col], axis=1)


def _plane_points(origin, width, height, u, v, lift):
    x = origin[0] + (u - width / 2.0) * PX
    z = origin[2] + (height / 2.0 - v) * PX
    y = np.full_like(x, origin[1] - lift)  # towards the camera at -y so lines sit on top
    return np.stack([x, y, z], axis=-1)


def path_segments(
    points: np.ndarray, zones: Sequence[str] | np.ndarray, z: float = 0.03
) -> tuple[np.ndarray, np.ndarray]:
    """Path (N, 2) metres + per-segment zone names (N-1) -> segments (N-1, 2, 3) + colours."""
    p = np.asarray(points, dtype=np.float32).reshape(-1, 2)
    if len(p) < 2:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)
    p3 = np.concatenate([p, np.full((len(p), 1), z, np.float32)], axis=1)
    segs = np.stack([p3[:-1], p3[1:]], axis=1)
    col = zone_colours(zones)
    return segs, np.stack([col, col], axis=1)


_ZONE_TABLE = np.array([ZONE_COLOURS["green"], ZONE_COLOURS["yellow"], ZONE_COLOURS["red"]],
                       np.uint8)


def zone_colours(zones: Sequence[str] | np.ndarray) -> np.ndarray:
    """Zone names ('green'/'yellow'/'red') or codes (0/1/2) -> (N, 3) uint8 colours."""
    z = np.asarray(zones)
    if z.dtype.kind in "iu":
        return _ZONE_TABLE[np.clip(z, 0, 2)]
    codes = np.array([{"green": 0, "yellow": 1, "red": 2}.get(str(s), 0) for s in z], np.int64)
    return _ZONE_TABLE[codes] if len(codes) else np.zeros((0, 3), np.uint8)


def occupancy_image(data: np.ndarray) -> np.ndarray:
    """int8 occupancy (-1 unknown / 0 free / 100 occupied, row 0 = lowest y) -> RGB texture for
    a viser image node lying in the map plane.

    viser draws an image's first row at the node's local -y, so the rows stay in grid order
    (row 0 = lowest y first). Flipping them to "top row first", as for a picture file, drew
    the map mirrored north-south under the robot (tests/test_ui_orientation.py)."""
    d = np.asarray(data)
    img = np.full(d.shape + (3,), 128, np.uint8)
    img[d == 0] = 235
    occ = d >= 50
    img[occ] = 40
    return img


def plot_curve(
    xs: Sequence[np.ndarray],
    ys: Sequence[np.ndarray],
    labels: Sequence[str],
    title: str,
    xlabel: str,
    ylabel: str,
    size: tuple[int, int] = (360, 260),
    xlim: tuple[float, float] = (0.0, 1.0),
    ylim: tuple[float, float] = (0.0, 1.0),
    bars: bool = False,
) -> np.ndarray:
    """A small line (or bar) chart as an RGB image: no plotting library needed in the server."""
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    left, right, top, bottom = 40, 10, 24, 30
    cv2.rectangle(img, (left, top), (w - right, h - bottom), (0, 0, 0), 1)
    cv2.putText(img, title, (left, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, xlabel, (w // 2 - 20, h - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    cv2.putText(img, ylabel, (2, top + 10), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1)

    def to_px(x, y):
        px = left + (np.asarray(x, float) - xlim[0]) / max(xlim[1] - xlim[0], 1e-9) * (w - left - right)
        py = (h - bottom) - (np.asarray(y, float) - ylim[0]) / max(ylim[1] - ylim[0], 1e-9) * (h - top - bottom)
        return px, py

    for i, (x, y) in enumerate(zip(xs, ys, strict=True)):
        c = tuple(int(v) for v in PALETTE[i % len(PALETTE)])
        px, py = to_px(x, y)
        if bars:
            bw = max(int((w - left - right) / max(len(px), 1)) - 1, 1)
            for a, b in zip(px, py, strict=True):
                cv2.rectangle(img, (int(a), int(b)), (int(a) + bw, h - bottom), c, -1)
        elif len(px) > 1:
            pts = np.stack([px, py], axis=1).astype(np.int32)
            cv2.polylines(img, [pts], False, c, 2, cv2.LINE_AA)
        if labels:
            cv2.putText(img, labels[i][:14], (w - 110, top + 14 + 13 * i),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.38, c, 1, cv2.LINE_AA)
    return img


def plot_matrix(matrix: np.ndarray, names: Sequence[str], title: str, cell: int = 26) -> np.ndarray:
    """A confusion matrix as an RGB heat map with counts."""
    m = np.asarray(matrix, float)
    n = m.shape[0]
    left, top = 90, 30
    img = np.full((top + n * cell + 10, left + n * cell + 10, 3), 255, np.uint8)
    cv2.putText(img, title, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    peak = max(m.max(), 1.0)
    for i in range(n):
        cv2.putText(img, names[i][:11], (2, top + i * cell + 17), cv2.FONT_HERSHEY_SIMPLEX, 0.33,
                    (0, 0, 0), 1)
        for j in range(n):
            shade = int(255 - 200 * m[i, j] / peak)
            x0, y0 = left + j * cell, top + i * cell
            cv2.rectangle(img, (x0, y0), (x0 + cell - 1, y0 + cell - 1), (shade, shade, 255), -1)
            if m[i, j]:
                cv2.putText(img, str(int(m[i, j])), (x0 + 3, y0 + 17), cv2.FONT_HERSHEY_SIMPLEX,
                            0.33, (0, 0, 0), 1)
    return img


def draw_stixels(image: np.ndarray, rows, stripe: int = 20,
                 colour: tuple[int, int, int] = (255, 40, 40)) -> np.ndarray:
    """Mark each stripe's obstacle row on a copy of the image (free stripes: nothing)."""
    out = np.ascontiguousarray(image).copy()
    for i, r in enumerate(rows or []):
        if r is None or r < 0:
            continue
        cv2.line(out, (i * stripe + 1, int(r)), ((i + 1) * stripe - 2, int(r)), colour, 3)
    return out


def stripe_overlay(image: np.ndarray, stripe: int = 20) -> np.ndarray:
    """Faint vertical guides at every stripe border, drawn into a copy of the image."""
    out = np.ascontiguousarray(image[..., :3]).copy()
    out[:, ::stripe] = (out[:, ::stripe].astype(np.uint16) // 2 + 100).astype(np.uint8)
    return out
