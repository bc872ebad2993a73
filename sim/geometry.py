"""Planar geometry shared by the expert, the clearance sensor and the maps (pure numpy).

Units: metres and radians throughout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim.world import Pose2D, Vec2


def wrap_angle(a: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


@dataclass(frozen=True)
class Polyline:
    """A route or path as a polyline with cumulative arc length; ``closed`` joins end to start."""

    points: np.ndarray  # (N, 2)
    closed: bool
    seg_lengths: np.ndarray = field(init=False, repr=False)
    cumulative: np.ndarray = field(init=False, repr=False)  # (N,) arc length at each point
    length: float = field(init=False)

    def __post_init__(self) -> None:
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        object.__setattr__(self, "seg_lengths", seg)
        object.__setattr__(self, "cumulative", np.concatenate([[0.0], np.cumsum(seg)]))
        object.__setattr__(self, "length", float(seg.sum()))

    @classmethod
    def of(cls, points: tuple[Vec2, ...] | list[Vec2] | np.ndarray, closed: bool) -> Polyline:
        pts = np.asarray(points, dtype=np.float64)
        if closed and np.linalg.norm(pts[0] - pts[-1]) > 1e-9:
            pts = np.vstack([pts, pts[:1]])
        return cls(points=pts, closed=closed)

    def wrap(self, s: float) -> float:
        """Arc length wrapped onto the line (modulo for closed lines, clamped for open ones)."""
        if self.closed:
            return s % self.length
        return min(max(s, 0.0), self.length)

    def point_at(self, s: float) -> np.ndarray:
        s = self.wrap(s)
        i = self._segment(s)
        t = (s - self.cumulative[i]) / max(float(self.seg_lengths[i]), 1e-12)
        return self.points[i] + t * (self.points[i + 1] - self.points[i])

    def _segment(self, s: float) -> int:
        i = int(np.searchsorted(self.cumulative, s, side="right")) - 1
        return min(max(i, 0), len(self.points) - 2)

    def heading_at(self, s: float) -> float:
        i = self._segment(self.wrap(s))
        d = self.points[i + 1] - self.points[i]
        return math.atan2(float(d[1]), float(d[0]))

    def straight_at(self, s: float, within_m: float, max_turn_deg: float = 10.0) -> bool:
        """The line's heading ``within_m`` before and after ``s`` is within ``max_turn_deg`` of its
        heading at ``s``: a place where a heading along the line is well defined (not a corner)."""
        here = self.heading_at(s)
        return max(abs(wrap_angle(self.heading_at(s + k) - here)) for k in (-within_m, within_m)) <= math.radians(max_turn_deg)

    def pose_at(self, s: float) -> Pose2D:
        p = self.point_at(s)
        return Pose2D(float(p[0]), float(p[1]), self.heading_at(s))

    def project(self, xy: Vec2 | np.ndarray, near: float | None = None, window: float = 3.0) -> tuple[float, float]:
        """Closest point on the line as (arc length, distance). With ``near``, only segments within
        ``window`` metres of arc length around it are searched (so a route that passes the same
        place twice is followed in order)."""
        p = np.asarray(xy, dtype=np.float64)
        a, b = self.points[:-1], self.points[1:]
        ab = b - a
        t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0, 1)
        closest = a + t[:, None] * ab
        dist = np.linalg.norm(closest - p, axis=1)
        s = self.cumulative[:-1] + t * self.seg_lengths
        if near is not None:
            gap = np.abs(s - near)
            if self.closed:
                gap = np.minimum(gap, self.length - gap)
            # Segments that straddle the window still qualify through their closest point.
            seg_lo, seg_hi = self.cumulative[:-1], self.cumulative[1:]
            overlap = (seg_hi >= near - window) & (seg_lo <= near + window)
            if self.closed:
                overlap |= (seg_hi >= near - window + self.length) | (seg_lo <= near + window - self.length)
            mask = (gap <= window) | overlap
            if mask.any():
                dist = np.where(mask, dist, np.inf)
        i = int(np.argmin(dist))
        return float(s[i]), float(dist[i])


def rectangle_corners(cx: float, cy: float, theta: float, length: float, width: float) -> np.ndarray:
    """Corners (4, 2) of an oriented rectangle, counter-clockwise."""
    c, s = math.cos(theta), math.sin(theta)
    hl, hw = length / 2, width / 2
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + np.array([cx, cy])


def _segment_distances(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Distance between segment pairs (broadcast over leading axes), assuming no crossing."""

    def point_seg(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        ab = b - a
        t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0, 1)
        return np.linalg.norm(a + t[..., None] * ab - p, axis=-1)

    return np.minimum.reduce([point_seg(p0, q0, q1), point_seg(p1, q0, q1), point_seg(q0, p0, p1), point_seg(q1, p0, p1)])


def _inside(points: np.ndarray, polys: np.ndarray) -> np.ndarray:
    """Whether points (M, K, 2) lie inside convex counter-clockwise 4-gons (M, 4, 2): (M, K)."""
    edges = np.roll(polys, -1, axis=1) - polys  # (M, 4, 2)
    rel = points[:, :, None, :] - polys[:, None, :, :]  # (M, K, 4, 2)
    cross = edges[:, None, :, 0] * rel[..., 1] - edges[:, None, :, 1] * rel[..., 0]
    return (cross >= -1e-12).all(-1)


def _crossing(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Whether segment pairs properly intersect (broadcast over leading axes)."""

    def orient(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
        return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])

    d1, d2 = orient(q0, q1, p0), orient(q0, q1, p1)
    d3, d4 = orient(p0, p1, q0), orient(p0, p1, q1)
    return (d1 * d2 < 0) & (d3 * d4 < 0)


def rectangles_clearance(robot: np.ndarray, obstacles: np.ndarray) -> float:
    """Smallest gap in metres between a convex 4-gon ``robot`` (4, 2) and obstacle 4-gons (M, 4, 2);
    0 when they touch or overlap."""
    if len(obstacles) == 0:
        return math.inf
    m = len(obstacles)
    r0 = robot[None, :, None, :]
    r1 = np.roll(robot, -1, axis=0)[None, :, None, :]
    o0 = obstacles[:, None, :, :]
    o1 = np.roll(obstacles, -1, axis=1)[:, None, :, :]
    gap = _segment_distances(r0, r1, o0, o1).min(axis=(1, 2))
    robots = np.broadcast_to(robot, (m, 4, 2))
    overlap = _inside(robots, obstacles).any(-1) | _inside(obstacles, robots).any(-1) | _crossing(r0, r1, o0, o1).any(axis=(1, 2))
    return float(np.where(overlap, 0.0, gap).min())


def offset_polyline(points: tuple[Vec2, ...] | list[Vec2], closed: bool, left: float) -> tuple[Vec2, ...]:
    """The polyline shifted ``left`` metres to its left (negative: right), with mitred corners."""
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    out: list[Vec2] = []
    for i in range(n):
        has_prev, has_next = closed or i > 0, closed or i < n - 1
        d_prev = pts[i] - pts[i - 1] if has_prev else pts[(i + 1) % n] - pts[i]
        d_next = pts[(i + 1) % n] - pts[i] if has_next else d_prev
        d_prev, d_next = d_prev / np.linalg.norm(d_prev), d_next / np.linalg.norm(d_next)
        n_prev = np.array([-d_prev[1], d_prev[0]]) * left
        n_next = np.array([-d_next[1], d_next[0]]) * left
        det = d_prev[0] * -d_next[1] - d_prev[1] * -d_next[0]
        if abs(det) < 1e-9:  # straight on
            p = pts[i] + n_prev
        else:  # where the two shifted segments meet
            rhs = (pts[i] + n_next) - (pts[i] + n_prev)
            t = (rhs[0] * -d_next[1] - rhs[1] * -d_next[0]) / det
            p = pts[i] + n_prev + t * d_prev
        out.append((float(p[0]), float(p[1])))
    return tuple(out)
