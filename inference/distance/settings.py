"""The estimator's public settings: one flat, frozen dataclass (`DistanceSettings`), because
job params, the CLI and the fits set its fields by name (`dataclasses.fields`, `replace`).
Each stage reads its own small settings dataclass, projected from it by field name
(`DistanceSettings.stages`), so a field's meaning is documented once, on the stage that
reads it, and checked there when the settings are made.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from typing import NamedTuple

from inference.distance.base import BaseSettings
from inference.distance.choice import LayerSettings
from inference.distance.common import (
    FLOOR_EXTENDED_CLASSES,
    TRANSPARENT_CLASSES,
    DistanceError,
    project,
)
from inference.distance.contact import ContactSettings
from inference.distance.grid_read import GridSettings
from inference.distance.inner import InnerSettings
from inference.distance.mask_read import MaskSettings
from inference.distance.near import NearPartSettings
from inference.distance.refusal import RefusalSettings
from inference.distance.result import ZoneSettings
from inference.distance.scoring import LAYER_SCORER_WEIGHTS, ScorerSettings
from inference.distance.supports import SupportSettings
from inference.distance.verdict import VerdictSettings
from inference.distance_refusal import REFUSAL_WEIGHTS

STATISTICS: tuple[str, ...] = ("contact", "percentile", "median", "layer")


class Stages(NamedTuple):
    """Each stage's settings, in the order the pipeline runs them."""

    contact: ContactSettings
    grid: GridSettings
    inner: InnerSettings
    layers: LayerSettings
    supports: SupportSettings
    base: BaseSettings
    scorer: ScorerSettings
    near: NearPartSettings
    verdict: VerdictSettings
    refusal: RefusalSettings
    masks: MaskSettings


@dataclass(frozen=True)
class DistanceSettings:
    """How depth inside a box becomes one distance (see inference.distance.pipeline for the
    method). statistic: "contact" (the default: floor-contact bound, farthest large depth
    layer, its near part re-read) or one of the older "percentile", "median", "layer"
    (InnerSettings). Every other field belongs to the stage settings of the same field name:
    ContactSettings (the floor contact), GridSettings (the grid read), LayerSettings (the
    rules' layer choice and the spill test), SupportSettings (tops objects stand on),
    BaseSettings (the object's base at its contact), ScorerSettings (the learned layer
    choice), NearPartSettings (the near-part re-read), VerdictSettings (glass, reach, too
    few pixels), RefusalSettings (the optional refusal), InnerSettings (the older
    statistics), MaskSettings (the mask read, for boxes that carry an instance mask;
    use_masks false: every box read by the box path, its mask ignored); a field read by
    several stages means the same in each. transparent_classes:
    classes whose depth may pass through (glass: the floor fallback applies, no spill test,
    no base rule). keep_layer_features:
    keep every box's candidate features, refusal features and predicted squared error in the
    result (what the fits read). zones: the clearance zones (ZoneSettings).
    """

    inner_fraction: float = 0.5
    statistic: str = "contact"
    percentile: float = 20.0
    layer_fraction: float = 0.2
    layer_tol_m: float = 0.15
    layer_tol_rel: float = 0.05
    grid: int = 16
    min_valid_pixels: int = 12
    min_valid_fraction: float = 0.05
    transparent_classes: tuple[str, ...] = TRANSPARENT_CLASSES
    bottom_classes: tuple[str, ...] = FLOOR_EXTENDED_CLASSES
    bottom_fraction: float = 0.25
    contact_region: tuple[float, float] = (1.0, 1.0)
    contact_tol_rel: float = 0.05
    contact_tol_m: float = 0.1
    contact_q: float = 5.0
    smooth_q: float | None = 2.0
    contact_layer_fraction: float = 0.1
    beyond_layer_fraction: float = 0.05
    floor_height_m: float = 0.03
    floor_height_rel: float = 0.01
    glass_ratio: float = 1.25
    glass_margin_m: float = 0.25
    min_bottom_margin_px: float = 2.0
    floor_max_m_per_px: float = 0.5
    depth_max_m: float = 10.0
    reach_empty_fraction: float = 0.6
    floor_contact_classes: tuple[str, ...] = ("elevator", "moving_walkway")
    above_empty_fraction: float = 0.3
    spill_fraction: float = 0.15
    spill_rows_px: float = 2.0
    spill_rounds: int = 3
    overhead_classes: tuple[str, ...] = ("escalator",)
    contact_min_samples: int = 5
    support_min_height_m: float = 0.15
    support_drop_m: float = 0.1
    support_rise_m: float = 0.05
    support_gap_px: int = 2
    support_max_px: int = 48
    refine_cells: float = 0.5
    refine_half_px: int = 2
    refine_max_px: int = 6
    layer_weights: tuple[float, ...] | None = LAYER_SCORER_WEIGHTS
    layer_candidates: int = 10
    ring_offset_px: float = 3.0
    force_layer: int | None = None
    keep_layer_features: bool = False
    refuse_unreliable: bool = False
    refusal_weights: tuple[float, ...] = REFUSAL_WEIGHTS
    refuse_sq_m2: float = 1.0
    use_masks: bool = True
    mask_erode_px: int = 2
    mask_smooth_px: int = 5
    mask_q: float = 2.0
    mask_floor_classes: tuple[str, ...] = FLOOR_EXTENDED_CLASSES
    mask_centre: bool = True
    zones: ZoneSettings = field(default_factory=ZoneSettings)

    def __post_init__(self) -> None:
        if self.statistic not in STATISTICS:
            raise DistanceError(
                f"statistic must be 'contact', 'percentile', 'median' or 'layer', got {self.statistic!r}")
        _ = self.stages  # each stage checks its own fields
        if self.refuse_unreliable and (self.statistic != "contact" or self.layer_weights is None):
            raise DistanceError("refuse_unreliable needs the contact statistic and the layer scorer "
                                "(its predictor reads the scorer's candidates)")

    @cached_property
    def stages(self) -> Stages:
        """Each stage's own settings, projected from these by field name (made once)."""
        return Stages(
            contact=project(ContactSettings, self), grid=project(GridSettings, self),
            inner=project(InnerSettings, self), layers=project(LayerSettings, self),
            supports=project(SupportSettings, self), base=project(BaseSettings, self),
            scorer=project(ScorerSettings, self), near=project(NearPartSettings, self),
            verdict=project(VerdictSettings, self), refusal=project(RefusalSettings, self),
            masks=project(MaskSettings, self),
        )

    @property
    def q(self) -> float:
        return 50.0 if self.statistic == "median" else self.percentile


@lru_cache(maxsize=1)
def default_settings() -> DistanceSettings:
    """One default (frozen) settings object: building and checking it costs 50 us, a
    fortieth of a 100-box frame."""
    return DistanceSettings()
