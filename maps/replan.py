"""The replanning rule of Macias-Garcia et al.: between frames the current path is kept until an obstacle or
hazard enters its safety margin, or the goal moves more than R from the path's end. Replanning
every frame would make the robot dither between near-equal paths; never replanning would walk it
into a person who stepped in."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from maps.path import Path


@dataclass(frozen=True)
class ReplanOptions:
    """safety_margin (m): clearance every remaining path point must keep (from the clearance
    function, i.e. footprint to obstacle/hazard edge). goal_radius (m): R, how far the goal may
    move from the path's end before a new path is needed. check_step (m): sampling along the path."""

    safety_margin: float = 0.2
    goal_radius: float = 0.6
    check_step: float = 0.05


@dataclass(frozen=True)
class ReplanDecision:
    replan: bool
    reason: str  # "no path", "blocked", "goal moved" or "" (keep)


class ReplanRule:
    def __init__(self, options: ReplanOptions | None = None) -> None:
        self.options = options or ReplanOptions()

    def check(
        self,
        path: Path | None,
        goal: tuple[float, float],
        clearance: Callable[[np.ndarray, np.ndarray], np.ndarray],
        *,
        from_point: tuple[float, float] | None = None,
    ) -> ReplanDecision:
        """Decide for this frame. `from_point` (the robot) limits the check to the path ahead of
        the point nearest to it, so hazards behind the robot do not force a replan."""
        o = self.options
        if path is None or len(path.points) == 0:
            return ReplanDecision(True, "no path")
        if float(np.hypot(*(np.asarray(goal, float) - path.end))) > o.goal_radius:
            return ReplanDecision(True, "goal moved")
        pts = path.resampled(o.check_step)
        if from_point is not None:
            i = int(np.argmin(np.hypot(pts[:, 0] - from_point[0], pts[:, 1] - from_point[1])))
            pts = pts[i:]
        bad = np.asarray(clearance(pts[:, 0], pts[:, 1])) < o.safety_margin
        if from_point is not None and bad[0]:
            # the robot is already inside a margin (a hazard came to it): the stretch it is
            # leaving by is not something "entering" the path, only what lies beyond it counts
            first_ok = int(np.argmin(bad)) if not bad.all() else len(bad)
            bad = bad[first_ok:]
        if bad.any():
            return ReplanDecision(True, "blocked")
        return ReplanDecision(False, "")
