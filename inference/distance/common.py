"""What every stage of the distance estimator shares: its error, the method names a result
carries, the class groups the rules treat apart, the per-frame class codes the stages test
membership with, and the projection of the public flat settings onto a stage's own settings
(each stage sees only the fields it reads, so its behaviour can be read off its dataclass).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from labeling.errors import HazardnavError

TRANSPARENT_CLASSES: tuple[str, ...] = ("glass_door", "display_cabinet")
# hazards that lie along the floor away from the camera: they start at their box's bottom
FLOOR_EXTENDED_CLASSES: tuple[str, ...] = ("staircase", "escalator", "moving_walkway")

METHOD_DEPTH = "depth"
METHOD_FLOOR = "floor_plane"
METHOD_NONE = "none"


class DistanceError(HazardnavError):
    """Bad input to distance estimation (boxes, depth or settings)."""


if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T", bound="DataclassInstance")


def project(stage: type[T], settings: Any) -> T:
    """The stage settings `stage` (a dataclass) filled from the same-named fields of the
    flat DistanceSettings `settings`."""
    return stage(**{f.name: getattr(settings, f.name) for f in dataclasses.fields(stage)})


def check_fraction(name: str, value: float) -> None:
    """A share in [0, 1], or DistanceError naming it."""
    if not (0 <= value <= 1):
        raise DistanceError(f"{name} must be in [0, 1], got {value}")


class Classes:
    """The boxes' class names as small integer codes, made once per frame: a membership test
    is then one table lookup per box (about 2 us for 100 boxes, against 11 us for a set
    lookup per name and tens for np.isin on an object array)."""

    def __init__(self, classes: Sequence[str]) -> None:
        self.index: dict[str, int] = {}
        put = self.index.setdefault
        self.codes = np.array([put(c, len(self.index)) for c in classes], dtype=np.intp)

    def member(self, names: tuple[str, ...], rows: np.ndarray | None = None) -> np.ndarray:
        """Which boxes (or which of `rows`) have a class in `names`."""
        table = np.zeros(len(self.index) + 1, bool)
        for name in names:
            k = self.index.get(name)
            if k is not None:
                table[k] = True
        return table[self.codes if rows is None else self.codes[rows]]


@dataclass
class Reading:
    """What the depth said per box, whichever statistic read it, as the judging stages take
    it: the near part's horizontal range (NaN: none) and the column of its grid sample, the
    flat pixel indices of the samples, the read region's area in pixels, the samples with a
    return, and from the contact statistic: which boxes hold nothing within the floor
    contact (beyond), only occluders crossing the lower edge (hidden), the dense re-read's
    pixel (refined_px) and the scorer's candidates (layer_features, layer_count)."""

    r_depth: np.ndarray
    pick: np.ndarray
    flat: np.ndarray
    area: np.ndarray
    n_valid: np.ndarray
    beyond: np.ndarray
    hidden: np.ndarray
    refined_px: np.ndarray | None = None
    layer_features: np.ndarray | None = None
    layer_count: np.ndarray | None = None
