"""Where to stop on the goal's approach, once the goal recogniser has fired.

The goal is recognised a little before it is reached, and how far varies (the robot is not where
the recording was). Two readings say where to stop:

* **The goal image's spread.** Where the goal image matches well, its inliers spread less in this
  frame than in the goal image while the goal is ahead, in proportion to the metres left
  (:meth:`~tng_studio.learning.recogniser.PairMatch.spread`, with the frame turned to the goal
  image's heading). A robust line (Theil-Sen: single frames are off by 0.1) through the spreads
  against the metres approached says where they reach 0, and the robot stops there.
* **The match's peak.** Without enough spreads (a plain wall), from ``zone_m`` before where the
  recording says the goal is reached, the robot drives on while the match's inliers improve (the
  median of the last three frames: single frames drop out) and stops once they have not improved
  for ``past_peak_m``.

A goal just before a corner of its recording stops the robot once it has turned into the corner;
at the latest it stops ``extend_m`` past where the recording says the goal is.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tng_studio.navigation.bundle import Goal


@dataclass(frozen=True)
class GoalStopSettings:
    spread_inliers: int = 12  # inliers with the goal image that measure how far it still is
    spread_readings: int = 6  # this many spreads, over at least spread_span_m of the approach, place the goal
    spread_span_m: float = 0.5
    spread_kept: int = 40  # the line is fitted to the last this many (a robot held still by a person adds one a frame)
    # Metres of depth one unit of spread can mean. A unit of spread is the goal image's inliers
    # closing in by their own spread: in corridors 2-5 m wide with a 60 degree camera that is a few
    # metres (propose.calibrate_views measures it on a recording). Readings taken while the robot
    # still turns into the goal's corridor fall faster than the metres driven, so the line's slope
    # is held within these bounds.
    spread_depth_m: tuple[float, float] = (4.3, 9.8)
    # The line places the goal only while its readings agree with it (median distance from it at
    # most this): readings scattered looking down a long corridor wait for better ones.
    spread_agree: float = 0.08
    zone_m: float = 0.7  # the match's peak is looked for from this far before where the recording says the goal is
    past_peak_m: float = 0.35  # ...the robot stops once the match has not improved for this far
    extend_m: float = 2.0  # ...or this far beyond where the recording says it is, whichever is first
    # A goal just before a corner (the recording turns corner_deg soon past it): once the robot has
    # turned turned_deg that way since its approach began it is in the corner, past the goal.
    corner_deg: float = 45.0
    turned_deg: float = 20.0


class GoalStop:
    """Feed :meth:`observe` every frame of the goal's approach; it says when to stop, and why."""

    def __init__(self, goal: Goal, settings: GoalStopSettings | None = None) -> None:
        self.goal = goal
        self.settings = settings or GoalStopSettings()
        self.reset(goal.approach_m)

    def reset(self, approach_m: float) -> None:
        self.approach_m = approach_m
        self._inliers: deque[int] = deque(maxlen=3)
        self._spreads: deque[tuple[float, float]] = deque(maxlen=self.settings.spread_kept)
        self._best, self._best_at = -1.0, 0.0

    def observe(self, inliers: int, spread: float | None, approached: float, turned: float) -> tuple[bool, str]:
        """One frame: the goal match's inliers, its spread (None: too few inliers to measure it), the
        metres approached and the radians turned since the approach began. Returns (stop, why)."""
        s = self.settings
        self._inliers.append(int(inliers))
        if spread is not None:
            self._spreads.append((approached, spread))
        if approached >= self.approach_m + s.extend_m:
            return True, f"goal recognised; {s.extend_m:.1f} m past where the recording sees it"
        at = zero_crossing(self._spreads, s)
        if at is not None:
            return approached >= at, f"goal recognised; its image says it is {at - approached:.1f} m ahead"
        corner = self.goal.turn_after
        if abs(corner) >= math.radians(s.corner_deg) and turned * corner > 0 and abs(turned) >= math.radians(s.turned_deg):
            return True, f"goal recognised; turned {math.degrees(abs(turned)):.0f} degrees into the corner past it"
        score = float(np.median(self._inliers))
        if approached < self.approach_m - s.zone_m:
            return False, f"goal recognised; {self.approach_m - approached:.1f} m to go"
        if score >= self._best:
            self._best, self._best_at = score, approached
        since = approached - self._best_at
        return since >= s.past_peak_m, f"goal recognised; match {score:.0f} inliers, best {self._best:.0f} {since:.2f} m ago"


def zero_crossing(readings: Sequence[tuple[float, float]], s: GoalStopSettings | None = None) -> float | None:
    """Where a robust line (Theil-Sen) through ``(x, y)`` readings crosses y = 0, its slope held to
    falling by one unit of y over ``spread_depth_m`` of x; None with fewer than ``spread_readings``
    readings, under ``spread_span_m`` of x, or readings further from the line than ``spread_agree``
    (median)."""
    s = s or GoalStopSettings()
    if len(readings) < s.spread_readings:
        return None
    x, y = np.array(readings).T
    if x.max() - x.min() < s.spread_span_m:
        return None
    i, j = np.triu_indices(len(x), 1)
    far = x[j] - x[i] > 0.2
    if not far.any():
        return None
    slope = float(np.median((y[j] - y[i])[far] / (x[j] - x[i])[far]))
    # Held even when it does not fall (a person across the view): the readings' level still says
    # where the goal is.
    slope = min(max(slope, -1.0 / s.spread_depth_m[0]), -1.0 / s.spread_depth_m[1])
    intercept = float(np.median(y - slope * x))
    if float(np.median(np.abs(y - slope * x - intercept))) > s.spread_agree:
        return None
    return -intercept / slope
