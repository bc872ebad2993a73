"""The whole proposal, stage by stage: sample the passes, calibrate how far apart matched views
stand, map the session's passes and find where they meet, make proposals of the votes, check their
snapshots and picture their warnings."""

from __future__ import annotations

import os
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from tng_studio.learning.features import split_passes
from tng_studio.learning.recogniser import RecogniserSettings
from tng_studio.navigation.propose.meetings import Vote, circular_median, group_votes
from tng_studio.navigation.propose.pictures import Described, check_false_fires, warn_alongside, warn_odometry_only
from tng_studio.navigation.propose.records import Proposal, ProposalError, ProposalSet
from tng_studio.navigation.propose.review import proposals_path, save_proposals, snapshot_before
from tng_studio.navigation.propose.samples import Samples, collect, normalised
from tng_studio.navigation.propose.session_map import MapResult, map_confidence, map_quorum, map_votes, session_groups, support
from tng_studio.navigation.propose.views import MATCH_FEATURES, calibrate_views
from tng_studio.store import Frame, ProjectStore
from tng_studio.teach import TURNING

ALONGSIDE_M = 5.0  # running together at least this far: not proposed, shown as look-alike places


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
    samples = collect(store, encode, encoder_id, set(passes) if passes is not None else None)
    if len(samples) < 2:
        raise ProposalError(
            f"project {store.name!r}: {len(samples)} trajectory with recorded passes; record at least two trajectories that meet"
        )
    timings["samples"] = time.perf_counter() - started
    groups = session_groups(store, samples)
    if not groups:
        raise ProposalError(
            f"project {store.name!r}: no two of its passes share the robot's odometry (each was recorded from a fresh start), "
            "so they cannot be put on one map; record the trajectories in one teaching session (tng-studio record --continuous, "
            "or in the studio drive from one pass to the next without placing the robot), or mark the intersections by hand"
        )
    mean = np.concatenate([s.pooled for s in samples]).mean(axis=0)
    for smp in samples:
        smp.pooled = normalised(smp.pooled, mean)
    frames_cache: dict[int, list[Frame]] = {}

    def pass_frames(pid: int) -> list[Frame]:
        if pid not in frames_cache:
            frames_cache[pid] = store.frames(pid)
        return frames_cache[pid]

    views = calibrate_views(store, samples, settings)
    timings["calibrate"] = time.perf_counter() - started - timings["samples"]
    timings["depth_m"] = views.depth_m
    say(0.05, "mapping the passes that share the robot's odometry")
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        mapped = map_votes(store, samples, groups, encode, mean, settings, views, pass_frames, pool)
    timings.update(mapped.timings)
    timings["rotation_scale"] = float(np.mean([m.rotation_scale for m in mapped.maps]))
    say(0.8, f"mapped the passes: {mapped.verified} of {mapped.candidates} candidate views verified")
    return _finish(store, samples, mapped, pass_frames, settings, pictures, say, started, timings)


def _finish(
    store: ProjectStore,
    samples: Sequence[Samples],
    mapped: MapResult,
    pass_frames: Callable[[int], list[Frame]],
    settings: RecogniserSettings,
    pictures: bool,
    say: Callable[[float, str], None],
    started: float,
    timings: dict[str, float],
) -> ProposalSet:
    """The map's votes into proposals, their snapshots checked and pictured."""
    t0 = time.perf_counter()
    by_name = {s.name: s for s in samples}
    proposals: list[Proposal] = []
    ambiguous: list[Proposal] = []
    trained = _snapshot_passes(store, samples)
    for group in group_votes(mapped.votes):
        if len(group) < map_quorum(group[0], mapped):
            continue
        p = make_proposal(len(proposals) + len(ambiguous) + 1, group, pass_frames, trained.get(group[0].src, []))
        map_confidence(p, group, mapped)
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
        described = Described(store, RecogniserSettings().features)  # proposals on one trajectory share far frames
        with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
            checks = [pool.submit(check_false_fires, store, p, by_name[p.src], described) for p in proposals]
            checks += [pool.submit(warn_alongside, store, p, by_name[p.src], by_name[p.dst], settings) for p in ambiguous]
            loose = [p for p in proposals if support(p.src, p.dst, mapped.linked) < 1.0]
            checks += [pool.submit(warn_odometry_only, store, p, mapped) for p in loose]
            for c in checks:
                c.result()
    timings["snapshots"] = time.perf_counter() - t0
    say(1.0, f"{len(proposals)} proposals")
    return ProposalSet(
        store.name,
        time.time(),
        time.perf_counter() - started,
        sum(len(s.frames) for s in samples),
        mapped.verified,
        mapped.candidates,
        proposals,
        timings,
        ambiguous,
    )


def _snapshot_passes(store: ProjectStore, samples: Sequence[Samples]) -> dict[str, list[int]]:
    """Per trajectory, the sampled passes its recognisers are calibrated on (``split_passes``: the
    last taught pass is held out to evaluate them), taught passes first, in recording order."""
    names = {t.id: t.name for t in store.trajectories()}
    sampled = {s.name: {int(q) for q in s.pass_ids} for s in samples}
    return {
        names[tid]: [p.id for p in sorted(ps, key=lambda p: (p.driver == "dagger", p.number)) if p.id in sampled.get(names[tid], set())]
        for tid, ps in split_passes(store).train.items()
    }


def make_proposal(pid: int, group: Sequence[Vote], pass_frames: Callable[[int], list[Frame]], trained: Sequence[int]) -> Proposal:
    """The edge a group of votes makes (its confidence is the map's: :func:`map_confidence`). Its
    snapshots are taken on two of the passes the edge's recogniser is calibrated on (``trained``),
    those whose views made the most votes first, as a hand mark at the same metres would take them.
    A snapshot on the held-out pass would leave the recogniser one pass to calibrate on, and its
    held-out evaluation would see its own images (on the office, 17 of 20 proposed edges took one
    when the votes alone chose). Only when no pass the recogniser calibrates on was sampled are the
    voting passes used."""
    at = float(np.median([v.at_m for v in group]))
    entry = float(np.median([v.entry_m for v in group]))
    turn = circular_median(np.array([v.turn for v in group]))
    weight: dict[int, int] = defaultdict(int)
    for v in group:
        weight[v.src_pass] += v.pairs
    ranked = sorted(weight, key=lambda q: -weight[q])
    usable = [q for q in ranked if q in trained] + [q for q in trained if q not in weight]
    snaps = []
    for pid_pass in (usable or ranked)[:2]:
        picked = snapshot_before(pass_frames(pid_pass), at)
        if picked:
            snaps.append(picked)
    pairs = sum(v.pairs for v in group)
    alongside = float(np.median([v.alongside_m for v in group])) if abs(turn) <= TURNING else 0.0
    return Proposal(pid, group[0].src, group[0].dst, at, entry, turn, snaps, 0.0, len(group), pairs, 0.0, alongside)


def job_propose(ctx: Any) -> int | None:
    """A job (kind ``propose``) that proposes the project's graph and saves the proposals, as
    ``tng-studio graph propose`` does (the studio's *Propose graph*)."""
    from tng_studio.learning.encoder import load_encoder

    encoder = load_encoder()
    result = propose_graph(ctx.store, encoder.encode_pooled, encoder.id, progress=lambda f, m: ctx.progress(f, message=m, force=True))
    save_proposals(ctx.store, result)
    ctx.log(f"{len(result.proposals)} proposals in {result.seconds:.1f} s; saved to {proposals_path(ctx.store)}")
    return None
