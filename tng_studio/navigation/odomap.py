"""One map of a teaching session: every pass placed by the robot's continuing odometry, corrected
where camera images show the same place twice.

Passes driven one after another without the robot being reset or carried share one odometry frame
(``Pass.odom_frame``), and the drive between them is kept as the odometry track. That is enough to
put passes that never see a place the same way (a 90-degree crossing; a loop driven against every
other) into one frame, which matching views alone cannot do. Odometry drifts, so:

1. **Rotation scale.** Skid-steer odometry miscounts turns. A pass that ends where it began (its
   last views match its first) turned a whole number of times; the project's passes together give
   the scale (:func:`rotation_scale`). The whole session is re-integrated with it.
2. **Pose graph.** The session is cut into pieces of :data:`PIECE_M` metres, each rigid. Odometry
   links consecutive pieces (across the drive between passes too), with an uncertainty that grows
   with the distance; verified view pairs (same place, nearly the same direction) link the pieces
   they are on. Least squares with a robust loss places every piece (:func:`solve`). View pairs
   that disagree with the odometry-only map by more than the gates are left out: that is how
   look-alike places metres apart are kept from folding the map.

Inputs are images and odometry only; the simulator's ground truth is never read here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from sim.geometry import wrap_angle
from tng_studio.store import Frame, Pass, ProjectStore

PIECE_M = 8.0  # metres of odometry per rigid piece of the pose graph
SCALE_RANGE = (0.8, 1.25)  # a rotation scale outside this is a wrong closure, not odometry
ODOM_POS = (0.02, 0.012)  # odometry position sigma: metres + fraction of the distance driven
ODOM_TURN = (math.radians(0.3), math.radians(0.06))  # heading sigma: radians + radians per metre
VIEW_POS = 0.5  # metres: where a matched view puts the other camera
VIEW_TURN = math.radians(3.0)


@dataclass(frozen=True)
class ViewLink:
    """Two frames that show the same place: ``b``'s camera is ``ahead`` metres in front of ``a``'s
    and turned ``yaw`` from it (from the keypoint match)."""

    a: int  # frame id
    b: int
    ahead: float
    yaw: float
    inliers: int
    same: bool  # both frames on one trajectory (a loop closed by driving it again)
    depth: float = 0.0  # metres: how far the matched scene is; the image shift counts b's sideways offset / depth as turn


@dataclass
class SessionMap:
    odom_frame: str
    rotation_scale: float
    closed_passes: int
    poses: dict[int, np.ndarray]  # frame id (minus the track id for the drive's views) -> (x, y, theta) in the map
    pass_frames: dict[int, list[Frame]]
    links_used: list[ViewLink] = field(default_factory=list)
    links_rejected: int = 0

    def path(self, pass_id: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(odometry distance along the pass, xy, theta) of a pass's frames in the map."""
        frames = self.pass_frames[pass_id]
        p = np.array([self.poses[f.id] for f in frames])
        return np.array([f.odom_distance for f in frames]), p[:, :2], p[:, 2]


def shared_frames(passes: Sequence[Pass]) -> dict[str, list[Pass]]:
    """The passes of each odometry frame that two or more passes share, in driving order."""
    by: dict[str, list[Pass]] = {}
    for p in passes:
        if p.odom_frame and p.odom0 is not None:
            by.setdefault(p.odom_frame, []).append(p)
    return {k: sorted(v, key=lambda p: (p.odom0 or (0, 0, 0, 0))[3]) for k, v in by.items() if len(v) >= 2}


# ---- the session's odometry, re-integrated ----------------------------------------------------


@dataclass
class _Session:
    d: np.ndarray  # odometry distance of every point, in driving order
    raw: np.ndarray  # (N, 3) raw odometry x, y, theta
    frame_at: dict[int, int]  # frame id -> index of its point
    pass_span: dict[int, tuple[int, int]]  # pass id -> [first, last] point index


def _session(store: ProjectStore, passes: Sequence[Pass], frames: dict[int, list[Frame]]) -> _Session:
    rows: list[tuple[float, float, float, float]] = []
    ids: list[int | None] = []
    spans: dict[int, tuple[int, int]] = {}
    prev_end: float | None = None
    for p in passes:
        assert p.odom0 is not None and p.odom_frame is not None
        ox, oy, oth, od = p.odom0
        if prev_end is not None:
            for t in store.track(p.odom_frame, prev_end, od):
                if prev_end < t.distance < od:
                    rows.append((t.distance, t.x, t.y, t.theta))
                    ids.append(-t.id if t.image else None)  # the drive's views: keyed by minus their track id
        c, s = math.cos(oth), math.sin(oth)
        first = len(rows)
        for f in frames[p.id]:
            rows.append((od + f.odom_distance, ox + c * f.odom_x - s * f.odom_y, oy + s * f.odom_x + c * f.odom_y, oth + f.odom_theta))
            ids.append(f.id)
        spans[p.id] = (first, len(rows) - 1)
        prev_end = rows[-1][0]
    a = np.array(rows, float).reshape(-1, 4)
    return _Session(a[:, 0], a[:, 1:], {fid: k for k, fid in enumerate(ids) if fid is not None}, spans)


def _integrate(ses: _Session, scale: float) -> np.ndarray:
    """The session's poses with every turn scaled by ``scale``."""
    raw = ses.raw
    th = np.unwrap(raw[:, 2])
    dth = np.diff(th)
    dd = np.diff(ses.d)
    mid_raw = th[:-1] + dth / 2
    dxy = np.diff(raw[:, :2], axis=0)
    sign = np.where(dxy[:, 0] * np.cos(mid_raw) + dxy[:, 1] * np.sin(mid_raw) < 0, -1.0, 1.0)
    theta = th[0] + np.concatenate([[0.0], np.cumsum(dth * scale)])
    mid = theta[:-1] + dth * scale / 2
    x = raw[0, 0] + np.concatenate([[0.0], np.cumsum(sign * dd * np.cos(mid))])
    y = raw[0, 1] + np.concatenate([[0.0], np.cumsum(sign * dd * np.sin(mid))])
    return np.stack([x, y, theta], axis=1)


def rotation_scale(turns: Sequence[float]) -> float:
    """The factor that makes each closed pass's counted turning (radians, signed) a whole number of
    turns; 1.0 when there is none or the answer is implausible."""
    counted = sum(abs(t) for t in turns)
    whole = sum(2 * math.pi * abs(round(t / (2 * math.pi))) for t in turns)
    if counted < math.pi or whole == 0:
        return 1.0
    k = whole / counted
    return k if SCALE_RANGE[0] <= k <= SCALE_RANGE[1] else 1.0


def pass_turn(ses: _Session, pass_id: int) -> float:
    lo, hi = ses.pass_span[pass_id]
    th = np.unwrap(ses.raw[lo : hi + 1, 2])
    return float(th[-1] - th[0])


# ---- the pose graph ---------------------------------------------------------------------------


def _compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pose ``a`` then ``b`` (rows of x, y, theta, broadcast)."""
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([a[..., 0] + c * b[..., 0] - s * b[..., 1], a[..., 1] + s * b[..., 0] + c * b[..., 1], a[..., 2] + b[..., 2]], axis=-1)


def _relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``b`` in the frame of ``a``."""
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, np.vectorize(wrap_angle)(b[..., 2] - a[..., 2])], axis=-1)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


@dataclass
class _Graph:
    piece: np.ndarray  # point index -> piece
    anchors0: np.ndarray  # (P, 3) each piece's first pose, odometry only
    local: np.ndarray  # (N, 3) each point in its piece's frame
    odom_meas: np.ndarray  # (P-1, 3) piece k+1 in piece k's frame, from odometry
    odom_sigma: np.ndarray  # (P-1, 3)
    odom_slope: np.ndarray  # (P-1, 3) d odom_meas / d rotation scale: the scale is solved for too


SCALE_STEP = 0.01  # relative change of the rotation scale the odometry's slope is measured over


def _pieces(ses: _Session, poses: np.ndarray, scale: float) -> _Graph:
    n = len(ses.d)
    piece = np.zeros(n, int)
    starts = {lo for lo, _ in ses.pass_span.values()}
    current, start_d = 0, ses.d[0]
    for k in range(1, n):
        if k in starts or ses.d[k] - start_d >= PIECE_M:
            current += 1
            start_d = ses.d[k]
        piece[k] = current
    first = np.searchsorted(piece, np.arange(current + 1))
    anchors = poses[first]
    local = _relative(anchors[piece], poses)
    meas = _relative(anchors[:-1], anchors[1:])
    dist = np.diff(ses.d[first])
    sigma = np.stack([ODOM_POS[0] + ODOM_POS[1] * dist, ODOM_POS[0] + ODOM_POS[1] * dist, ODOM_TURN[0] + ODOM_TURN[1] * dist], axis=1)
    other = _integrate(ses, scale * (1 + SCALE_STEP))[first]
    slope = (_relative(other[:-1], other[1:]) - meas) / (scale * SCALE_STEP)
    slope[:, 2] = _wrap(_relative(other[:-1], other[1:])[:, 2] - meas[:, 2]) / (scale * SCALE_STEP)
    return _Graph(piece, anchors, local, meas, sigma, slope)


def _residuals(
    x: np.ndarray, g: _Graph, la: np.ndarray, lb: np.ndarray, ahead: np.ndarray, yaw: np.ndarray, depth: np.ndarray
) -> np.ndarray:
    anchors, dk = x[:-1].reshape(-1, 3), x[-1]  # the pieces' poses, and the change of the rotation scale
    rel = _relative(anchors[:-1], anchors[1:]) if len(anchors) > 1 else np.zeros((0, 3))
    meas = g.odom_meas + dk * g.odom_slope
    r_odom = (rel - meas) / g.odom_sigma
    r_odom[:, 2] = _wrap(rel[:, 2] - meas[:, 2]) / g.odom_sigma[:, 2]
    r_fix = (anchors[0] - g.anchors0[0]) / 1e-3
    out = [r_odom.ravel(), r_fix]
    if len(la):
        pa = _compose(anchors[g.piece[la]], g.local[la])
        pb = _compose(anchors[g.piece[lb]], g.local[lb])
        want = pa[:, :2] + ahead[:, None] * np.stack([np.cos(pa[:, 2]), np.sin(pa[:, 2])], axis=1)
        out.append(((pb[:, :2] - want) / VIEW_POS).ravel())
        out.append(_wrap(pb[:, 2] - pa[:, 2] + _parallax(pa, pb, depth) - yaw) / VIEW_TURN)
    return np.concatenate(out)


def _parallax(pa: np.ndarray, pb: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """The image shift (radians) that ``b``'s camera standing to the side of ``a``'s adds to the
    turn a matched view measures: sideways offset over the scene's depth (0 where depth is 0)."""
    side = -np.sin(pa[:, 2]) * (pb[:, 0] - pa[:, 0]) + np.cos(pa[:, 2]) * (pb[:, 1] - pa[:, 1])
    return np.where(depth > 0, side / np.maximum(depth, 1e-6), 0.0)


def _sparsity(g: _Graph, la: np.ndarray, lb: np.ndarray) -> lil_matrix:
    p = len(g.anchors0)
    rows = 3 * (p - 1) + 3 + 3 * len(la)
    m = lil_matrix((rows, 3 * p + 1), dtype=np.int8)
    for k in range(p - 1):
        m[3 * k : 3 * k + 3, 3 * k : 3 * k + 6] = 1
        m[3 * k : 3 * k + 3, 3 * p] = 1
    r = 3 * (p - 1)
    m[r : r + 3, 0:3] = 1
    r += 3
    for i, (a, b) in enumerate(zip(g.piece[la], g.piece[lb], strict=True)):
        for row in (r + 2 * i, r + 2 * i + 1, r + 2 * len(la) + i):
            m[row, 3 * a : 3 * a + 3] = 1
            m[row, 3 * b : 3 * b + 3] = 1
    return m


def _solve(g: _Graph, la: np.ndarray, lb: np.ndarray, ahead: np.ndarray, yaw: np.ndarray, depth: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """The pieces' poses and the change of the rotation scale (the last element)."""
    res = least_squares(
        _residuals,
        x0,
        jac_sparsity=_sparsity(g, la, lb),
        loss="soft_l1",
        f_scale=2.0,
        args=(g, la, lb, ahead, yaw, depth),
        max_nfev=60,
        x_scale="jac",
    )
    return np.asarray(res.x)


# Per round of solving: the view pairs the map so far agrees with to within (metres, radians), and
# whether pairs across trajectories take part. Laps of one trajectory close first, wide open (the
# odometry-only map may be metres off by then); pairs across trajectories join once those hold.
GATES = ((10.0, math.radians(40), False), (4.0, math.radians(20), True), (1.5, math.radians(8), True))


def odometry_map(store: ProjectStore, passes: Sequence[Pass], frames: dict[int, list[Frame]], closed: set[int]) -> SessionMap:
    """The map of one odometry frame's ``passes`` from odometry alone, with the rotation scale the
    ``closed`` passes (whose end matches their start) give: the prior that view pairs are looked
    for in and checked against."""
    ses = _session(store, passes, frames)
    scale = rotation_scale([pass_turn(ses, p.id) for p in passes if p.id in closed])
    poses = _integrate(ses, scale)
    out = {fid: poses[k] for fid, k in ses.frame_at.items()}
    return SessionMap(passes[0].odom_frame or "", scale, len(closed), out, {p.id: frames[p.id] for p in passes})


def solve(
    store: ProjectStore, passes: Sequence[Pass], frames: dict[int, list[Frame]], links: Sequence[ViewLink], closed: set[int]
) -> SessionMap:
    """The map of one odometry frame's ``passes``, corrected by the view pairs ``links``."""
    ses = _session(store, passes, frames)
    scale = rotation_scale([pass_turn(ses, p.id) for p in passes if p.id in closed])
    poses = _integrate(ses, scale)
    g = _pieces(ses, poses, scale)
    known = [lk for lk in links if lk.a in ses.frame_at and lk.b in ses.frame_at]
    ia = np.array([ses.frame_at[lk.a] for lk in known], int)
    ib = np.array([ses.frame_at[lk.b] for lk in known], int)
    ahead = np.array([lk.ahead for lk in known], float)
    yaw = np.array([lk.yaw for lk in known], float)
    depth = np.array([lk.depth for lk in known], float)
    x = np.concatenate([g.anchors0.ravel(), [0.0]])
    same = np.array([lk.same for lk in known], bool)
    keep = np.zeros(len(known), bool)
    for gate_m, gate_turn, cross in GATES:
        # Which view pairs does the current map agree with? Those take part in the next solve.
        anchors = x[:-1].reshape(-1, 3)
        pa = _compose(anchors[g.piece[ia]], g.local[ia]) if len(ia) else np.zeros((0, 3))
        pb = _compose(anchors[g.piece[ib]], g.local[ib]) if len(ib) else np.zeros((0, 3))
        if len(ia):
            want = pa[:, :2] + ahead[:, None] * np.stack([np.cos(pa[:, 2]), np.sin(pa[:, 2])], axis=1)
            err = np.linalg.norm(pb[:, :2] - want, axis=1)
            turn = np.abs(_wrap(pb[:, 2] - pa[:, 2] + _parallax(pa, pb, depth) - yaw))
            keep = (err <= gate_m) & (turn <= gate_turn) & (same | cross)
        x = _solve(g, ia[keep], ib[keep], ahead[keep], yaw[keep], depth[keep], x)
    anchors = x[:-1].reshape(-1, 3)
    final = _compose(anchors[g.piece], g.local)
    out = {fid: final[k] for fid, k in ses.frame_at.items()}
    used = [lk for lk, k in zip(known, keep, strict=True) if k]
    by_pass = {p.id: frames[p.id] for p in passes}
    return SessionMap(passes[0].odom_frame or "", scale + float(x[-1]), len(closed), out, by_pass, used, len(known) - len(used))
