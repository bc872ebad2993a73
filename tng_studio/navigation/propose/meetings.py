"""Where one recorded path can be left for another, both on one map (:func:`path_meetings`), and
the votes such meetings cast, grouped into one proposal per place (:func:`group_votes`)."""

from __future__ import annotations

import itertools
import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sim.geometry import Polyline, wrap_angle
from tng_studio.teach import TURNING, Meeting, meetings_from_hits

GROUP_M = 3.0  # votes of one directed pair further apart than this along i are separate proposals


@dataclass(frozen=True)
class Vote:
    """One pass pair's meeting on the map: ``src`` is left at ``at_m`` metres of odometry along its
    pass ``src_pass`` for ``dst``, entered at ``entry_m`` with a ``turn`` (radians)."""

    src: str
    dst: str
    at_m: float
    entry_m: float
    turn: float
    src_pass: int
    pairs: int  # view pairs that tie the two trajectories together on the map
    alongside_m: float  # how far the two paths run together after the meeting


def stretches(values: np.ndarray, gap: float) -> list[np.ndarray]:
    """Indices of ``values`` in groups along them, a new group after a gap larger than ``gap``."""
    order = np.argsort(values)
    groups, cur = [], [order[0]]
    for i, j in itertools.pairwise(order):
        if values[j] - values[i] > gap:
            groups.append(np.array(cur))
            cur = []
        cur.append(j)
    groups.append(np.array(cur))
    return groups


def circular_median(angles: np.ndarray) -> float:
    """The median of angles (radians), measured around their circular mean."""
    ref = math.atan2(float(np.sin(angles).mean()), float(np.cos(angles).mean()))
    return wrap_angle(ref + float(np.median([wrap_angle(float(a) - ref) for a in angles])))


ROUTE_NEAR = 1.2  # metres: how near route lines pass at a meeting (teach.route_meetings)
PATH_NEAR = 2.2  # metres: a recorded path this near another can be left for it
PATH_AFTER = 1.5  # metres along the other path after the nearest point, where its heading is read
PATH_BACK = 0.3  # metres the other path's nearest point may lie behind the robot
PATH_TURN = math.radians(100)  # the other path, once entered, heads at most this far from the robot
PATH_ENTERING = math.radians(150)  # and right where it is entered not back the way the robot came (a driven corner is cut)
CORNER_BEFORE, CORNER_AFTER = 1.0, 3.0  # metres of the other path before and after its nearest point where its corner is read
CORNER_TURN = math.radians(60)  # the other path turns at least this much there: a corner
CORNER_A = 1.5  # metres before and after where the robot's own turn there is read
ALONGSIDE_AHEAD = 0.8  # an alongside mark is not moved to where the robot's path this far on...
ALONGSIDE_OWN_TURN = math.radians(25)  # ...heads this much away from its heading there (its own corner)


def _headings(line: Polyline, s: np.ndarray, half: float = 0.5) -> np.ndarray:
    """Directions of a line around arc lengths ``s`` (over +-``half`` metres: recorded paths wiggle)."""
    ahead = np.array([line.point_at(float(x + half)) for x in s])
    behind = np.array([line.point_at(float(x - half)) for x in s])
    d = ahead - behind
    return np.arctan2(d[:, 1], d[:, 0])


def path_meetings(src: str, a: Polyline, dst: str, b: Polyline, step: float = 0.2) -> list[Meeting]:
    """Where recorded path ``a`` can be left for recorded path ``b`` (both in one map): ``b`` passes
    within :data:`PATH_NEAR` of it, not behind the robot, and heads within :data:`PATH_TURN` of it
    from where it is entered on. :func:`teach.meetings_between` asks the same of a world's route lines, whose
    corners are sharp and lanes exact; a driven path cuts corners and wanders, so the test reads
    the headings over a metre and the target's heading after its corner."""
    s = np.arange(0.0, a.length, step)
    if len(s) == 0 or b.length <= 0:
        return []
    pts = np.array([a.point_at(float(x)) for x in s])
    h = _headings(a, s)
    seg_a, seg_b = b.points[:-1], b.points[1:]
    ab = seg_b - seg_a
    t = np.clip(np.einsum("pij,ij->pi", pts[:, None, :] - seg_a[None], ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0, 1)
    closest = seg_a[None] + t[..., None] * ab[None]
    dist = np.linalg.norm(closest - pts[:, None, :], axis=2)
    k = np.argmin(dist, axis=1)
    d = dist[np.arange(len(s)), k]
    sb = b.cumulative[k] + t[np.arange(len(s)), k] * b.seg_lengths[k]
    q = closest[np.arange(len(s)), k]
    ahead = np.einsum("pi,pi->p", q - pts, np.stack([np.cos(h), np.sin(h)], axis=1))
    turn = (_headings(b, sb + PATH_AFTER) - h + np.pi) % (2 * np.pi) - np.pi
    entering = (_headings(b, sb + 0.6) - h + np.pi) % (2 * np.pi) - np.pi  # not first the other way, then round a corner
    ok = (d <= PATH_NEAR) & (ahead >= -PATH_BACK) & (np.abs(turn) <= PATH_TURN) & (np.abs(entering) <= PATH_ENTERING)
    # Round the outside of the other path's corner, the robot may enter it after that corner: the
    # route lines' meeting test enters a corner's vertex from outside it. A driven path cuts its
    # corner, so where it is nearest it still heads back the way the robot came; read it after.
    before, after = _headings(b, sb - CORNER_BEFORE), _headings(b, sb + CORNER_AFTER)
    b_turn = (after - before + np.pi) % (2 * np.pi) - np.pi
    turn_after = (after - h + np.pi) % (2 * np.pi) - np.pi
    a_turn = (_headings(a, s + CORNER_A) - _headings(a, s - CORNER_A) + np.pi) % (2 * np.pi) - np.pi
    # Both at a corner, turning opposite ways (they run against each other round it).
    both = (np.abs(b_turn) >= CORNER_TURN) & (np.abs(a_turn) >= CORNER_TURN) & (np.sign(a_turn) == -np.sign(b_turn))
    corner = ~ok & (d <= PATH_NEAR) & (ahead >= -PATH_BACK) & both & (np.abs(turn_after) <= PATH_TURN)
    for c in np.flatnonzero(corner):
        corner[c] = _outside(a, float(s[c]), b, float(b_turn[c]))
    turn = np.where(corner, turn_after, turn)
    ok = ok | corner
    hits = [(float(s[i]), float(sb[i]), float(turn[i]), float(d[i])) if ok[i] else None for i in range(len(s))]
    out = []
    for m in meetings_from_hits(src, dst, hits, a.closed):
        if abs(m.turn) <= TURNING:
            # Where one path continues into the other the stretch begins where they come within
            # PATH_NEAR; the robot leaves where they are as close as route lines are at a meeting,
            # but before its own path turns away: a mark in the source's corner hands the robot to
            # the target's controller already turning, and it turns on past the target's lane.
            i = round(m.at / step) % len(s)
            for _ in range(len(s)):
                if not ok[i] or d[i] <= ROUTE_NEAR:
                    break
                j = (i + 1) % len(s)
                if abs(wrap_angle(float(_headings(a, s[j : j + 1] + ALONGSIDE_AHEAD)[0] - h[j]))) > ALONGSIDE_OWN_TURN:
                    break
                i = j
            if ok[i]:
                m = Meeting(m.src, m.dst, float(s[i]), m.entry, m.turn)
        out.append(m)
    return out


CORNER_LEGS = (-5.0, -4.0, -3.0, -2.0, 2.0, 3.0, 4.0, 5.0)  # metres of the robot's path around its corner read for its side


def _outside(a: Polyline, at: float, b: Polyline, b_turn: float) -> bool:
    """Whether path ``a`` goes round the outside of the corner of ``b`` near ``a``'s point ``at``
    (``b`` turning by ``b_turn`` there). Read on the two legs either side of the corner, which the
    map places better than the corners' cut arcs, which may cross."""
    side = 0.0
    for o in CORNER_LEGS:
        p = a.point_at(at + o)
        sb, _ = b.project(p)
        q, hb = b.point_at(sb), b.heading_at(sb)
        side += math.cos(hb) * (p[1] - q[1]) - math.sin(hb) * (p[0] - q[0])  # > 0: left of b
    return side * math.copysign(1.0, b_turn) < 0  # outside a right turn is to its left


def alongside(a: Polyline, b: Polyline, at: float, near: float = 1.2) -> float:
    """Metres of ``a`` after ``at`` that stay within ``near`` of ``b`` heading the same way."""
    s = at
    while s < a.length:
        sb, d = b.project(a.point_at(s))
        if d > near or abs(wrap_angle(b.heading_at(sb) - a.heading_at(s))) > TURNING:
            break
        s += 0.25
    return s - at


def group_votes(votes: Sequence[Vote]) -> list[list[Vote]]:
    """The votes of each directed pair ``src -> dst`` grouped along ``src`` (:data:`GROUP_M`): one
    group a proposal."""
    by_edge: dict[tuple[str, str], list[Vote]] = defaultdict(list)
    for v in votes:
        by_edge[(v.src, v.dst)].append(v)
    out = []
    for key in sorted(by_edge):
        vs = by_edge[key]
        for idx in stretches(np.array([v.at_m for v in vs]), GROUP_M):
            out.append([vs[i] for i in idx])
    return out
