"""Where routes meet, from a world's route lines: the simulator-only operator who knows the
building (``record --all`` marks intersections there, and graph proposals are scored against them),
and the same test on any two lines in one frame."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.geometry import Polyline, wrap_angle
from sim.world import World


@dataclass(frozen=True)
class Meeting:
    """A place where route ``src`` can be left for route ``dst``."""

    src: str
    dst: str
    at: float  # arc length along src where the mark is made (and where the robot leaves src)
    entry: float  # arc length along dst where it is entered
    turn: float  # radians, heading of dst at entry minus heading of src at the mark


TURNING = math.radians(30)  # a meeting with a larger turn is a crossing: the robot turns there


def route_meetings(world: World, near: float = 1.2, max_turn_deg: float = 100.0, step: float = 0.1) -> list[Meeting]:
    """Where each route can be left for another, from the routes' geometry: stretches of ``src``
    where ``dst`` passes within ``near`` metres, ahead of the robot, heading within
    ``max_turn_deg`` of it (also 1 m after the entry). One meeting per stretch. Where the routes
    run alongside (turn within :data:`TURNING`) it is marked where the stretch begins and the
    target is entered where the headings agree best; where they cross, it is marked at the
    crossing itself (the source point closest to the target), where the robot turns onto it."""
    lines = {r.name: Polyline.of(r.waypoints, r.closed) for r in world.routes}
    out: list[Meeting] = []
    for src in world.routes:
        for dst in world.routes:
            if dst.name != src.name:
                out += meetings_between(src.name, lines[src.name], dst.name, lines[dst.name], near, max_turn_deg, step)
    return out


def meetings_between(
    src: str,
    a: Polyline,
    dst: str,
    b: Polyline,
    near: float = 1.2,
    max_turn_deg: float = 100.0,
    step: float = 0.1,
    span: tuple[float, float] | None = None,
) -> list[Meeting]:
    """The meetings of :func:`route_meetings` between two lines in one frame: routes from a world
    file, or (for :mod:`tng_studio.navigation.propose`) two recorded paths aligned by images.
    ``span`` limits the search to that stretch of arc length along ``a``."""
    lo, hi = span if span is not None else (0.0, a.length)
    samples = np.arange(max(0.0, lo), min(a.length, hi), step)
    hits: list[tuple[float, float, float, float] | None] = []
    for s in samples:
        p = a.point_at(float(s))
        h = a.heading_at(float(s))
        sb, d = b.project(p)
        if d > near:
            hits.append(None)
            continue
        q = b.point_at(sb)
        ahead = (q[0] - p[0]) * math.cos(h) + (q[1] - p[1]) * math.sin(h)
        turn = wrap_angle(b.heading_at(sb) - h)
        # The target must keep that direction for a while after the entry (not be about
        # to turn back on itself at a corner).
        later = wrap_angle(b.heading_at(sb + 1.0) - h)
        ok = ahead >= -0.05 and max(abs(turn), abs(later)) <= math.radians(max_turn_deg)
        hits.append((float(s), sb, turn, d) if ok else None)
    return meetings_from_hits(src, dst, hits, a.closed and span is None)


def meetings_from_hits(src: str, dst: str, hits: list[tuple[float, float, float, float] | None], closed: bool) -> list[Meeting]:
    """One meeting per stretch of consecutive hits ``(s along src, s along dst, turn, distance)``
    (None where ``dst`` is not reachable), as :func:`route_meetings` marks them."""
    n = len(hits)
    if n == 0 or all(h is None for h in hits):
        return []
    # On a closed route start scanning just after a gap so a stretch across the seam stays whole.
    start = next((i for i in range(n) if hits[i] is None), 0) if closed else 0
    order = [(start + k) % n for k in range(n)] if closed else list(range(n))
    found, current = [], []
    for i in [*order, None]:
        h = hits[i] if i is not None else None
        if h is not None:
            current.append(h)
        elif current:
            # Alongside: enter the target where the source's heading is matched best within the stretch.
            entry = min(current, key=lambda c: abs(c[2]))
            if abs(entry[2]) <= TURNING:
                found.append(Meeting(src, dst, current[0][0], entry[1], entry[2]))
            else:  # a crossing: mark, leave and enter where the routes are closest
                cross = min(current, key=lambda c: c[3])
                found.append(Meeting(src, dst, cross[0], cross[1], cross[2]))
            current = []
    return found
