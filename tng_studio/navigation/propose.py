"""Automatic graph construction: where taught trajectories meet, found from images and odometry.

The paper leaves "fully automatic environment graph construction" to future work; marking
intersections is most of an operator's effort. :func:`propose_graph` proposes the edges from the
recorded passes alone (never the simulator's ground truth).

**Passes taught in one session** (the robot never reset or carried between them, so they share
its odometry: ``record --continuous``, or an operator driving from one pass to the next) are put
on one map by :mod:`tng_studio.navigation.odomap`: the odometry, with its rotation scale from the
passes that close, corrected by view pairs found near each other on the odometry-only map (between
laps, between trajectories, and between the drive between passes and the passes it follows).
:func:`path_meetings` then finds where each mapped pass can be left for another, and a meeting
that a third of the two trajectories' pass pairs see becomes a proposal (``_map_votes``).

**Passes that share no odometry** (each from a fresh start, as before schema 4) can only be aligned
by matched views, in pairs; that finds few of the office's meetings (see the README):

1. **Samples.** Every complete pass is sampled every :data:`SAMPLE_M` metres of odometry and
   wherever it turned by :data:`SAMPLE_TURN` since the last sample (corners are where routes meet).
2. **Retrieval.** Each sample's pooled encoder features (the training cache when it is current,
   else encoded now), centred on the project's mean and normalised; for every pair of
   trajectories the :data:`TOP_K` most similar samples of the other, both ways.
3. **Verification.** ORB keypoints and a RANSAC homography between the two frames, as the
   intersection recogniser does, with a stricter floor (:data:`MIN_INLIERS`). A verified pair
   shows the same place, seen in nearly the same direction.
4. **Alignment.** Per pair of passes and stretch of verified pairs: the rotation between the two
   passes' odometry frames (their headings, corrected by the image shift of the homography) and the
   translation (median over the pairs). Within a few metres odometry drifts little.
5. **Meetings.** On the two aligned recorded paths, the same test as :func:`teach.route_meetings`
   applies to routes: where ``i`` passes within 1.2 m of ``j``, ahead and heading within 100° of
   it. Every (pass pair, stretch) votes; the votes of one directed pair ``i -> j`` are grouped
   along ``i`` into proposals with the median mark, entry and turn.
6. **Snapshots and warnings.** Each proposal takes three frames before its mark from the two
   passes with the most evidence (as a hand mark does), and is checked for what the paper warns
   about: its snapshots firing far from the mark on ``i`` (likely false fires), and ``i`` and ``j``
   running together for metres (the classifier confuses them there). Each warning has a picture.

Proposals are saved in ``<project>/proposals/`` (JSON and pictures); accepting one adds its edge and
snapshots like a hand mark (``marked_by="proposed"``).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from sim.bullet import CameraSpec
from sim.geometry import Polyline, wrap_angle
from tng_studio.errors import TngError
from tng_studio.learning.features import FEATURES_VERSION, cache_dir, cache_is_current, frames_signature, split_passes
from tng_studio.learning.recogniser import Features, FeatureSettings, Recogniser, RecogniserSettings, describe
from tng_studio.store import Frame, ProjectStore
from tng_studio.teach import SNAPSHOT_FRAMES, SNAPSHOT_SPACING, TURNING, Meeting, meetings_between, meetings_from_hits

SAMPLE_M = 0.6  # metres of odometry between samples
SAMPLE_TURN = math.radians(12)  # or this much turning since the last sample
TOP_K = 4  # retrieval candidates per sample and other trajectory, both ways
MIN_INLIERS = 14  # homography inliers for two frames to show the same place (the recogniser's floor is 10)
# Views of one place from metres apart: more keypoints over more pyramid levels than the recogniser uses.
MATCH_FEATURES = FeatureSettings(n_features=500, n_levels=6)
WINDOW_M = 6.0  # metres of each path around a stretch of verified pairs used for the alignment
GAP_M = 4.0  # verified pairs further apart than this along a pass start a new stretch
CHAIN_M = 8.0  # two links into one pass this close (odometry metres along it) meet at one place
GROUP_M = 3.0  # votes of one directed pair further apart than this along i are separate proposals
MIN_LINK_PAIRS = 3  # verified view pairs a stretch needs before it aligns two passes
MIN_VOTES = 2  # (pass pair, stretch) votes a proposal needs
ALONGSIDE_M = 5.0  # running together at least this far: not proposed, shown as look-alike places
FALSE_FIRE_CHECKS = 60  # far frames of src most like the snapshots that are checked with keypoints
FAR_M = 3.0  # a snapshot firing on i further than this from the mark is a likely false fire
DEFAULT_DEPTH_M = 6.5  # forward metres per unit of spread when a project has too few pairs to calibrate it (office: 5.6-7.1)
HFOV_DEG = CameraSpec().hfov_deg  # the robot camera's horizontal field of view


class ProposalError(TngError):
    """Proposing the graph is impossible (e.g. fewer than two recorded trajectories)."""


@dataclass(frozen=True)
class ProposalWarning:
    # "false-fire", "alongside" (look-alike places), "blank" (snapshots without keypoints), and for
    # the placement on the map "indirect" (tied by views through others) or "odometry-only"
    kind: str
    text: str
    picture: str  # path relative to the project folder


@dataclass
class Proposal:
    id: int
    src: str
    dst: str
    at_m: float  # odometry metres along src where the robot leaves it
    entry_m: float  # odometry metres along dst where it is entered
    turn: float  # radians from src's heading at the mark to dst's at the entry
    snapshot_frames: list[list[int]]  # frame ids: one list of images per snapshot (pass)
    confidence: float  # 0-1
    votes: int  # (pass pair, stretch) alignments that found this meeting
    pairs: int  # verified frame pairs behind those votes
    median_inliers: float
    alongside_m: float  # how far src and dst run together after the mark (0 at a crossing)
    warnings: list[ProposalWarning] = field(default_factory=list)
    status: str = "proposed"  # proposed, accepted, or ambiguous (look-alike places, not proposed)

    mapped: bool = False  # found on the map of passes sharing odometry (else by aligning matched views)

    @property
    def kind(self) -> str:
        return "alongside" if abs(self.turn) <= TURNING else "crossing"

    @property
    def evidence(self) -> str:
        if self.mapped:
            return f"{self.votes} pass pair(s) on the odometry map; {self.pairs} view pair(s) tie {self.src} and {self.dst} together"
        return f"{self.votes} alignments of {self.pairs} matched views, median {self.median_inliers:.0f} inliers"


@dataclass
class ProposalSet:
    project: str
    created: float
    seconds: float
    samples: int
    verified: int
    candidates: int
    proposals: list[Proposal]
    timings: dict[str, float]
    ambiguous: list[Proposal] = field(default_factory=list)  # look-alike places: not proposed, shown with a picture

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# ---- samples ----------------------------------------------------------------------------------


@dataclass
class _Samples:
    """The sampled frames of one trajectory, over all its complete passes."""

    name: str
    frames: list[Frame]
    pass_ids: np.ndarray
    s: np.ndarray  # odometry distance along the pass
    pooled: np.ndarray  # (N, D)
    features: list[Features | None]


def _sample(frames: Sequence[Frame]) -> list[int]:
    keep, last = [], None
    for k, f in enumerate(frames):
        if (
            last is None
            or f.odom_distance - last.odom_distance >= SAMPLE_M
            or abs(wrap_angle(f.odom_theta - last.odom_theta)) >= SAMPLE_TURN
        ):
            keep.append(k)
            last = f
    return keep


def _normalised(pooled: np.ndarray, mean: np.ndarray) -> np.ndarray:
    """Pooled features centred on the project's mean and of unit length (cosine similarity)."""
    x = pooled - mean
    return np.asarray(x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-9), np.float32)


def _pooled(
    store: ProjectStore,
    frames: Sequence[Frame],
    picked: Sequence[int],
    pass_id: int,
    encode: Callable[[np.ndarray], np.ndarray],
    encoder_id: str,
) -> np.ndarray:
    """Pooled features of the picked frames: from the training cache when it is current, else encoded now."""
    path = cache_dir(store, encoder_id) / f"pass-{pass_id}.npz"
    if cache_is_current(path, frames_signature(frames, FEATURES_VERSION)):
        with np.load(path) as d:
            return np.asarray(d["pooled"][list(picked)], np.float32)
    out = []
    for i in range(0, len(picked), 64):
        chunk = picked[i : i + 64]
        out.append(encode(np.stack([store.load_image(frames[k].image) for k in chunk])))
    return np.concatenate(out).astype(np.float32)


def _collect(store: ProjectStore, encode: Callable[[np.ndarray], np.ndarray], encoder_id: str, only: set[int] | None) -> list[_Samples]:
    out = []
    for t in store.trajectories():
        frames_all: list[Frame] = []
        pass_ids, s, pooled = [], [], []
        for p in store.passes(t.id):
            if p.status != "complete" or (only is not None and p.id not in only):
                continue
            frames = store.frames(p.id)
            picked = _sample(frames)
            if not picked:
                continue
            pooled.append(_pooled(store, frames, picked, p.id, encode, encoder_id))
            for k in picked:
                frames_all.append(frames[k])
                pass_ids.append(p.id)
                s.append(frames[k].odom_distance)
        if frames_all:
            out.append(_Samples(t.name, frames_all, np.array(pass_ids), np.array(s), np.concatenate(pooled), [None] * len(frames_all)))
    return out


# ---- verification --------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Pair:
    a: int  # sample index in trajectory A
    b: int  # sample index in trajectory B
    inliers: int
    yaw: float  # radians: B's camera heading minus A's, from the homography's image shift
    spread: float  # log of how much wider B's inliers spread than A's: > 0 when B is nearer the scene (ahead)


def _features(store: ProjectStore, smp: _Samples, k: int, settings: FeatureSettings) -> Features:
    f = smp.features[k]
    if f is None:
        f = describe(store.load_image(smp.frames[k].image), settings)
        smp.features[k] = f
    return f


def _verify(store: ProjectStore, A: _Samples, B: _Samples, a: int, b: int, settings: RecogniserSettings) -> _Pair | None:
    fa = _features(store, A, a, settings.features)
    fb = _features(store, B, b, settings.features)
    if fa.count < MIN_INLIERS or fb.count < MIN_INLIERS:
        return None
    m = Recogniser([fb], settings).match(fa)
    if not m.score.accepted or m.score.inliers < MIN_INLIERS:
        return None
    return _Pair(a, b, m.score.inliers, m.turn(HFOV_DEG) or 0.0, m.spread() or 0.0)


@dataclass(frozen=True)
class ViewModel:
    """How two views of one place match, calibrated on the project's own passes: pairs of samples
    of one pass on a straight stretch, whose offset odometry gives."""

    depth_m: float  # forward metres per unit of :attr:`_Pair.spread`
    pairs: int  # calibration pairs that matched


OFFSET_RANGE = (0.6, 3.0)  # metres between the calibration pairs' views


def calibrate_views(store: ProjectStore, samples: Sequence[_Samples], settings: RecogniserSettings, limit: int = 240) -> ViewModel:
    """The :class:`ViewModel` of a project: how far ahead a matched view is, in metres per unit of
    spread (checked against the simulator's ground truth: docs/results/design-choices.md). Inliers
    are not used to tell look-alike places from one place: they do not separate them."""
    got: list[tuple[float, float]] = []  # (metres ahead, spread)
    per = max(1, limit // max(1, len(samples)))
    for smp in samples:
        mine = 0
        for k in range(0, len(smp.frames), 2):
            if mine >= per:
                break
            for j in range(k + 1, min(k + 6, len(smp.frames))):
                if smp.pass_ids[j] != smp.pass_ids[k]:
                    break
                fa, fb = smp.frames[k], smp.frames[j]
                ahead = fb.odom_distance - fa.odom_distance
                if abs(wrap_angle(fb.odom_theta - fa.odom_theta)) > math.radians(5) or not OFFSET_RANGE[0] <= ahead <= OFFSET_RANGE[1]:
                    continue
                pr = _verify(store, smp, smp, k, j, settings)
                if pr is not None:
                    got.append((ahead, pr.spread))
                    mine += 1
    arr = np.array(got, float).reshape(-1, 2)
    den = float(np.sum(arr[:, 1] ** 2))
    depth = float(np.clip(np.sum(arr[:, 0] * arr[:, 1]) / den, 2.0, 30.0)) if len(arr) >= 10 and den > 0 else DEFAULT_DEPTH_M
    return ViewModel(depth, len(arr))


def _candidates(A: _Samples, B: _Samples, top_k: int) -> set[tuple[int, int]]:
    sim = A.pooled @ B.pooled.T
    out: set[tuple[int, int]] = set()
    k = min(top_k, sim.shape[1])
    for a, row in enumerate(np.argpartition(-sim, k - 1, axis=1)[:, :k]):
        out.update((a, int(b)) for b in row)
    k = min(top_k, sim.shape[0])
    for b, col in enumerate(np.argpartition(-sim.T, k - 1, axis=1)[:, :k]):
        out.update((int(a), b) for a in col)
    return out


# ---- alignment and meetings -------------------------------------------------------------------


@dataclass(frozen=True)
class _Vote:
    src: str
    dst: str
    at_m: float
    entry_m: float
    turn: float
    src_pass: int
    pairs: int
    inliers: float
    alongside_m: float
    chained: bool = False


def _path(frames: Sequence[Frame], lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """(s, xy) of a pass's frames with odometry distance in [lo, hi], about every 0.1 m."""
    s, xy, last = [], [], -1e9
    for f in frames:
        if lo <= f.odom_distance <= hi and f.odom_distance - last >= 0.1:
            s.append(f.odom_distance)
            xy.append((f.odom_x, f.odom_y))
            last = f.odom_distance
    return np.array(s), np.array(xy, float).reshape(-1, 2)


def _stretches(values: np.ndarray, gap: float) -> list[np.ndarray]:
    order = np.argsort(values)
    groups, cur = [], [order[0]]
    for i, j in itertools.pairwise(order):
        if values[j] - values[i] > gap:
            groups.append(np.array(cur))
            cur = []
        cur.append(j)
    groups.append(np.array(cur))
    return groups


def _circular_median(angles: np.ndarray) -> float:
    ref = math.atan2(float(np.sin(angles).mean()), float(np.cos(angles).mean()))
    return wrap_angle(ref + float(np.median([wrap_angle(float(a) - ref) for a in angles])))


@dataclass(frozen=True)
class _Link:
    """A rigid map from pass ``pa``'s odometry frame into pass ``pb``'s, valid near the stretch of
    verified views behind it (``a_range`` and ``b_range``: odometry metres along each pass)."""

    name_a: str
    name_b: str
    pa: int
    pb: int
    R: np.ndarray  # (2, 2)
    t: np.ndarray  # (2,)
    a_range: tuple[float, float]
    b_range: tuple[float, float]
    pairs: int
    inliers: float

    def hub_itself(self) -> _Link:
        """The identity map of the target pass into itself (its own path, as a link)."""
        return _Link(
            self.name_b, self.name_b, self.pb, self.pb, np.eye(2), np.zeros(2), self.b_range, self.b_range, self.pairs, self.inliers
        )

    def inverse(self) -> _Link:
        return _Link(
            self.name_b,
            self.name_a,
            self.pb,
            self.pa,
            self.R.T,
            -self.R.T @ self.t,
            self.b_range,
            self.a_range,
            self.pairs,
            self.inliers,
        )


def _links(A: _Samples, B: _Samples, pairs: Sequence[_Pair], views: ViewModel) -> list[_Link]:
    by_passes: dict[tuple[int, int], list[_Pair]] = defaultdict(list)
    for pr in pairs:
        by_passes[(int(A.pass_ids[pr.a]), int(B.pass_ids[pr.b]))].append(pr)
    links = []
    for (pa, pb), group in by_passes.items():
        sa = np.array([A.s[pr.a] for pr in group])
        for idx in _stretches(sa, GAP_M):
            stretch = [group[i] for i in idx]
            if len(stretch) < MIN_LINK_PAIRS:
                continue  # one or two matched views: look-alike places match like that
            fa = [A.frames[pr.a] for pr in stretch]
            fb = [B.frames[pr.b] for pr in stretch]
            # Rotation from A's odometry frame into B's: equal world headings of the two cameras,
            # up to the turn the homography shows between them.
            rot = _circular_median(
                np.array([wrap_angle(b.odom_theta - a.odom_theta - pr.yaw) for a, b, pr in zip(fa, fb, stretch, strict=True)])
            )
            c, s_ = math.cos(rot), math.sin(rot)
            R = np.array([[c, -s_], [s_, c]])
            # Translation: each pair puts B's camera ahead of A's (along A's heading) by the depth
            # times the spread of the inliers (views metres apart along one corridor match too).
            inl_all = np.array([pr.inliers for pr in stretch])
            ahead = np.array([views.depth_m * pr.spread for pr in stretch])
            heading = np.array([a.odom_theta for a in fa])
            pa_xy = np.array([(f.odom_x, f.odom_y) for f in fa]) + ahead[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=1)
            pb_xy = np.array([(f.odom_x, f.odom_y) for f in fb])
            t = np.median(pb_xy - pa_xy @ R.T, axis=0)
            a_range = (min(f.odom_distance for f in fa), max(f.odom_distance for f in fa))
            b_range = (min(f.odom_distance for f in fb), max(f.odom_distance for f in fb))
            links.append(_Link(A.name, B.name, pa, pb, R, t, a_range, b_range, len(stretch), float(np.median(inl_all))))
    return links


def _votes(links: Sequence[_Link], pass_frames: Callable[[int], list[Frame]]) -> list[_Vote]:
    """Meetings on pairs of recorded paths brought into one pass's frame: a link's two passes
    (direct), and two links into the same pass near the same place (through a third trajectory:
    how a 90-degree crossing is found, where the two routes never look the same way)."""
    into: dict[int, list[_Link]] = defaultdict(list)
    for link in links:
        into[link.pb].append(link)
        into[link.pa].append(link.inverse())
    votes: list[_Vote] = []
    cache: dict[tuple[int, float, float], tuple[np.ndarray, np.ndarray]] = {}

    def path(pid: int, rng: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
        key = (pid, round(rng[0] - WINDOW_M, 1), round(rng[1] + WINDOW_M, 1))
        if key not in cache:
            cache[key] = _path(pass_frames(pid), key[1], key[2])
        return cache[key]

    for hub, ls in into.items():
        for link in ls:  # direct: the link's source path in the hub's frame against the hub's own path
            if link.pa != hub:
                votes += _meet(link, link.hub_itself(), path)
        for x, y in itertools.combinations(ls, 2):  # chained: two other trajectories met near the same place of the hub
            if x.name_a == y.name_a or x.pa == hub or y.pa == hub:
                continue
            if x.b_range[0] - CHAIN_M > y.b_range[1] or y.b_range[0] - CHAIN_M > x.b_range[1]:
                continue
            votes += _meet(x, y, path, chained=True)
    return votes


def _meet(
    x: _Link, y: _Link, path: Callable[[int, tuple[float, float]], tuple[np.ndarray, np.ndarray]], chained: bool = False
) -> list[_Vote]:
    """Meetings of the source paths of two links into one pass, both mapped into its frame."""
    (s_x, xy_x), (s_y, xy_y) = path(x.pa, x.a_range), path(y.pa, y.a_range)
    if len(s_x) < 3 or len(s_y) < 3:
        return []
    line_x = Polyline.of(xy_x @ x.R.T + x.t, closed=False)
    line_y = Polyline.of(xy_y @ y.R.T + y.t, closed=False)
    pairs, inliers = min(x.pairs, y.pairs), min(x.inliers, y.inliers)
    out = []
    # Both directions, each along its own path (arc length from its first point, s0).
    for src, dst, la, lb, s0_own, s0_other, rng, src_pass in (
        (x.name_a, y.name_a, line_x, line_y, s_x[0], s_y[0], x.a_range, x.pa),
        (y.name_a, x.name_a, line_y, line_x, s_y[0], s_x[0], y.a_range, y.pa),
    ):
        span = (rng[0] - s0_own - 3.0, rng[1] - s0_own + 3.0)
        for m in meetings_between(src, la, dst, lb, span=span):
            out.append(
                _Vote(src, dst, s0_own + m.at, s0_other + m.entry, m.turn, src_pass, pairs, inliers, _alongside(la, lb, m.at), chained)
            )
    return out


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


def _alongside(a: Polyline, b: Polyline, at: float, near: float = 1.2) -> float:
    """Metres of ``a`` after ``at`` that stay within ``near`` of ``b`` heading the same way."""
    s = at
    while s < a.length:
        sb, d = b.project(a.point_at(s))
        if d > near or abs(wrap_angle(b.heading_at(sb) - a.heading_at(s))) > TURNING:
            break
        s += 0.25
    return s - at


def _group(votes: Sequence[_Vote]) -> list[list[_Vote]]:
    by_edge: dict[tuple[str, str], list[_Vote]] = defaultdict(list)
    for v in votes:
        by_edge[(v.src, v.dst)].append(v)
    out = []
    for key in sorted(by_edge):
        vs = by_edge[key]
        for idx in _stretches(np.array([v.at_m for v in vs]), GROUP_M):
            out.append([vs[i] for i in idx])
    return out


# ---- passes mapped by their shared odometry -------------------------------------------------------

MAP_WINDOW_M = 10.0  # view pairs are looked for this near each other on the odometry-only map
MAP_TURN = math.radians(35)  # and heading within this of each other
MAP_EVERY = 2  # every this many samples of a trajectory looks for its view pairs
LINKED_PAIRS = 3  # view pairs across two trajectories that tie them together in the map


DRIVE = "(the drive between passes)"  # the views kept while no pass was recording, as one more set of samples


def _drive_samples(
    store: ProjectStore, frames: Sequence[str], within: set[int] | dict[int, Any], encode: Callable[[np.ndarray], np.ndarray]
) -> _Samples | None:
    """The views kept on the odometry track of each shared odometry frame (the drive from one pass
    to the next; those ``within`` the map, by minus their track id), as samples: they tie together
    the passes whose lines the drive follows."""
    got: list[Frame] = []
    pids: list[int] = []
    for k, name in enumerate(frames):
        for t in store.track(name):
            if t.image and -t.id in within:
                gt = t.gt or (None, None, None)
                view = Frame(-t.id, -(k + 1), len(got), 0.0, t.image, 0.0, 0.0, t.x, t.y, t.theta, t.distance, "operator", *gt)
                got.append(view)
                pids.append(-(k + 1))
    if not got:
        return None
    pooled = np.concatenate([encode(np.stack([store.load_image(f.image) for f in got[i : i + 64]])) for i in range(0, len(got), 64)])
    return _Samples(DRIVE, got, np.array(pids), np.array([f.odom_distance for f in got]), pooled.astype(np.float32), [None] * len(got))


def _subset(smp: _Samples, passes: set[int]) -> _Samples | None:
    """The samples of ``smp`` on the given passes (None if there are none)."""
    keep = np.flatnonzero(np.isin(smp.pass_ids, list(passes)))
    if not len(keep):
        return None
    return _Samples(
        smp.name, [smp.frames[k] for k in keep], smp.pass_ids[keep], smp.s[keep], smp.pooled[keep], [smp.features[k] for k in keep]
    )


def _closed(store: ProjectStore, smp: _Samples, settings: RecogniserSettings) -> set[int]:
    """The passes of ``smp`` that end where they began (their last metres look like their first)."""
    out = set()
    for pid in np.unique(smp.pass_ids):
        idx = np.flatnonzero(smp.pass_ids == pid)
        first, end = idx[0], smp.s[idx[-1]]
        tail = [k for k in idx if end - smp.s[k] <= 3.0 and smp.s[k] - smp.s[first] > 6.0]
        if any(_verify(store, smp, smp, int(first), int(k), settings) is not None for k in tail):
            out.add(int(pid))
    return out


def _map_candidates(samples: Sequence[_Samples], prior: dict[int, np.ndarray]) -> list[tuple[int, int, int, int]]:
    """(trajectory i, sample a, trajectory j, sample b): views near each other on the odometry-only
    map, facing the same way, on different passes; the most similar (pooled features) of each other
    pass of the same trajectory, and the two most similar of each other trajectory."""
    pose = [np.array([prior[f.id] for f in smp.frames]) for smp in samples]
    out = []
    for i, A in enumerate(samples):
        for j, B in enumerate(samples):
            if j < i:
                continue
            mine = np.arange(0, len(A.frames), MAP_EVERY)
            d = np.linalg.norm(pose[i][mine, None, :2] - pose[j][None, :, :2], axis=2)
            turn = np.abs((pose[i][mine, None, 2] - pose[j][None, :, 2] + np.pi) % (2 * np.pi) - np.pi)
            ok = (d <= MAP_WINDOW_M) & (turn <= MAP_TURN) & (A.pass_ids[mine, None] != B.pass_ids[None, :])
            sim = A.pooled[mine] @ B.pooled.T
            for row, a in enumerate(mine):
                cols = np.flatnonzero(ok[row])
                if not len(cols):
                    continue
                if i == j:
                    for pid in np.unique(B.pass_ids[cols]):
                        c = cols[B.pass_ids[cols] == pid]
                        out.append((i, int(a), j, int(c[np.argmax(sim[row, c])])))
                else:
                    for b in cols[np.argsort(-sim[row, cols])[:2]]:
                        out.append((i, int(a), j, int(b)))
    return out


@dataclass
class _MapResult:
    votes: list[_Vote]
    candidates: int
    verified: int
    maps: list[Any]  # odomap.SessionMap
    linked: dict[tuple[str, str], int]  # view pairs used between two trajectories (sorted names)
    trajectory: dict[int, str]  # pass id -> trajectory name
    passes: dict[str, int]  # trajectory -> its passes on the map
    timings: dict[str, float]  # seconds: verify (closures and view pairs), map (the pose graph), meetings


def _map_votes(
    store: ProjectStore,
    samples: Sequence[_Samples],
    encode: Callable[[np.ndarray], np.ndarray],
    mean: np.ndarray,
    settings: RecogniserSettings,
    views: ViewModel,
    pass_frames: Callable[[int], list[Frame]],
    pool: ThreadPoolExecutor,
) -> _MapResult | None:
    """Votes from one map of the passes that share the robot's odometry (``record --continuous``, or
    an operator who drives from one pass to the next), or None when no passes share it."""
    from tng_studio.navigation import odomap

    ids = {int(p) for smp in samples for p in np.unique(smp.pass_ids)}
    groups = odomap.shared_frames([p for p in store.passes() if p.id in ids])
    if not groups:
        return None
    t0 = time.perf_counter()
    in_map = {p.id for ps in groups.values() for p in ps}
    samples = [sub for smp in samples if (sub := _subset(smp, in_map)) is not None]  # not e.g. DAgger passes, each its own start
    closed: set[int] = set()
    for got in pool.map(lambda smp: _closed(store, smp, settings), samples):
        closed |= got
    prior: dict[int, np.ndarray] = {}
    for passes in groups.values():
        frames = {p.id: pass_frames(p.id) for p in passes}
        prior.update(odomap.odometry_map(store, passes, frames, closed).poses)
    drive = _drive_samples(store, list(groups), prior, encode)
    if drive is not None:
        drive.pooled = _normalised(drive.pooled, mean)
        samples = [*samples, drive]
    name_of = {int(p): smp.name for smp in samples for p in np.unique(smp.pass_ids)}
    mapped = [s for s in samples if all(f.id in prior for f in s.frames)]
    cands = _map_candidates(mapped, prior)

    def check(c: tuple[int, int, int, int]) -> odomap.ViewLink | None:
        i, a, j, b = c
        A, B = mapped[i], mapped[j]
        pr = _verify(store, A, B, a, b, settings)
        if pr is None:
            return None
        again = i == j or DRIVE in (A.name, B.name)  # one line driven again, by a pass or by the drive between passes
        return odomap.ViewLink(A.frames[a].id, B.frames[b].id, views.depth_m * pr.spread, pr.yaw, pr.inliers, again, views.depth_m)

    links = [lk for lk in pool.map(check, cands) if lk is not None]
    timings = {"verify": time.perf_counter() - t0}
    t0 = time.perf_counter()
    votes: list[_Vote] = []
    maps = []
    linked: dict[tuple[str, str], int] = defaultdict(int)
    frame_pass = {f.id: int(pid) for smp in mapped for f, pid in zip(smp.frames, smp.pass_ids, strict=True)}
    for passes in groups.values():
        frames = {p.id: pass_frames(p.id) for p in passes}
        t1 = time.perf_counter()
        m = odomap.solve(store, passes, frames, links, closed)
        timings["map"] = timings.get("map", 0.0) + time.perf_counter() - t1
        maps.append(m)
        for lk in m.links_used:
            na, nb = name_of[frame_pass[lk.a]], name_of[frame_pass[lk.b]]
            if na != nb:
                linked[(min(na, nb), max(na, nb))] += 1
        lines = {}
        for p in passes:
            if p.id not in name_of or name_of[p.id] == DRIVE:
                continue
            s_, xy, _ = m.path(p.id)
            keep, last = [], -1e9
            for k, sk in enumerate(s_):
                if sk - last >= 0.1:
                    keep.append(k)
                    last = sk
            if len(keep) < 3:
                continue
            line = Polyline.of(xy[keep], closed=p.id in closed)
            arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy[keep], axis=0), axis=1))])
            lines[p.id] = (line, arc, s_[keep])
        for pa, pb in itertools.permutations(lines, 2):
            na, nb = name_of[pa], name_of[pb]
            if na == nb:
                continue
            (la, arc_a, s_a), (lb, arc_b, s_b) = lines[pa], lines[pb]
            n_links = linked.get((min(na, nb), max(na, nb)), 0)
            for mt in path_meetings(na, la, nb, lb):
                at = float(np.interp(mt.at, arc_a, s_a))
                entry = float(np.interp(mt.entry, arc_b, s_b))
                votes.append(_Vote(na, nb, at, entry, mt.turn, pa, n_links, 0.0, _alongside(la, lb, mt.at)))
    passes_of = {smp.name: len(np.unique(smp.pass_ids)) for smp in samples}
    timings["meetings"] = time.perf_counter() - t0 - timings["map"]
    return _MapResult(votes, len(cands), len(links), maps, dict(linked), name_of, passes_of, timings)


# ---- the whole proposal -------------------------------------------------------------------------


def propose_graph(
    store: ProjectStore,
    encode: Callable[[np.ndarray], np.ndarray],
    encoder_id: str,
    settings: RecogniserSettings | None = None,
    progress: Callable[[float, str], None] | None = None,
    pictures: bool = True,
    passes: Sequence[int] | None = None,
) -> ProposalSet:
    """Propose the graph's edges from the project's complete passes (or the ``passes`` given, by
    id), from images and odometry only."""
    settings = settings or RecogniserSettings(features=MATCH_FEATURES)
    started = time.perf_counter()
    timings: dict[str, float] = {}
    say = progress or (lambda f, m: None)
    say(0.0, "sampling the passes")
    samples = _collect(store, encode, encoder_id, set(passes) if passes is not None else None)
    if len(samples) < 2:
        raise ProposalError(
            f"project {store.name!r}: {len(samples)} trajectory with recorded passes; record at least two trajectories that meet"
        )
    timings["samples"] = time.perf_counter() - started
    mean = np.concatenate([s.pooled for s in samples]).mean(axis=0)
    for smp in samples:
        smp.pooled = _normalised(smp.pooled, mean)
    frames_cache: dict[int, list[Frame]] = {}

    def pass_frames(pid: int) -> list[Frame]:
        if pid not in frames_cache:
            frames_cache[pid] = store.frames(pid)
        return frames_cache[pid]

    views = calibrate_views(store, samples, settings)
    timings["calibrate"] = time.perf_counter() - started - timings["samples"]
    timings["depth_m"] = views.depth_m
    links: list[_Link] = []
    n_pairs = len(samples) * (len(samples) - 1) // 2
    done = n_cand = n_ver = 0
    t0 = time.perf_counter()
    say(0.05, "mapping the passes that share the robot's odometry")
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        mapped = _map_votes(store, samples, encode, mean, settings, views, pass_frames, pool)
    if mapped is not None:
        timings.update(mapped.timings)
        timings["rotation_scale"] = float(np.mean([m.rotation_scale for m in mapped.maps]))
        say(0.8, f"mapped the passes: {mapped.verified} of {mapped.candidates} candidate views verified")
        n_cand, n_ver = mapped.candidates, mapped.verified
        return _finish(store, samples, mapped.votes, pass_frames, settings, pictures, say, started, timings, n_cand, n_ver, mapped)

    def compare(ij: tuple[int, int]) -> tuple[int, list[_Pair]]:
        A, B = samples[ij[0]], samples[ij[1]]
        cands = _candidates(A, B, TOP_K)
        return len(cands), [pr for a, b in sorted(cands) if (pr := _verify(store, A, B, a, b, settings)) is not None]

    # OpenCV releases the GIL while it describes and matches: one thread per core.
    todo = list(itertools.combinations(range(len(samples)), 2))
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        for (i, j), (n, pairs) in zip(todo, pool.map(compare, todo), strict=True):
            A, B = samples[i], samples[j]
            n_cand += n
            n_ver += len(pairs)
            if pairs:
                links += _links(A, B, pairs, views)
            done += 1
            say(0.05 + 0.75 * done / n_pairs, f"compared {A.name} and {B.name}: {len(pairs)} of {n} candidate views verified")
    timings["verify"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    votes = _votes(links, pass_frames)
    timings["meetings"] = time.perf_counter() - t0
    return _finish(store, samples, votes, pass_frames, settings, pictures, say, started, timings, n_cand, n_ver, None)


def _finish(
    store: ProjectStore,
    samples: Sequence[_Samples],
    votes: Sequence[_Vote],
    pass_frames: Callable[[int], list[Frame]],
    settings: RecogniserSettings,
    pictures: bool,
    say: Callable[[float, str], None],
    started: float,
    timings: dict[str, float],
    n_cand: int,
    n_ver: int,
    mapped: _MapResult | None,
) -> ProposalSet:
    """Votes into proposals, their snapshots checked and pictured."""
    t0 = time.perf_counter()
    by_name = {s.name: s for s in samples}
    proposals: list[Proposal] = []
    ambiguous: list[Proposal] = []
    trained = _snapshot_passes(store, samples)
    for group in _group(votes):
        if len(group) < (_map_quorum(group[0], mapped) if mapped is not None else MIN_VOTES):
            continue
        p = _proposal(len(proposals) + len(ambiguous) + 1, group, pass_frames, trained.get(group[0].src, []))
        if mapped is not None:
            _map_confidence(p, group, mapped)
        if p.alongside_m >= ALONGSIDE_M:
            # Two trajectories that look the same for metres: one corridor taught twice in the same
            # direction, or look-alike places (the office's quadrant loops are copies of one
            # another). Either way the classifier confuses them there; the operator decides.
            p.status = "ambiguous"
            ambiguous.append(p)
        else:
            proposals.append(p)
    say(0.85, f"{len(proposals)} proposals; checking their snapshots for false fires")
    if pictures:
        folder = store.root / "proposals"
        folder.mkdir(exist_ok=True)
        for old in folder.glob("*.png"):
            old.unlink()
        described = _Described(store, RecogniserSettings().features)  # proposals on one trajectory share far frames
        with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
            checks = [pool.submit(_check_false_fires, store, p, by_name[p.src], described) for p in proposals]
            checks += [pool.submit(_warn_alongside, store, p, by_name[p.src], by_name[p.dst], settings) for p in ambiguous]
            if mapped is not None:
                loose = [p for p in proposals if _support(p.src, p.dst, mapped.linked) < 1.0]
                checks += [pool.submit(_warn_odometry_only, store, p, mapped) for p in loose]
            for c in checks:
                c.result()
    timings["snapshots"] = time.perf_counter() - t0
    say(1.0, f"{len(proposals)} proposals")
    return ProposalSet(
        store.name,
        time.time(),
        time.perf_counter() - started,
        sum(len(s.frames) for s in samples),
        n_ver,
        n_cand,
        proposals,
        timings,
        ambiguous,
    )


def _snapshot_passes(store: ProjectStore, samples: Sequence[_Samples]) -> dict[str, list[int]]:
    """Per trajectory, the sampled passes its recognisers are calibrated on (``split_passes``: the
    last taught pass is held out to evaluate them), taught passes first, in recording order."""
    names = {t.id: t.name for t in store.trajectories()}
    sampled = {s.name: {int(q) for q in s.pass_ids} for s in samples}
    return {
        names[tid]: [p.id for p in sorted(ps, key=lambda p: (p.driver == "dagger", p.number)) if p.id in sampled.get(names[tid], set())]
        for tid, ps in split_passes(store).train.items()
    }


def _proposal(pid: int, group: Sequence[_Vote], pass_frames: Callable[[int], list[Frame]], trained: Sequence[int]) -> Proposal:
    """The edge a group of votes makes. Its snapshots are taken on two of the passes the edge's
    recogniser is calibrated on (``trained``), those whose views made the most votes first, as a
    hand mark at the same metres would take them. A snapshot on the held-out pass would leave the
    recogniser one pass to calibrate on, and its held-out evaluation would see its own images (on
    the office, 17 of 20 proposed edges took one when the votes alone chose). Only when no pass
    the recogniser calibrates on was sampled are the voting passes used."""
    at = float(np.median([v.at_m for v in group]))
    entry = float(np.median([v.entry_m for v in group]))
    turn = _circular_median(np.array([v.turn for v in group]))
    weight: dict[int, int] = defaultdict(int)
    for v in group:
        weight[v.src_pass] += v.pairs
    ranked = sorted(weight, key=lambda q: -weight[q])
    usable = [q for q in ranked if q in trained] + [q for q in trained if q not in weight]
    snaps = []
    for pid_pass in (usable or ranked)[:2]:
        picked = _snapshot_before(pass_frames(pid_pass), at)
        if picked:
            snaps.append(picked)
    pairs = sum(v.pairs for v in group)
    votes = len(group)
    inl = float(np.median([v.inliers for v in group]))
    direct = sum(not v.chained for v in group)
    confidence = (1 - math.exp(-votes / 3)) * min(1.0, inl / (2 * MIN_INLIERS)) * (1.0 if direct else 0.7)
    alongside = float(np.median([v.alongside_m for v in group])) if abs(turn) <= TURNING else 0.0
    return Proposal(pid, group[0].src, group[0].dst, at, entry, turn, snaps, round(confidence, 3), votes, pairs, inl, alongside)


def _tie(a: str, b: str, linked: dict[tuple[str, str], int]) -> list[str]:
    """The shortest chain of trajectories (or the drive between passes) whose views tie ``a`` to
    ``b`` on the map: [a, b] directly, [a, ..., b] through others, [] not at all."""
    import networkx as nx

    g = nx.Graph([k for k, n in linked.items() if n >= LINKED_PAIRS])
    if a not in g or b not in g or not nx.has_path(g, a, b):
        return []
    return list(nx.shortest_path(g, a, b))


def _support(a: str, b: str, linked: dict[tuple[str, str], int]) -> float:
    """How well views tie two trajectories together in the map: 1.0 directly (view pairs between
    them), 0.85 through others, 0.6 not at all (placed by odometry alone)."""
    chain = _tie(a, b, linked)
    return 1.0 if len(chain) == 2 else 0.85 if chain else 0.6


def _map_quorum(v: _Vote, mapped: _MapResult) -> int:
    """Votes a meeting on the map needs: a third of the pass pairs of its two trajectories (one,
    when each has one pass); a meeting fewer of them see is map noise."""
    return max(1, math.ceil(mapped.passes.get(v.src, 1) * mapped.passes.get(v.dst, 1) / 3))


def _map_confidence(p: Proposal, group: Sequence[_Vote], mapped: _MapResult) -> None:
    """Confidence of a proposal from the map: the share of pass pairs that found the meeting, how
    well they agree where, and how well views tie the two trajectories together."""
    expected = max(1, mapped.passes.get(p.src, 1) * mapped.passes.get(p.dst, 1))
    agreement = min(1.0, len({(v.src_pass, v.entry_m) for v in group}) / expected)
    spread = float(np.std([v.at_m for v in group]))
    p.confidence = round(agreement * _support(p.src, p.dst, mapped.linked) * math.exp(-spread / 2.0), 3)
    p.mapped = True
    p.pairs = mapped.linked.get((min(p.src, p.dst), max(p.src, p.dst)), 0)


def _warn_odometry_only(store: ProjectStore, p: Proposal, mapped: _MapResult) -> None:
    """A proposal between trajectories that no view ties together: say so, with the map around it."""
    rel = f"proposals/{p.id:03d}-map.png"
    src_pass = store.frame(p.snapshot_frames[0][0]).pass_id if p.snapshot_frames and p.snapshot_frames[0] else None
    _map_picture(mapped, p, src_pass, store.root / rel)
    chain = _tie(p.src, p.dst, mapped.linked)
    if chain:
        kind, how = "indirect", "views tie them on the map only through " + ", ".join(chain[1:-1])
    else:
        kind, how = "odometry-only", "they are placed on the map by odometry alone"
    p.warnings.append(
        ProposalWarning(kind, f"no view of {p.src} matches a view of {p.dst}: {how}; check the meeting on the map picture", rel)
    )


def _map_picture(mapped: _MapResult, p: Proposal, src_pass: int | None, path: Path, half: float = 10.0, ppm: float = 16.0) -> None:
    """The mapped passes within ``half`` metres of the proposal's mark: the source's red, the
    target's blue, the others grey; the mark a white ring. The map has no north: up is the way
    the robot faced when the session's first pass began."""
    size = int(2 * half * ppm)
    canvas = np.full((size, size, 3), 32, np.uint8)
    m = next((m for m in mapped.maps if src_pass in m.pass_frames), None)
    if m is None or src_pass is None:
        cv2.imwrite(str(path), canvas)
        return
    s_, xy, _ = m.path(src_pass)
    centre = xy[int(np.argmin(np.abs(s_ - p.at_m)))]
    first = min(m.pass_frames, key=lambda q: (m.pass_frames[q][0].pass_id, q))
    up = float(m.poses[m.pass_frames[first][0].id][2])  # the way the robot faced when the session began points up
    c, s = math.cos(math.pi / 2 - up), math.sin(math.pi / 2 - up)

    def px(q: np.ndarray) -> np.ndarray:
        d = q[:, :2] - centre
        x, y = c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]
        return np.stack([(x + half) * ppm, (half - y) * ppm], axis=1).astype(np.int32)

    order = sorted(m.pass_frames, key=lambda q: (q == src_pass, mapped.trajectory.get(q) == p.dst))
    for pid in order:
        name = mapped.trajectory.get(pid)
        colour, width = ((230, 25, 75), 2) if name == p.src else ((67, 99, 216), 2) if name == p.dst else ((90, 90, 90), 1)
        cv2.polylines(canvas, [px(m.path(pid)[1])], False, colour, width, cv2.LINE_AA)
    c = px(centre[None, :])[0]
    cv2.circle(canvas, (int(c[0]), int(c[1])), 6, (255, 255, 255), 2, cv2.LINE_AA)
    cv2.putText(canvas, f"{p.src} (red) -> {p.dst} (blue)", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    label = f"{int(2 * half)} m across; up: where the robot faced at the start"
    cv2.putText(canvas, label, (6, size - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (200, 200, 200), 1, cv2.LINE_AA)
    cv2.imwrite(str(path), cv2.cvtColor(canvas, cv2.COLOR_RGB2BGR))


def _snapshot_before(frames: Sequence[Frame], at: float) -> list[int]:
    """Frame ids of a snapshot taken as a hand mark at ``at`` takes it: the last frames before it."""
    before = [k for k, f in enumerate(frames) if f.odom_distance <= at]
    if not before:
        return []
    last = before[-1]
    return [frames[k].id for k in range(last, max(-1, last - SNAPSHOT_SPACING * SNAPSHOT_FRAMES), -SNAPSHOT_SPACING)][::-1]


class _Described:
    """Keypoint descriptions of recorded frames, each computed once (threads may share it; two that
    miss the same frame at once both compute it, and either result is kept)."""

    def __init__(self, store: ProjectStore, settings: FeatureSettings) -> None:
        self.store, self.settings = store, settings
        self._done: dict[int, Features] = {}
        self._lock = threading.Lock()

    def frame(self, frame: Frame) -> Features:
        with self._lock:
            hit = self._done.get(frame.id)
        if hit is not None:
            return hit
        feat = describe(self.store.load_image(frame.image), self.settings)
        with self._lock:
            self._done[frame.id] = feat
        return feat


def _check_false_fires(store: ProjectStore, p: Proposal, own: _Samples, described: _Described) -> None:
    """Does a recogniser of the proposal's snapshots fire on ``src`` far from the mark? With the
    intersection recogniser's own settings: the one navigation will use."""
    settings = RecogniserSettings()
    images, feats = [], []
    for fid in [fid for snap in p.snapshot_frames for fid in snap]:
        img = store.load_image(store.frame(fid).image)
        feat = describe(img, settings.features)
        if feat.count >= settings.min_inliers:
            images.append(img)
            feats.append(feat)
    if not images:
        p.warnings.append(
            ProposalWarning("blank", "its snapshot images have too few keypoints to recognise the place; pick other frames", "")
        )
        return
    rec = Recogniser(feats, settings)
    # Far frames of src that look most like the snapshots (pooled features), then keypoints on those.
    mine = np.flatnonzero(np.abs(own.s - p.at_m) <= 1.0)
    far = np.flatnonzero(np.abs(own.s - p.at_m) > FAR_M)
    if len(mine) and len(far):
        likeness = (own.pooled[far] @ own.pooled[mine].T).max(axis=1)
        far = far[np.argsort(-likeness)[:FALSE_FIRE_CHECKS]]
    worst = None
    fires = 0
    for far_k in far:
        d = rec.check_features(described.frame(own.frames[int(far_k)]))
        if d.fired and d.inliers >= MIN_INLIERS:
            fires += 1
            if worst is None or d.inliers > worst[1]:
                worst = (int(far_k), d.inliers, d.best_snapshot)
    if worst is None:
        return
    k, inliers, best = worst
    f = own.frames[k]
    text = (
        f"its snapshots also fire {fires} time(s) on {p.src} away from the mark, strongest {inliers} inliers at "
        f"{f.odom_distance:.1f} m (mark at {p.at_m:.1f} m): the recogniser needs a threshold above that"
    )
    rel = f"proposals/{p.id:03d}-false-fire.png"
    _match_picture(
        store, images[best or 0], store.load_image(f.image), settings, store.root / rel, "snapshot", f"{p.src} at {f.odom_distance:.1f} m"
    )
    p.warnings.append(ProposalWarning("false-fire", text, rel))


def _warn_alongside(store: ProjectStore, p: Proposal, A: _Samples, B: _Samples, settings: RecogniserSettings) -> None:
    ka = int(np.argmin(np.abs(A.s - (p.at_m + p.alongside_m / 2))))
    kb = int(np.argmin(np.abs(B.s - (p.entry_m + p.alongside_m / 2))))
    rel = f"proposals/{p.id:03d}-alongside.png"
    _match_picture(
        store, store.load_image(A.frames[ka].image), store.load_image(B.frames[kb].image), settings, store.root / rel, p.src, p.dst
    )
    p.warnings.append(
        ProposalWarning(
            "alongside",
            f"{p.src} and {p.dst} look the same for {p.alongside_m:.1f} m from {p.at_m:.1f} m along {p.src}: either they share "
            f"that corridor (then the classifier g confuses them there) or these are look-alike places; not proposed",
            rel,
        )
    )


def _match_picture(
    store: ProjectStore, left: np.ndarray, right: np.ndarray, settings: RecogniserSettings, path: Path, lname: str, rname: str
) -> None:
    """The two images side by side, 2x, with the homography's inlier matches drawn between them."""
    fl, fr = describe(left, settings.features), describe(right, settings.features)
    m = Recogniser([fl], settings).match(fr)
    scale = settings.features.working_width / left.shape[1]
    big = [
        cv2.resize(im, (round(im.shape[1] * scale), round(im.shape[0] * scale)), interpolation=cv2.INTER_NEAREST) for im in (left, right)
    ]
    w = big[0].shape[1]
    canvas = np.concatenate([big[0], np.full((big[0].shape[0], 8, 3), 255, np.uint8), big[1]], axis=1).copy()
    for (xr, yr), (xl, yl) in zip(m.frame_points, m.snapshot_points, strict=True):
        cv2.line(canvas, (int(xl), int(yl)), (int(xr) + w + 8, int(yr)), (255, 220, 0), 1, cv2.LINE_AA)
    for x, text in ((4, lname), (w + 12, rname)):
        cv2.putText(canvas, text, (x, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    cv2.putText(
        canvas, f"{m.score.inliers} inliers", (4, canvas.shape[0] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 0), 1, cv2.LINE_AA
    )
    cv2.imwrite(str(path), cv2.cvtColor(canvas, cv2.COLOR_RGB2BGR))


# ---- saving, accepting, scoring ------------------------------------------------------------------


def proposals_path(store: ProjectStore) -> Path:
    return store.root / "proposals" / "proposals.json"


def save_proposals(store: ProjectStore, proposals: ProposalSet) -> Path:
    path = proposals_path(store)
    path.parent.mkdir(exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(proposals.to_dict(), indent=1))
    tmp.replace(path)
    return path


def load_proposals(store: ProjectStore) -> ProposalSet | None:
    """The project's last saved proposals (None before the first ``graph propose``)."""
    path = proposals_path(store)
    if not path.is_file():
        return None
    try:
        d = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ProposalError(f"{path}: unreadable ({exc}); propose the graph again") from exc

    def proposal(p: dict[str, Any]) -> Proposal:
        warnings = [ProposalWarning(**w) for w in p.pop("warnings", [])]
        return Proposal(**p, warnings=warnings)

    return ProposalSet(
        d["project"],
        d["created"],
        d["seconds"],
        d["samples"],
        d["verified"],
        d["candidates"],
        [proposal(p) for p in d["proposals"]],
        d["timings"],
        [proposal(p) for p in d.get("ambiguous", [])],
    )


def move_mark(store: ProjectStore, proposal: Proposal, at_m: float) -> None:
    """Edit a proposal: leave ``src`` at ``at_m`` (odometry metres along it) instead; its
    snapshots are taken again from the same passes, before the new mark."""
    if not math.isfinite(at_m) or at_m < 0:
        raise ProposalError(f"leave at {at_m} m: give a distance along {proposal.src} of 0 m or more")
    snaps = []
    for snap in proposal.snapshot_frames:
        frames = store.frames(store.frame(snap[0]).pass_id)
        if at_m > frames[-1].odom_distance:
            raise ProposalError(
                f"leave at {at_m:.1f} m: the pass of {proposal.src} its snapshots come from is {frames[-1].odom_distance:.1f} m long; "
                "give a distance within it"
            )
        snaps.append(_snapshot_before(frames, at_m))
    proposal.snapshot_frames = [s for s in snaps if s]
    proposal.at_m = at_m


def accept(store: ProjectStore, proposal: Proposal) -> None:
    """Add the proposal's edge with its snapshots, as a hand mark would (``marked_by="proposed"``)."""
    for snap in proposal.snapshot_frames:
        frames = [store.frame(fid) for fid in snap]
        store.add_snapshot("intersection", proposal.src, frames=frames, edge_to=proposal.dst, marked_by="proposed", at_m=proposal.at_m)
    store.add_edge(proposal.src, proposal.dst, at_m=proposal.at_m, entry_m=proposal.entry_m, turn=proposal.turn)
    proposal.status = "accepted"


def job_propose(ctx: Any) -> int | None:
    """A job (kind ``propose``) that proposes the project's graph and saves the proposals, as
    ``tng-studio graph propose`` does (the studio's *Propose graph*)."""
    from tng_studio.learning.encoder import load_encoder

    encoder = load_encoder()
    result = propose_graph(ctx.store, encoder.encode_pooled, encoder.id, progress=lambda f, m: ctx.progress(f, message=m, force=True))
    save_proposals(ctx.store, result)
    ctx.log(f"{len(result.proposals)} proposals in {result.seconds:.1f} s; saved to {proposals_path(ctx.store)}")
    return None


@dataclass(frozen=True)
class Score:
    """Proposals against the world's route geometry (ground truth: scoring only, never an input)."""

    proposals: int
    true_positives: int
    meetings: int
    found: int
    location_errors: list[float]  # metres, per true positive
    lines: list[str]

    @property
    def precision(self) -> float:
        return self.true_positives / self.proposals if self.proposals else 0.0

    @property
    def recall(self) -> float:
        return self.found / self.meetings if self.meetings else 0.0


def score(store: ProjectStore, proposals: Sequence[Proposal], radius: float = 1.5) -> Score:
    """A proposal is right when its snapshots' true positions (median) lie within ``radius`` of a
    true meeting of the same two routes (:func:`teach.route_meetings`); a meeting is found when a
    right proposal is nearest to it. Trajectories must carry their simulator route."""
    from sim.world import load_world
    from tng_studio.teach import route_meetings

    world = load_world(store.world)
    lines = {r.name: Polyline.of(r.waypoints, r.closed) for r in world.routes}
    route_of = {t.name: t.route for t in store.trajectories()}
    truth = [m for m in route_meetings(world) if m.src in route_of.values() and m.dst in route_of.values()]
    found: set[int] = set()
    errors, out, tp = [], [], 0
    for p in proposals:
        pts = [(f.gt_x, f.gt_y) for snap in p.snapshot_frames for f in map(store.frame, snap) if f.gt_x is not None and f.gt_y is not None]
        if not pts:
            out.append(f"#{p.id} {p.src} -> {p.dst}: no true positions recorded (not a simulator pass)")
            continue
        c = np.median(np.array(pts), axis=0)
        near = [
            (float(np.linalg.norm(lines[m.src].point_at(m.at) - c)), k)
            for k, m in enumerate(truth)
            if (m.src, m.dst) == (route_of.get(p.src), route_of.get(p.dst))
        ]
        best = min(near) if near else None
        ok = best is not None and best[0] <= radius
        if ok and best is not None:
            tp += 1
            found.add(best[1])
            errors.append(best[0])
        where = f"{best[0]:.2f} m from the nearest true meeting" if best else "the routes never meet"
        out.append(f"#{p.id} {p.src} -> {p.dst} at {p.at_m:.1f} m: {'right' if ok else 'WRONG'}, {where}")
    for k, m in enumerate(truth):
        if k not in found:
            out.append(f"missed: {m.src} -> {m.dst} at {m.at:.1f} m (turn {math.degrees(m.turn):.0f} degrees)")
    return Score(len(proposals), tp, len(truth), len(found), errors, out)
