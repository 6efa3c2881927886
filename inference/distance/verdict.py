"""Deciding, per box, whether the depth read is the object's distance, whether the floor
contact stands in for it, or whether there is no number, and saying why: a number is never
made up. Glass is transparent to active depth sensors (the depth in its box is the room
behind, or missing), so where its lower edge meets the floor the contact is used; an object
beyond the sensor's reach returns nothing, so what depth its box holds is something nearer;
a box holding only occluders that cross its lower edge shows no surface of the object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inference.distance.common import (
    METHOD_DEPTH,
    METHOD_FLOOR,
    METHOD_NONE,
    DistanceError,
    Reading,
    check_fraction,
)
from inference.distance.contact import FloorContact
from inference.distance.geometry import Frame


@dataclass(frozen=True)
class VerdictSettings:
    """min_valid_pixels / min_valid_fraction: fewer valid distinct pixels than both -> no
    distance. glass_ratio / glass_margin_m: depth reads "through the glass" when it exceeds
    floor_contact * glass_ratio + glass_margin_m (contact statistic: when every sample lies
    beyond the bound), and is an occluder in front of the glass (or of a floor_contact_classes
    hazard, whose near part IS its contact: an elevator's doors, a walkway's belt) when
    nearer than floor_contact / glass_ratio - glass_margin_m. depth_max_m: the sensor's reach;
    no distance where the contact is past it and most of the box has no return (its pixels
    then have none: a box full of depth is an object whose base something else hides; one
    pixel of box error is ~0.4 m of floor out there, and such far positions tripled the
    tracking experiment's identity switches). reach_empty_fraction: likewise where the contact
    is at the reach, less than this share of the box has a return and its depth is well in
    front of the contact (not overhead_classes, whose near part can be overhead, an
    escalator's underside). above_empty_fraction: likewise for a box above the horizon (not
    glass) with less than this share returning. contact_tol_rel / contact_tol_m: the
    contact's slack. floor_max_m_per_px: named in the reason (see ContactSettings)."""

    statistic: str = "contact"
    grid: int = 16
    min_valid_pixels: int = 12
    min_valid_fraction: float = 0.05
    glass_ratio: float = 1.25
    glass_margin_m: float = 0.25
    depth_max_m: float = 10.0
    contact_tol_rel: float = 0.05
    contact_tol_m: float = 0.1
    reach_empty_fraction: float = 0.6
    above_empty_fraction: float = 0.3
    overhead_classes: tuple[str, ...] = ("escalator",)
    floor_contact_classes: tuple[str, ...] = ("elevator", "moving_walkway")
    floor_max_m_per_px: float = 0.5

    def __post_init__(self) -> None:
        if self.grid < 1:
            raise DistanceError(f"grid must be >= 1, got {self.grid}")
        check_fraction("reach_empty_fraction", self.reach_empty_fraction)
        check_fraction("above_empty_fraction", self.above_empty_fraction)


@dataclass
class Verdict:
    """Per box: method ("depth", "floor_plane", "none") and why (empty when depth worked),
    which boxes read depth, which the floor contact, which had enough valid depth, the
    distinct valid pixels estimated, and the share of the read region they are."""

    method: np.ndarray
    reason: np.ndarray
    use_depth: np.ndarray
    use_floor: np.ndarray
    enough: np.ndarray
    valid_px: np.ndarray
    valid_share: np.ndarray


def judge(f: Frame, c: FloorContact, r: Reading, transparent: np.ndarray, s: VerdictSettings) -> Verdict:
    """Each box's method and reason."""
    n, g2, contact = f.n, s.grid * s.grid, s.statistic == "contact"
    valid_px = r.n_valid / g2 * np.minimum(r.area, g2)  # distinct valid pixels, estimated
    min_px = np.maximum(s.min_valid_pixels, s.min_valid_fraction * np.minimum(r.area, g2))
    enough = (valid_px >= min_px) & f.inside & np.isfinite(r.r_depth)
    with np.errstate(invalid="ignore"):
        in_front = r.r_depth < c.r_floor / s.glass_ratio - s.glass_margin_m  # well in front of the contact
        if contact:
            through = enough & r.beyond
            # glass with something nearer in front of it: the pane itself gave no depth
            before = enough & c.on_floor & ~r.beyond & in_front
        else:
            through = enough & c.on_floor & (r.r_depth > c.r_floor * s.glass_ratio + s.glass_margin_m)
            before = np.zeros(n, bool)
        # beyond the reach, the object's own pixels have no return: most of the box is empty
        past_reach = (c.on_floor & (r.n_valid < 0.5 * g2)
                      & (c.r_floor > s.depth_max_m * (1 + s.contact_tol_rel) + s.contact_tol_m))
        # an occluder in front of an object beyond the reach: mostly without return, contact
        # at or past the reach, the depth held well in front of it (an object on the floor
        # has its near part at its contact)
        occluded_far = (c.on_floor & (r.n_valid < s.reach_empty_fraction * g2)
                        & (c.p_floor[:, 2] >= s.depth_max_m * (1 - s.contact_tol_rel))
                        & in_front & ~f.cls.member(s.overhead_classes) & ~past_reach & contact)
        # above the horizon the box still outlines the object's own pixels: mostly without
        # return (not glass), the depth there is something else
        unseen_above = c.above & ~transparent & (r.n_valid < s.above_empty_fraction * g2) & contact
    out_of_reach = past_reach | occluded_far | unseen_above | r.hidden
    # an elevator's doors stand flush on the floor, a walkway's belt lies on it: depth well in
    # front of their contact is an occluder too (in a box mostly with return)
    contact_near = f.cls.member(s.floor_contact_classes)
    need_floor = ((transparent & c.on_floor & (through | before | ~enough))
                  | (contact_near & before & (r.n_valid >= s.reach_empty_fraction * g2))) & ~out_of_reach
    use_floor = need_floor & c.contact_ok
    # depth known not to be the object (glass without a usable contact, beyond the reach)
    unusable = (need_floor & ~c.contact_ok) | out_of_reach
    use_depth = enough & ~use_floor & ~unusable

    method = np.full(n, METHOD_NONE, dtype=object)
    method[use_depth] = METHOD_DEPTH
    method[use_floor] = METHOD_FLOOR
    reason = np.full(n, "", dtype=object)
    reason[use_floor & through] = "depth reads through glass: farther than the floor contact"
    reason[use_floor & before & transparent] = (
        "depth in the box is an occluder in front of the glass; floor contact used")
    reason[use_floor & before & ~transparent] = (
        "depth in the box is an occluder well in front of the object's floor contact; floor contact used")
    reason[use_floor & ~through & ~before] = "too few valid depth pixels; floor contact used"
    none = ~(use_depth | use_floor)
    if np.any(none):
        rules = (
            ((valid_px >= min_px) & ~np.isfinite(r.r_depth),
             "only floor-level depth in the box: no surface of the object above the floor"),
            (transparent & ~c.on_floor,
             "too few valid depth pixels, and the box's bottom edge is not on the floor"),
            (unusable, ("depth in the box is not the glass, and its floor contact is too far to measure "
                        f"(one pixel moves it more than {s.floor_max_m_per_px} m)")),
            (out_of_reach, (f"the box's floor contact is beyond the depth sensor's {s.depth_max_m:g} m reach: "
                            "the depth in it is something nearer than the object")),
            (r.hidden & ~past_reach, (
                "the depth in the box is an occluder (its surface continues below the box's lower edge) "
                "and nothing else in the box has a return")),
            (occluded_far, (
                f"the box's floor contact is at the depth sensor's {s.depth_max_m:g} m reach and most "
                "of the box has no return: the depth in it, well in front of the contact, is an "
                "occluder; the object is beyond reach")),
            (unseen_above, (
                f"the box is above the horizon (no floor contact) and less than {100 * s.above_empty_fraction:.0f} % "
                "of it has a return: the object's own pixels gave none (beyond reach), the depth in it is "
                "something else")),
            (~f.inside, "box lies outside the image"),
        )
        _say_why(reason, none, rules, valid_px, min_px)
    return Verdict(method, reason, use_depth, use_floor, enough, valid_px,
                   valid_px / np.maximum(np.minimum(r.area, g2), 1.0))


def _say_why(reason: np.ndarray, none: np.ndarray, rules: tuple[tuple[np.ndarray, str], ...],
             valid_px: np.ndarray, min_px: np.ndarray) -> None:
    """Each rule's reason in turn where it applies (a later one, where it applies too, says
    more); the count message, formatted box by box, only where none does (formatting every
    box's first cost more than the rest of the verdict)."""
    ruled = np.zeros(len(none), bool)
    for mask, _ in rules:
        ruled |= mask
    few = np.flatnonzero(none & ~ruled)
    reason[few] = np.array(
        [f"too few valid depth pixels ({v:.0f} < {m:.0f})" for v, m in zip(valid_px[few], min_px[few], strict=True)],
        dtype=object,
    )
    for mask, text in rules:
        reason[none & mask] = text
