"""What to train so that the robot can navigate: one plan, shared by the studio's *Train what
navigation needs* button and ``tng-studio train --kind navigation``.

The navigator (:mod:`tng_studio.navigation.bundle`) loads the trajectory classifier (it names the
trajectory a goal image, or the robot, is on; it must know every trajectory), a controller per
trajectory it drives on, the intersection recognisers of the edges it crosses, and the pooled
features of every recorded pass (cached by the classifier's job). Goal recognisers are calibrated
when a goal is clicked, from the recording: nothing to train for them.

The jobs are queued in the order that makes goals reachable soonest, since the runner runs them one
after another: the **classifier** first (every goal needs it, and its job caches every pass's
features), then the **controllers**, trajectory by trajectory (a goal on a trajectory the robot is
on can be reached once that trajectory's controller exists), then the **recognisers** (needed to
cross from one trajectory to another), then the **people head** (the robot waits for people it
finds in its way; without it, it drives on; trained on simulator views around the recorded poses,
so only for passes recorded in the simulator). A model that exists and is newer than the data it learns
from is up to date and left out, and so is one whose job is already queued or running.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from tng_studio.store import ModelRecord, ProjectStore

CONTROLLER_KINDS = ("regression", "detection")
# Kinds a trip can start without: with no people head the navigator drives on (it waits for nobody).
DRIVES_WITHOUT = ("people",)


@dataclass(frozen=True)
class Planned:
    """One job to queue: its kind, parameters and why it is needed."""

    kind: str
    params: dict[str, Any]
    why: str

    @property
    def label(self) -> str:
        t = self.params.get("trajectory")
        return f"{self.kind} {t}" if t else self.kind


@dataclass(frozen=True)
class Plan:
    """The jobs to queue, in order; what cannot be trained yet (each with its fix); what is up to
    date; what is being trained already (queued or running)."""

    jobs: tuple[Planned, ...] = ()
    blocked: tuple[str, ...] = ()
    current: tuple[str, ...] = field(default_factory=tuple)
    under_way: tuple[str, ...] = field(default_factory=tuple)

    @property
    def done(self) -> bool:
        """Everything navigation needs exists and is up to date."""
        return not self.jobs and not self.blocked and not self.under_way

    @property
    def drivable(self) -> bool:
        """Everything a trip needs exists and is up to date; what it drives without
        (:data:`DRIVES_WITHOUT`) may still be missing or training."""
        jobs = [j for j in self.jobs if j.kind not in DRIVES_WITHOUT]
        under_way = [label for label in self.under_way if label.split()[0] not in DRIVES_WITHOUT]
        return not jobs and not self.blocked and not under_way


def navigation_plan(store: ProjectStore, controllers: Sequence[str] = ("regression",), stale_only: bool = True) -> Plan:
    """The jobs that give ``store`` what navigation needs (see the module docstring), with
    ``controllers`` of the given kinds (regression by default; detection only when asked). With
    ``stale_only`` False every model is trained again."""
    from tng_studio.learning.train import recogniser_problems

    unknown = [k for k in controllers if k not in CONTROLLER_KINDS]
    if unknown:
        raise ValueError(f"controller kinds {unknown}: expected {' or '.join(CONTROLLER_KINDS)}")
    trajectories = store.trajectories()
    ended: dict[int, float] = {}
    for p in store.passes():
        if p.status == "complete":
            ended[p.trajectory_id] = max(ended.get(p.trajectory_id, 0.0), p.ended or p.started)
    models = store.models()
    active = {Planned(j.kind, j.params, "").label for j in store.jobs() if j.status in ("queued", "running", "cancelling")}
    jobs: list[Planned] = []
    blocked: list[str] = []
    current: list[str] = []
    under_way: list[str] = []

    def plan(
        kind: str, params: dict[str, Any], model: ModelRecord | None, since: float, stale: bool = False, why: str = "new data since"
    ) -> None:
        label = Planned(kind, params, "").label
        if label in active:
            under_way.append(label)
        elif model is None:
            jobs.append(Planned(kind, params, "no model yet"))
        elif not stale_only:
            jobs.append(Planned(kind, params, "trained again"))
        elif model.created < since:
            jobs.append(Planned(kind, params, "new data since"))
        elif stale:
            jobs.append(Planned(kind, params, why))
        else:
            current.append(label)

    recorded = [t for t in trajectories if t.id in ended]
    unrecorded = [t.name for t in trajectories if t.id not in ended]
    if unrecorded:
        blocked.append(
            f"{', '.join(unrecorded)} {'has' if len(unrecorded) == 1 else 'have'} no complete pass: record one, or delete "
            f"{'it' if len(unrecorded) == 1 else 'them'} (Teach → Trajectories); the classifier and navigation need every trajectory"
        )
    if len(trajectories) < 2:
        blocked.append("the trajectory classifier needs two recorded trajectories: record a second one (Teach tab)")
    elif not unrecorded:
        model = _newest(models, "classifier", None)
        renamed = model is not None and set(model.meta.get("classes", [])) != {t.name for t in trajectories}
        plan("classifier", {}, model, max(ended.values()), stale=renamed)
    for t in recorded:
        for kind in controllers:
            model = _newest(models, kind, t.id)
            # A regression controller that reads pooled features cannot tell which side of its lane
            # it is on (see encoder.column_features): it is trained again on column features.
            pooled = kind == "regression" and model is not None and model.meta.get("input", "pooled") != "columns"
            plan(kind, {"trajectory": t.name}, model, ended[t.id], stale=pooled, why="reads pooled features")
    if store.edges():
        problems = recogniser_problems(store)
        if problems:
            blocked += [f"recognisers: {p}" for p in problems]
        else:
            model = _newest(models, "recogniser", None)
            snaps = store.snapshots(kind="intersection")
            since = max([s.created for s in snaps] + list(ended.values()))
            renamed = model is not None and set(model.meta.get("trajectory_names", [])) != {t.name for t in trajectories}
            plan("recogniser", {}, model, since, stale=renamed)
    if recorded and store.has_simulator_frames():
        plan("people", {}, _newest(models, "people", None), max(ended.values()))
    return Plan(tuple(jobs), tuple(blocked), tuple(current), tuple(under_way))


def _newest(models: list[ModelRecord], kind: str, trajectory_id: int | None) -> ModelRecord | None:
    found = [m for m in models if m.kind == kind and m.trajectory_id == trajectory_id]
    return max(found, key=lambda m: m.created) if found else None
