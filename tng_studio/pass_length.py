"""A pass is one lap of its trajectory: the rule that tells a pass that slipped, stalled or did not go round.

The recorder (:mod:`tng_studio.teach`, :mod:`tng_studio.learning.dagger`) refuses such a pass as it
ends and ``tng-studio project check`` (:mod:`tng_studio.project_check`) reports the ones already kept;
both use the rule here, which needs only the store and the simulator's routes.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

from tng_studio.store import Pass, ProjectStore, Trajectory

# A pass is one lap of its trajectory: a lap driven with a person's (or a learner's) deviations
# stays within a few per cent of its route's length, so a pass more than this fraction longer or
# shorter slipped, stalled or did not go round. Its odometry sets the edge weights out of its
# trajectory (half the mean pass length) and its frames teach the controller: it is a problem.
PASS_LENGTH_TOLERANCE = 0.25
# The length a trajectory taught without a simulator route is measured against: the median of its
# complete passes, once it has this many (with fewer, one bad pass moves the median itself).
MEDIAN_OF_PASSES = 3


@dataclass(frozen=True)
class LengthProblem:
    """A complete pass whose odometry length is far from its route's."""

    pass_: Pass
    trajectory: str
    expected_m: float
    against: str  # what ``expected_m`` is: "route T1 of world office", "the median of its passes"
    problem: str  # :func:`pass_length_problem`'s sentence


def route_length(store: ProjectStore, t: Trajectory) -> tuple[float, str] | None:
    """The length a pass of ``t`` should have, in odometry metres, and what it is: its simulator
    route's, else the median of its complete passes (:data:`MEDIAN_OF_PASSES`); None if neither."""
    from sim.errors import SimError
    from sim.geometry import Polyline
    from sim.world import load_world

    if t.route:
        try:
            route = load_world(t.world).route(t.route)
        except (SimError, OSError, KeyError):
            route = None  # a world this installation does not have (a real robot's project)
        if route is not None:
            return Polyline.of(route.waypoints, route.closed).length, f"route {route.name} of world {t.world}"
    lengths = sorted(p.distance for p in store.passes(t.id) if p.status == "complete")
    if len(lengths) < MEDIAN_OF_PASSES:
        return None
    return lengths[len(lengths) // 2], f"the median of its {len(lengths)} complete passes"


def pass_length_problem(distance: float, expected: tuple[float, str] | None) -> str | None:
    """How far a pass's odometry length (``distance``, metres) is from ``expected`` (see
    :func:`route_length`), when it is more than :data:`PASS_LENGTH_TOLERANCE` of it; None otherwise."""
    if expected is None or expected[0] <= 0:
        return None
    length = expected[0]
    off = distance - length
    if abs(off) <= PASS_LENGTH_TOLERANCE * length:
        return None
    how = f"{abs(off):.1f} m more ({distance / length:.1f} times" if off > 0 else f"{abs(off):.1f} m less ({distance / length:.0%} of"
    return f"{distance:.1f} m of wheel odometry for a lap of {length:.1f} m, {how} its length)"


def length_problems(store: ProjectStore) -> Iterator[LengthProblem]:
    """The complete passes whose odometry length is far from their route's (:func:`pass_length_problem`)."""
    for t in store.trajectories():
        expected = route_length(store, t)
        for p in store.passes(t.id):
            if p.status == "complete" and (problem := pass_length_problem(p.distance, expected)) is not None:
                assert expected is not None
                yield LengthProblem(p, t.name, expected[0], expected[1], problem)
