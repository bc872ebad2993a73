"""Saved proposals and what a reviewer does with one: load and save them
(``<project>/proposals/proposals.json``), move a proposal's mark, accept it as an edge."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tng_studio.navigation.propose.records import Proposal, ProposalError, ProposalSet, ProposalWarning
from tng_studio.store import Frame, ProjectStore
from tng_studio.teach import SNAPSHOT_FRAMES, SNAPSHOT_SPACING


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


def snapshot_before(frames: Sequence[Frame], at: float) -> list[int]:
    """Frame ids of a snapshot taken as a hand mark at ``at`` takes it: the last frames before it."""
    before = [k for k, f in enumerate(frames) if f.odom_distance <= at]
    if not before:
        return []
    last = before[-1]
    return [frames[k].id for k in range(last, max(-1, last - SNAPSHOT_SPACING * SNAPSHOT_FRAMES), -SNAPSHOT_SPACING)][::-1]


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
        snaps.append(snapshot_before(frames, at_m))
    proposal.snapshot_frames = [s for s in snaps if s]
    proposal.at_m = at_m


def accept(store: ProjectStore, proposal: Proposal) -> None:
    """Add the proposal's edge with its snapshots, as a hand mark would (``marked_by="proposed"``)."""
    for snap in proposal.snapshot_frames:
        frames = [store.frame(fid) for fid in snap]
        store.add_snapshot("intersection", proposal.src, frames=frames, edge_to=proposal.dst, marked_by="proposed", at_m=proposal.at_m)
    store.add_edge(proposal.src, proposal.dst, at_m=proposal.at_m, entry_m=proposal.entry_m, turn=proposal.turn)
    proposal.status = "accepted"
