"""The navigator's states, their transitions and what each step decided (:class:`NavEvent`).

States (:class:`State`) and their transitions (:data:`TRANSITIONS`)::

                 +------------------------- replan (left the plan, a hand-back) ----------+
                 v                                                                        |
    localise --> follow --(place recognised ahead)--> approach --(crossing)--> turn --> follow
       |  ^        |  \\--(alongside: switch controllers)--> follow                          |
       |  |        |   \\-(goal leg)--> approach --> arrived                                  |
       v  |        +--> unsure (detection controller, stopped) --> follow                    |
      lost         +--> stuck (wheels turn, view does not change) --(hand-back)--------------+
                   +--> wait (a person in the way) --(the way clear)--> follow / approach
                              \\--(max_wait_s)--> stuck

* **localise**: stand still for ``localise_frames``; the belief's best place is the start when it
  holds ``localise_confidence`` of the probability near it, or when ``trajectory_confidence`` of
  it lies on its trajectory (the controller needs only the trajectory; driving sharpens the place);
  then **plan** (Dijkstra with recorded distances, :func:`~tng_studio.navigation.planner.plan`).
  Not sure enough: **lost**, which goes on weighing every frame (a person may drive it) and starts
  once sure.
* **follow**: the active vertex's controller drives. The leg's progress is the belief's mean on
  the leg's vertex near where odometry expects the robot; the next edge's recogniser is consulted
  once the place is within ``window_m`` (or three spreads of the belief) ahead, and a place is
  recognised on ``confirm_frames`` consecutive fires. When the belief has left the leg (its mass
  there under ``on_plan_mass`` for ``off_plan_s``) the robot replans from the belief's best place
  without stopping; so it does when it is sure it passed an edge's place the recogniser never
  confirmed. Recognisers confirm places where the estimate expects them; the estimate alone
  decides a place the recogniser missed (:meth:`~tng_studio.navigation.navigator.Navigator._missed`).
* **approach**: a place is usually recognised a little before it is reached; how far was measured
  by replaying the recording through its recogniser (``approach_m``). The robot drives on that far
  by odometry (towards a crossing keeping the heading it recognised the place at), then turns (a
  crossing), switches controllers (alongside, ``alongside_lead_m`` before the place) or, on the
  goal's leg, stops where the goal image's keypoints say it was taken
  (:mod:`~tng_studio.navigation.goal_stop`). Entering a trajectory at its own corner, the robot
  drives on straight until the target's recording is straight (``corner_straight_deg``).
* **turn**: the edge stores the turn from the source's heading to the target's. The robot turns in
  place, measured by odometry, to within ``turn_search_deg`` of it, on to as far past it, and
  back to the heading where its view looked most like the target's recorded frames just past the
  entry, where the recording is straight (a visual compass: the robot reaches the place off the
  source's recorded heading).
* **wait**: following or approaching, the people head (:mod:`~tng_studio.learning.people`) finds a
  person in the robot's lane within ``stop_m``: the robot stands until nobody has been in its lane
  for ``clear_s``, then goes on as it was; from ``slow_m`` it slows. Waiting is the robot's own
  time; after ``max_wait_s`` it asks for a person (stuck). Without a people head nobody is waited
  for.
* **stuck**: commanded forward while the wheels do not turn, or the wheels turn and the camera's
  view does not change (:class:`~tng_studio.navigation.perception.ViewMotion`): the robot stops
  and asks for a person. After a hand-back it replans from the belief.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Any


class State(StrEnum):
    LOCALISE = "localise"
    FOLLOW = "follow"
    APPROACH = "approach"
    TURN = "turn"
    ARRIVED = "arrived"
    UNSURE = "unsure"
    LOST = "lost"
    STUCK = "stuck"
    WAIT = "wait"


S = State
TRANSITIONS: dict[State, frozenset[State]] = {
    S.LOCALISE: frozenset({S.LOCALISE, S.FOLLOW, S.LOST, S.ARRIVED}),
    S.LOST: frozenset({S.LOST, S.LOCALISE, S.FOLLOW, S.ARRIVED}),
    S.FOLLOW: frozenset({S.FOLLOW, S.APPROACH, S.TURN, S.LOCALISE, S.LOST, S.UNSURE, S.STUCK, S.ARRIVED, S.WAIT}),
    S.UNSURE: frozenset({S.UNSURE, S.FOLLOW, S.LOCALISE, S.LOST, S.STUCK}),
    S.APPROACH: frozenset({S.APPROACH, S.FOLLOW, S.TURN, S.ARRIVED, S.LOCALISE, S.LOST, S.STUCK, S.WAIT}),
    S.TURN: frozenset({S.TURN, S.FOLLOW, S.LOCALISE, S.LOST}),
    S.STUCK: frozenset({S.STUCK, S.FOLLOW, S.LOCALISE, S.LOST}),
    S.WAIT: frozenset({S.WAIT, S.FOLLOW, S.APPROACH, S.STUCK}),
    S.ARRIVED: frozenset({S.ARRIVED}),
}


@dataclass(frozen=True)
class NavEvent:
    """Everything the navigator decided in one step (the CLI logs these; the studio draws them)."""

    step: int
    t: float
    state: str
    vertex: str | None
    plan: tuple[str, ...]
    leg: int
    command: tuple[float, float]
    message: str
    probabilities: dict[str, float]
    leg_travelled_m: float
    leg_expected_m: float | None
    recogniser: dict[str, Any] | None = None  # what: edge label or "goal", inliers, need, fired, reason
    detection: dict[str, Any] | None = None  # box, confidence, error, unsure (detection controllers)
    estimate: dict[str, Any] | None = None  # the localiser's best place: vertex, at_m, confidence, sigma_m
    people: tuple[dict[str, Any], ...] = ()  # each person found: box, score, distance_m, lateral_m (people head)

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}
