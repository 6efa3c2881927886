"""Safe distance of detected hazards from the aligned depth image, with a floor-plane
fallback for glass: the package other code imports from. The method, stage by stage, is in
`inference.distance.pipeline`; each stage module holds its own settings dataclass, and
`DistanceSettings` (settings) is the flat public form that job params, the CLI and the fits
set by field name.
"""

from inference.distance.common import (
    FLOOR_EXTENDED_CLASSES,
    METHOD_DEPTH,
    METHOD_FLOOR,
    METHOD_NONE,
    TRANSPARENT_CLASSES,
    Classes,
    DistanceError,
)
from inference.distance.common import Classes as _Classes
from inference.distance.geometry import range_factor, rise_factor, sample_box_ranges
from inference.distance.pipeline import estimate_distances
from inference.distance.result import (
    ZONE_GREEN,
    ZONE_RED,
    ZONE_UNKNOWN,
    ZONE_YELLOW,
    DistanceResult,
    ZoneSettings,
    zones_for,
)
from inference.distance.scoring import LAYER_SCORER_WEIGHTS
from inference.distance.settings import DistanceSettings, Stages

__all__ = [
    "FLOOR_EXTENDED_CLASSES",
    "LAYER_SCORER_WEIGHTS",
    "METHOD_DEPTH",
    "METHOD_FLOOR",
    "METHOD_NONE",
    "TRANSPARENT_CLASSES",
    "ZONE_GREEN",
    "ZONE_RED",
    "ZONE_UNKNOWN",
    "ZONE_YELLOW",
    "Classes",
    "DistanceError",
    "DistanceResult",
    "DistanceSettings",
    "Stages",
    "ZoneSettings",
    "_Classes",
    "estimate_distances",
    "range_factor",
    "rise_factor",
    "sample_box_ranges",
    "zones_for",
]
