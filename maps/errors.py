"""Named errors of the maps layer: each a one-line subclass so callers can catch the exact failure."""

from __future__ import annotations

from labeling.errors import HazardnavError


class MapError(HazardnavError):
    """A map file or map message could not be read or written (names the file / field)."""


class PlanningError(HazardnavError):
    """A planner was asked something it cannot answer (bad options, goal outside the area...)."""


class StartInCollision(PlanningError):
    """The start lies in an obstacle, a hazard's keep-out disc or outside the map."""


class GoalInCollision(PlanningError):
    """The goal lies in an obstacle, a hazard's keep-out disc or outside the map."""
