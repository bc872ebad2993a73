"""Proposals scored against the world's route geometry (ground truth: for measuring the proposer
only, never one of its inputs)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sim.geometry import Polyline
from tng_studio.navigation.propose.records import Proposal
from tng_studio.store import ProjectStore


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
