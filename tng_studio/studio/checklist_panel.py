"""Above the tabs: what comes next for this project, as a short checklist ticked from the
project's real state (store queries), re-read whenever the project changes.

1. record a trajectory, 2. record a second, 3. mark where they meet, 4. train what navigation
needs, 5. click a goal. Each step says where its control is; the training step is also a button.
"""

from __future__ import annotations

import html
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING

import viser

from tng_studio.store import ProjectStore
from tng_studio.studio.callbacks import guarded
from tng_studio.training_plan import DRIVES_WITHOUT, navigation_plan

if TYPE_CHECKING:
    from tng_studio.studio.server import Studio

ORDER = 0.4  # after the camera, the driving state and the take-over button (live_panel), before the tabs


@dataclass(frozen=True)
class Step:
    """One step of the checklist: ``done`` from the project's state; ``how`` points at the control."""

    key: str
    title: str
    done: bool
    how: str
    note: str = ""  # what is missing, or under way
    can_act: bool = False  # its button would do something now (the training step: there are jobs to queue)


def checklist(store: ProjectStore, controller: str = "regression", arrived: str | None = None) -> list[Step]:
    """The steps from an empty project to the robot at a goal, ticked from ``store``; the last one
    by ``arrived``, the trip that reached its goal in this studio (a trip leaves nothing in the
    project)."""
    counts = store.counts()
    recorded = [n for n, c in counts.items() if c["passes"] > 0]
    g = store.graph()
    marked = [(a, b) for a, b, d in g.edges(data=True) if d["snapshots"] > 0]
    unmarked = [(a, b) for a, b, d in g.edges(data=True) if d["snapshots"] == 0]
    plan = navigation_plan(store, (controller,))
    active = [j for j in store.jobs() if j.status in ("queued", "running", "cancelling")]
    dead = {p.id for p in store.interrupted_passes()}
    names = {t.id: t.name for t in store.trajectories()}
    recording = [names[p.trajectory_id] for p in store.passes() if p.status == "recording" and p.id not in dead]
    record_note = f"recording {recording[0]}: drive along its route, then press Stop pass" if recording else ""
    needed = [j for j in active if j.kind not in DRIVES_WITHOUT]
    # A goal can be clicked once a trip has what it needs: the rest trains on meanwhile, and says so.
    trained = plan.drivable and not needed
    goal_note = ""
    if active and trained:
        kinds = ", ".join(sorted({j.kind for j in active}))
        train_note = goal_note = f"still training: {kinds} (the robot drives without it meanwhile; progress in the Train tab)"
    elif active:
        train_note = f"training: {len(active)} job(s) queued or running (progress in the Train tab; Cancel all jobs stops them)"
    elif plan.jobs:
        train_note = f"to train: {', '.join(p.label for p in plan.jobs)}"
    else:
        train_note = plan.blocked[0] if plan.blocked else ""
    mark_note = f"edge {unmarked[0][0]} → {unmarked[0][1]} has no snapshot: mark it, or remove it (Graph tab)" if unmarked else ""
    return [
        Step(
            "record",
            "Record a trajectory",
            len(recorded) >= 1,
            "Teach → Record: type a name, Start pass, drive (keys i, j, l; k stops), Stop pass.",
            record_note,
        ),
        Step(
            "second",
            "Record a second",
            len(recorded) >= 2,
            "Teach → Record: another name, and a route that crosses or joins the first.",
            record_note,
        ),
        Step(
            "mark",
            "Mark where they meet",
            bool(marked) and not unmarked,
            "Recording where they meet: choose Intersection toward and Turn onto it, then Mark intersection.",
            mark_note,
        ),
        Step(
            "train",
            "Train what navigation needs",
            trained,
            "Train now (or Train tab → Train what navigation needs): classifier, controllers, recognisers.",
            train_note,
            can_act=bool(plan.jobs) and not active,
        ),
        Step(
            "goal",
            "Click a goal",
            arrived is not None,
            "Navigate tab: click a goal image, and the robot drives there.",
            f"the robot reached {arrived}; send it to another goal, or teach more" if arrived else goal_note,
        ),
    ]


def checklist_html(steps: list[Step]) -> str:
    nxt = next((s for s in steps if not s.done), steps[-1])
    items = []
    for k, s in enumerate(steps, 1):
        state = "done" if s.done else "next" if s is nxt else "todo"
        mark = "✓" if s.done else str(k)
        items.append(
            f'<span class="tng-step tng-step-{state}" data-step="{s.key}" data-done="{int(s.done)}" title="{html.escape(s.how)}">'
            f'<span class="tng-step-mark">{mark}</span>{html.escape(s.title)}</span>'
        )
    note = f'<div class="tng-warn tng-next">{html.escape(nxt.note)}</div>' if nxt.note and not nxt.done else ""
    # Every step done: say so, and what the last one saw.
    line = f"<b>Done.</b> {html.escape(nxt.note)}" if nxt.done else f"<b>Next: {html.escape(nxt.title)}.</b> {html.escape(nxt.how)}"
    return (
        "<style>"
        ".tng-steps { display: flex; flex-wrap: wrap; gap: 2px 6px; font-size: 0.8em; padding: 0 0.75em; }"
        ".tng-step { white-space: nowrap; color: #868e96; }"
        ".tng-step-done { color: #1f7a5a; }"
        ".tng-step-next { color: #212529; font-weight: 600; }"
        ".tng-step-mark { display: inline-block; min-width: 1.3em; height: 1.3em; line-height: 1.3em; margin-right: 3px;"
        " text-align: center; border-radius: 50%; background: #e9ecef; font-size: 0.85em; }"
        ".tng-step-done .tng-step-mark { background: #1f7a5a; color: white; }"
        ".tng-step-next .tng-step-mark { background: #f08c00; color: white; }"
        ".tng-next { font-size: 0.8em; padding: 2px 0.75em 0; line-height: 1.35; }"
        "</style>"
        f'<div id="tng-checklist" data-next="{nxt.key if not nxt.done else ""}">'
        f'<div class="tng-steps">{"".join(items)}</div>'
        f'<div class="tng-next">{line}</div>{note}</div>'
    )


class ChecklistPanel:
    """The checklist above the tabs, with the training step's button (the Train tab's)."""

    def __init__(self, studio: Studio) -> None:
        self.studio = studio
        gui = studio.server.gui
        self._lock = threading.Lock()
        self._reader = ProjectStore.open(studio.store.root, verify=False)  # never the simulator thread's connection
        self.view = gui.add_html("", order=ORDER)
        self.train_btn = gui.add_button(
            "Train now",
            icon=viser.Icon.PLAYER_PLAY,
            color="green",
            order=ORDER + 0.01,
            visible=False,
            hint="The same as Train what navigation needs in the Train tab",
        )
        self.train_btn.on_click(guarded("Train now")(self._train))
        self.steps: list[Step] = []
        self._shown_arrival: str | None = None
        self.refresh()

    def _arrived(self) -> str | None:
        nav = self.studio.panels.get("Navigate")
        return getattr(nav, "last_arrival", None)

    def _controller(self) -> str:
        train = self.studio.panels.get("Train")
        return str(getattr(train, "controller_kind", "regression"))

    def refresh(self, select: str | None = None) -> None:
        with self._lock:
            self._shown_arrival = self._arrived()
            steps = checklist(self._reader, self._controller(), self._shown_arrival)
            self.steps = steps
        content = checklist_html(steps)
        if content != self.view.content:
            self.view.content = content
        nxt = next((s for s in steps if not s.done), None)
        show = nxt is not None and nxt.key == "train" and nxt.can_act and "Train" in self.studio.panels
        if self.train_btn.visible != show:
            self.train_btn.visible = show

    def tick(self) -> None:
        if self._arrived() != self._shown_arrival:  # else it changes only with the project: refresh
            self.refresh()

    def _train(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        train = self.studio.panels.get("Train")
        if train is not None:
            train.train_needed(event.client)  # type: ignore[attr-defined]

    def close(self) -> None:
        with self._lock:
            self._reader.close()
