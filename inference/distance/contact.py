"""The floor contact of each box's lower edge: where the ray through the object's lowest
pixel meets the floor plane. It bounds the object (an object standing on the floor is
nowhere beyond it), is the fallback distance for glass, and tells which boxes stand on the
floor, lie above the horizon, or are cut by the image's bottom border: the rules of every
later stage differ between those three.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inference.camera import floor_points, mount_frame
from inference.distance.geometry import Frame


@dataclass(frozen=True)
class ContactSettings:
    """min_bottom_margin_px: a box whose bottom edge is within this many pixels of the
    image's bottom is cut off there, so its bottom edge is not the floor contact.
    floor_max_m_per_px: the contact is a measurement only where one pixel of bottom-edge
    error moves it by at most this much (about 12 m ahead for a 0.6 m high camera): nearer
    the horizon a box 3 px off reads 100 m."""

    min_bottom_margin_px: float = 2.0
    floor_max_m_per_px: float = 0.5


@dataclass
class FloorContact:
    """Per box: the edge centre's contact in the optical frame (p_floor, NaN rows above the
    horizon) and in the base frame (base), the horizontal ranges of the centre, both ends and
    the centre one pixel higher (r3, 4 x N), the centre's range where the box is on the floor
    (r_floor, else NaN), and the box's case: on_floor, above (the horizon), cut (by the
    image's bottom border), contact_ok (a usable measurement). rot, cam: the mount's frame."""

    p_floor: np.ndarray
    base: np.ndarray
    r3: np.ndarray
    r_floor: np.ndarray
    on_floor: np.ndarray
    above: np.ndarray
    cut: np.ndarray
    contact_ok: np.ndarray
    rot: np.ndarray
    cam: np.ndarray

    def edge_range(self) -> np.ndarray:
        """The farther of the edge's centre and end contacts (the object's lowest pixel is
        somewhere on the bottom edge, and a wide box's ends reach farther floor); NaN off
        the floor."""
        return np.where(self.on_floor, np.fmax(self.r_floor, np.fmax(self.r3[1], self.r3[2])), np.nan)


def floor_contact(f: Frame, s: ContactSettings) -> FloorContact:
    """The floor contacts of the frame's boxes.

    Pixel (u, v) samples the ray through image point (u, v), its centre, so a box over pixel
    rows y1 .. y2 - 1 ends at v = y2 - 0.5: the object's lower edge lies within its last row,
    at that row's lower half in expectation (v = y2 took the floor one pixel nearer: 0.3 m
    too near at 10 m). Its side edges likewise lie at x1 - 0.5 and x2 - 0.5."""
    b, n, intr, mount = f.boxes, f.n, f.intr, f.mount
    u_c = 0.5 * (b[:, 0] + b[:, 2]) - 0.5
    v_e = b[:, 3] - 0.5
    # (a fourth point one pixel higher: how much the contact moves per pixel of box error)
    p3 = floor_points(intr, mount, np.concatenate([u_c, b[:, 0] - 0.5, b[:, 2] - 0.5, u_c]),
                      np.concatenate([v_e, v_e, v_e, v_e - 1]))
    p_floor = p3[:n]
    on_floor = np.isfinite(p_floor[:, 2]) & (b[:, 3] < intr.height - s.min_bottom_margin_px) & f.inside
    rot, cam = mount_frame(mount)
    fb3 = p3 @ rot.T + cam  # mount.optical_to_base
    r3 = np.hypot(fb3[:, 0] - cam[0], fb3[:, 1] - cam[1]).reshape(4, n)
    with np.errstate(invalid="ignore"):
        # near the horizon one pixel is metres of floor: such a contact is no measurement
        contact_ok = on_floor & (np.abs(r3[3] - r3[0]) <= s.floor_max_m_per_px)
    above = ~np.isfinite(p_floor[:, 2]) & f.inside
    cut = f.inside & np.isfinite(p_floor[:, 2]) & ~on_floor
    return FloorContact(p_floor, fb3[:n], r3, np.where(on_floor, r3[0], np.nan), on_floor, above, cut,
                        contact_ok, rot, cam)
