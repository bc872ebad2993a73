"""The passes of one teaching session on one map, and the meetings found on it.

Passes taught in one session (the robot never reset or carried between them) share its odometry:
:mod:`tng_studio.navigation.odomap` puts them on one map, the odometry corrected by view pairs found
near each other on the odometry-only map (between laps, between trajectories, and between the drive
between passes and the passes it follows). :func:`path_meetings` then finds where each mapped pass
can be left for another, and a meeting that a third of the two trajectories' pass pairs see becomes a
proposal (:func:`map_quorum`)."""

from __future__ import annotations

import itertools
import math
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.geometry import Polyline
from tng_studio.learning.recogniser import RecogniserSettings
from tng_studio.navigation.propose.meetings import Vote, alongside, path_meetings
from tng_studio.navigation.propose.records import Proposal
from tng_studio.navigation.propose.samples import DRIVE, Samples, drive_samples, normalised, subset
from tng_studio.navigation.propose.views import ViewModel, verify
from tng_studio.store import Frame, Pass, ProjectStore

MAP_WINDOW_M = 10.0  # view pairs are looked for this near each other on the odometry-only map
MAP_TURN = math.radians(35)  # and heading within this of each other
MAP_EVERY = 2  # every this many samples of a trajectory looks for its view pairs
LINKED_PAIRS = 3  # view pairs across two trajectories that tie them together in the map


def _closed(store: ProjectStore, smp: Samples, settings: RecogniserSettings) -> set[int]:
    """The passes of ``smp`` that end where they began (their last metres look like their first)."""
    out = set()
    for pid in np.unique(smp.pass_ids):
        idx = np.flatnonzero(smp.pass_ids == pid)
        first, end = idx[0], smp.s[idx[-1]]
        tail = [k for k in idx if end - smp.s[k] <= 3.0 and smp.s[k] - smp.s[first] > 6.0]
        if any(verify(store, smp, smp, int(first), int(k), settings) is not None for k in tail):
            out.add(int(pid))
    return out


def _map_candidates(samples: Sequence[Samples], prior: dict[int, np.ndarray]) -> list[tuple[int, int, int, int]]:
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
class MapResult:
    votes: list[Vote]
    candidates: int
    verified: int
    maps: list[Any]  # odomap.SessionMap
    linked: dict[tuple[str, str], int]  # view pairs used between two trajectories (sorted names)
    trajectory: dict[int, str]  # pass id -> trajectory name
    passes: dict[str, int]  # trajectory -> its passes on the map
    timings: dict[str, float]  # seconds: verify (closures and view pairs), map (the pose graph), meetings


def session_groups(store: ProjectStore, samples: Sequence[Samples]) -> dict[str, list[Pass]]:
    """The sampled passes of each odometry frame that two or more of them share, in driving order
    (``record --continuous``, or an operator who drives from one pass to the next)."""
    from tng_studio.navigation import odomap

    ids = {int(p) for smp in samples for p in np.unique(smp.pass_ids)}
    return odomap.shared_frames([p for p in store.passes() if p.id in ids])


def map_votes(
    store: ProjectStore,
    samples: Sequence[Samples],
    groups: dict[str, list[Pass]],
    encode: Callable[[np.ndarray], np.ndarray],
    mean: np.ndarray,
    settings: RecogniserSettings,
    views: ViewModel,
    pass_frames: Callable[[int], list[Frame]],
    pool: ThreadPoolExecutor,
) -> MapResult:
    """Votes from one map of each of the ``groups`` of passes that share the robot's odometry
    (:func:`session_groups`)."""
    from tng_studio.navigation import odomap

    t0 = time.perf_counter()
    in_map = {p.id for ps in groups.values() for p in ps}
    samples = [sub for smp in samples if (sub := subset(smp, in_map)) is not None]  # not e.g. DAgger passes, each its own start
    closed: set[int] = set()
    for got in pool.map(lambda smp: _closed(store, smp, settings), samples):
        closed |= got
    prior: dict[int, np.ndarray] = {}
    for passes in groups.values():
        frames = {p.id: pass_frames(p.id) for p in passes}
        prior.update(odomap.odometry_map(store, passes, frames, closed).poses)
    drive = drive_samples(store, list(groups), prior, encode)
    if drive is not None:
        drive.pooled = normalised(drive.pooled, mean)
        samples = [*samples, drive]
    name_of = {int(p): smp.name for smp in samples for p in np.unique(smp.pass_ids)}
    mapped = [s for s in samples if all(f.id in prior for f in s.frames)]
    cands = _map_candidates(mapped, prior)

    def check(c: tuple[int, int, int, int]) -> odomap.ViewLink | None:
        i, a, j, b = c
        A, B = mapped[i], mapped[j]
        pr = verify(store, A, B, a, b, settings)
        if pr is None:
            return None
        again = i == j or DRIVE in (A.name, B.name)  # one line driven again, by a pass or by the drive between passes
        return odomap.ViewLink(A.frames[a].id, B.frames[b].id, views.depth_m * pr.spread, pr.yaw, pr.inliers, again, views.depth_m)

    links = [lk for lk in pool.map(check, cands) if lk is not None]
    timings = {"verify": time.perf_counter() - t0}
    t0 = time.perf_counter()
    votes: list[Vote] = []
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
                votes.append(Vote(na, nb, at, entry, mt.turn, pa, n_links, alongside(la, lb, mt.at)))
    passes_of = {smp.name: len(np.unique(smp.pass_ids)) for smp in samples}
    timings["meetings"] = time.perf_counter() - t0 - timings["map"]
    return MapResult(votes, len(cands), len(links), maps, dict(linked), name_of, passes_of, timings)


def tie(a: str, b: str, linked: dict[tuple[str, str], int]) -> list[str]:
    """The shortest chain of trajectories (or the drive between passes) whose views tie ``a`` to
    ``b`` on the map: [a, b] directly, [a, ..., b] through others, [] not at all."""
    import networkx as nx

    g = nx.Graph([k for k, n in linked.items() if n >= LINKED_PAIRS])
    if a not in g or b not in g or not nx.has_path(g, a, b):
        return []
    return list(nx.shortest_path(g, a, b))


def support(a: str, b: str, linked: dict[tuple[str, str], int]) -> float:
    """How well views tie two trajectories together in the map: 1.0 directly (view pairs between
    them), 0.85 through others, 0.6 not at all (placed by odometry alone)."""
    chain = tie(a, b, linked)
    return 1.0 if len(chain) == 2 else 0.85 if chain else 0.6


def map_quorum(v: Vote, mapped: MapResult) -> int:
    """Votes a meeting on the map needs: a third of the pass pairs of its two trajectories (one,
    when each has one pass); a meeting fewer of them see is map noise."""
    return max(1, math.ceil(mapped.passes.get(v.src, 1) * mapped.passes.get(v.dst, 1) / 3))


def map_confidence(p: Proposal, group: Sequence[Vote], mapped: MapResult) -> None:
    """Confidence of a proposal from the map: the share of pass pairs that found the meeting, how
    well they agree where, and how well views tie the two trajectories together."""
    expected = max(1, mapped.passes.get(p.src, 1) * mapped.passes.get(p.dst, 1))
    agreement = min(1.0, len({(v.src_pass, v.entry_m) for v in group}) / expected)
    spread = float(np.std([v.at_m for v in group]))
    p.confidence = round(agreement * support(p.src, p.dst, mapped.linked) * math.exp(-spread / 2.0), 3)
    p.mapped = True
    p.pairs = mapped.linked.get((min(p.src, p.dst), max(p.src, p.dst)), 0)
