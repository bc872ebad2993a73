"""Graph tab → *Graph proposals*: the graph proposed from the recorded passes, reviewed one proposal at
a time.

*Propose graph* runs the proposer (:mod:`tng_studio.navigation.propose`) as a job, like training
(its progress shows here and in the Train tab). Each proposal is drawn dotted in the diagram and as
a small purple marker where its snapshots were taken on the map, and is listed with its snapshots,
confidence and warnings (each with its picture). The operator accepts it (optionally after moving
the mark along the source trajectory: the snapshots are taken again before the new mark), rejects
it, or accepts all that are left. Accepted edges are ordinary edges with ``marked_by="proposed"``
snapshots; train the recognisers afterwards (Train tab → Train what navigation needs).
"""

from __future__ import annotations

import base64
import html
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any

import viser

from tng_studio.navigation.propose import Proposal, ProposalError, ProposalSet, accept, load_proposals, move_mark, save_proposals
from tng_studio.studio.callbacks import guarded, notify, set_value

if TYPE_CHECKING:
    from tng_studio.studio.server import Studio

if TYPE_CHECKING:
    from tng_studio.studio.graph_panel import GraphPanel

NONE = "(choose a proposal)"
MARKER_Z = 1.0
MARKER_COLOR = (156, 54, 181)  # the diagram's PROPOSED_COLOR


class ProposalsPanel:
    def __init__(self, studio: Studio, graph: GraphPanel) -> None:
        self.studio, self.graph = studio, graph
        self.loop, self.runner = studio.loop, studio.runner
        self._lock = threading.Lock()
        self._set: ProposalSet | None = None
        self._job: int | None = None
        self._shown: tuple[int, str, float] | None = None
        gui = studio.server.gui
        with gui.add_folder("Graph proposals", expand_by_default=False):
            self.run_btn = gui.add_button(
                "Propose graph", icon=viser.Icon.WAND, hint="Find where the recorded trajectories meet, from their images and odometry"
            )
            self.status = gui.add_html("")
            self.pick = gui.add_dropdown("Proposal", (NONE,), initial_value=NONE)
            self.info = gui.add_html("")
            self.at = gui.add_number("Leave source at (m)", initial_value=0.0, min=0.0, step=0.1, hint="Odometry metres along the source")
            self.accept_btn = gui.add_button("Accept proposal", icon=viser.Icon.CHECK, color="green")
            self.reject_btn = gui.add_button("Reject proposal", icon=viser.Icon.X, color="red")
            self.accept_all_btn = gui.add_button("Accept all proposed", icon=viser.Icon.CHECKS)
        self.run_btn.on_click(guarded("Propose graph")(self._run))
        self.pick.on_update(guarded("Proposal")(lambda e: self._show()))
        self.accept_btn.on_click(guarded("Accept proposal")(self._accept))
        self.reject_btn.on_click(guarded("Reject proposal")(self._reject))
        self.accept_all_btn.on_click(guarded("Accept all proposed")(self._accept_all))
        self.reload()

    # ---- the proposals ----------------------------------------------------------------------

    def reload(self) -> None:
        """Read the project's saved proposals and show them."""
        got = self.loop.call(lambda s: load_proposals(s.store))
        with self._lock:
            self._set = got
        self._fill()

    def pending(self) -> list[tuple[str, str, float]]:
        """(source, target, confidence) of the proposals still to review (for the diagram)."""
        with self._lock:
            s = self._set
        return [(p.src, p.dst, p.confidence) for p in s.proposals if p.status == "proposed"] if s else []

    def _fill(self) -> None:
        with self._lock:
            s = self._set
        labels = [_label(p) for p in s.proposals] if s else []
        opts = (NONE, *labels)
        with self.studio.server.atomic():
            # It keeps its proposal (whose label shows its status) while it is listed, else shows the placeholder.
            shown = self.pick.value.split(" ", 1)[0]
            self.pick.options = opts
            set_value(self.pick, next((o for o in opts if o != NONE and o.split(" ", 1)[0] == shown), NONE))
            if s is None:
                self.status.content = (
                    '<div class="tng-status" id="tng-proposals-status">no proposals yet: record the trajectories in one session, '
                    "then Propose graph</div>"
                )
            else:
                left = sum(p.status == "proposed" for p in s.proposals)
                self.status.content = (
                    f'<div class="tng-status" id="tng-proposals-status">{len(s.proposals)} proposal(s), {left} to review; '
                    f"{len(s.ambiguous)} look-alike place(s) set aside; found in {s.seconds:.1f} s</div>"
                )
        self._shown = None
        self._show()
        self._draw_3d()
        self.graph.redraw_diagram()

    def _selected(self) -> Proposal | None:
        with self._lock:
            s = self._set
        return next((p for p in s.proposals if _label(p) == self.pick.value), None) if s else None

    def _show(self) -> None:
        p = self._selected()
        if p is None:
            self.info.content = ""
            return
        key = (p.id, p.status, p.at_m)
        if key == self._shown:
            return
        self._shown = key
        root = self.studio.store.root
        frames = [fid for snap in p.snapshot_frames for fid in snap]
        images = self.loop.call(lambda s: [s.store.frame(fid).image for fid in frames])
        thumbs = "".join(f'<img alt="snapshot image" src="data:image/jpeg;base64,{_b64(root / im)}">' for im in images[:6])
        warns = "".join(
            f'<div class="tng-warn">⚠ {html.escape(w.text)}</div>'
            + (f'<img class="tng-wide" alt="{html.escape(w.kind)}" src="data:image/png;base64,{_b64(root / w.picture)}">' * bool(w.picture))
            for w in p.warnings
        )
        turn = f"turn {p.turn * 57.2958:+.0f}°"
        self.info.content = (
            f'<div id="tng-proposal-info"><div class="tng-status"><b>{html.escape(p.src)} → {html.escape(p.dst)}</b> ({p.kind}, {turn}): '
            f"leave at {p.at_m:.1f} m, enter at {p.entry_m:.1f} m; confidence {p.confidence:.2f} from {p.votes} pass pair(s); "
            f'<b>{p.status}</b></div><div class="tng-thumbs">{thumbs}</div>{warns or "<div class=tng-ok>✓ no warnings</div>"}</div>'
        )
        set_value(self.at, round(p.at_m, 1))
        undecided = p.status == "proposed"
        self.accept_btn.disabled = self.reject_btn.disabled = self.at.disabled = not undecided

    def _draw_3d(self) -> None:
        scene = self.studio.server.scene
        scene.remove_by_name("/proposals")
        with self._lock:
            s = self._set
        if s is None:
            return
        todo = [p for p in s.proposals if p.status == "proposed" and p.snapshot_frames]
        # Where the snapshots were taken, from the simulator's record of the pass: display only (the
        # proposer itself never reads it), as the graph's edge arrows are placed.
        places = self.loop.call(lambda st: [st.store.frame(p.snapshot_frames[0][-1]) for p in todo])
        for p, f in zip(todo, places, strict=True):
            if f.gt_x is None or f.gt_y is None:
                continue
            marker = scene.add_icosphere(f"/proposals/{p.id}", radius=0.3, color=MARKER_COLOR, position=(f.gt_x, f.gt_y, MARKER_Z))
            marker.on_click(self._clicked(p))

    def _clicked(self, p: Proposal) -> Any:
        def clicked(event: Any) -> None:
            self.studio.floor.node_clicked()
            set_value(self.pick, _label(p))
            notify(event.client, "Proposal", f"selected {p.src} → {p.dst} (Graph tab → Propose graph)", "blue", 3)

        return clicked

    # ---- actions ----------------------------------------------------------------------------

    def _run(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        if self._job is not None and self.runner.status(self._job).status in ("queued", "running"):
            raise ProposalError(f"the proposer is already running (job {self._job}); wait for it")
        self._job = self.runner.submit("propose", {})
        self.status.content = f'<div class="tng-status" id="tng-proposals-status">proposing the graph (job {self._job})…</div>'
        notify(event.client, "Propose graph", f"started job {self._job}: its progress shows here and in the Train tab", "blue", 5)

    def _save(self) -> None:
        with self._lock:
            s = self._set
        if s is not None:
            self.loop.call(lambda st: save_proposals(st.store, s))

    def _decide(self, p: Proposal, at: float | None) -> None:
        def run(st: Any) -> None:
            if at is not None and abs(at - p.at_m) > 0.05:
                move_mark(st.store, p, at)
            accept(st.store, p)

        self.loop.call(run)

    def _accept(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        p = self._undecided("Accept proposal")
        self._decide(p, float(self.at.value))
        self._save()
        self.studio.panels_changed()
        then = "train its recogniser (Train → Train what navigation needs)"
        notify(event.client, "Proposal accepted", f"added edge {p.src} → {p.dst}; {then}", "green", 6)

    def _reject(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        p = self._undecided("Reject proposal")
        p.status = "rejected"
        self._save()
        self._fill()
        notify(event.client, "Proposal rejected", f"{p.src} → {p.dst} left out", "gray", 4)

    def _accept_all(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        with self._lock:
            s = self._set
        todo = [p for p in s.proposals if p.status == "proposed"] if s else []
        if not todo:
            raise ProposalError("Accept all proposed: nothing is left to review; Propose graph first")
        for p in todo:
            self._decide(p, None)
        self._save()
        self.studio.panels_changed()
        then = "train their recognisers (Train → Train what navigation needs)"
        notify(event.client, "Proposals accepted", f"added {len(todo)} edge(s); {then}", "green", 6)

    def _undecided(self, what: str) -> Proposal:
        p = self._selected()
        if p is None:
            raise ProposalError(f"{what}: no proposal selected; Propose graph first")
        if p.status != "proposed":
            raise ProposalError(f"{what}: {p.src} → {p.dst} is already {p.status}")
        return p

    def tick(self) -> None:
        if self._job is None:
            return
        job = self.runner.status(self._job)
        if job.status in ("queued", "running"):
            events = self.runner.events(job.id)
            said = html.escape(events[-1].message) if events and events[-1].message else "starting"
            self.status.content = (
                f'<div class="tng-status" id="tng-proposals-status">proposing the graph (job {job.id}): {job.progress:.0%}, {said}</div>'
            )
            return
        self._job = None
        if job.status == "done":
            self.reload()
        else:
            self.status.content = (
                f'<div class="tng-warn" id="tng-proposals-status">the proposer {job.status}: {html.escape(job.error or "")}</div>'
            )


def _label(p: Proposal) -> str:
    mark = {"proposed": "?", "accepted": "✓", "rejected": "✗", "ambiguous": "≈"}.get(p.status, "")
    return f"#{p.id} {p.src} → {p.dst} · {p.confidence:.2f} {mark}"


def _b64(path: Path) -> str:
    try:
        return base64.b64encode(path.read_bytes()).decode()
    except OSError:
        return ""
