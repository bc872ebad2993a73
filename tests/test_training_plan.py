"""What "Train what navigation needs" queues, and in which order: the classifier, then a controller
per trajectory, then the recognisers; only what is missing or older than its data; and what cannot
be trained yet, named with its fix (the recogniser job refuses such a graph before any work). The
Studio's checklist is ticked from the same project state."""

from __future__ import annotations

from pathlib import Path

import pytest
from test_store import image, record

from tng_studio.jobs import JobContext
from tng_studio.learning.features import TrainingError
from tng_studio.store import ProjectStore
from tng_studio.studio.checklist_panel import checklist, checklist_html
from tng_studio.training_plan import navigation_plan


@pytest.fixture
def store(tmp_path: Path) -> ProjectStore:
    s = ProjectStore.create(tmp_path / "plan", world="office")
    yield s
    s.close()


def long_pass(store: ProjectStore, name: str, frames: int = 60) -> int:
    """A pass of ``frames`` frames 0.1 m apart (6 m by default)."""
    if name not in {t.name for t in store.trajectories()}:
        store.add_trajectory(name)
    p = store.start_pass(name, "operator")
    for k in range(frames):
        store.add_frame(p.id, image(k % 7), 0.1 * k, 0.5, 0.0, (0.1 * k, 0.0, 0.0, 0.1 * k), "operator")
    store.finish_pass(p.id)
    return p.id


def jobs(store: ProjectStore, *controllers: str) -> list[str]:
    return [p.label for p in navigation_plan(store, controllers or ("regression",)).jobs]


def test_the_classifier_then_each_trajectorys_controller_then_the_recognisers(store: ProjectStore) -> None:
    """Passes taught outside the simulator (no ground truth): no people head (its views are rendered
    around recorded simulator poses)."""
    a = long_pass(store, "A")
    long_pass(store, "B")
    store.add_mark("intersection", "A", store.frames(a)[10:13], edge_to="B", turn=1.57)
    assert jobs(store) == ["classifier", "regression A", "regression B", "recogniser"]
    assert jobs(store, "detection") == ["classifier", "detection A", "detection B", "recogniser"]  # only when asked
    plan = navigation_plan(store)
    assert not plan.blocked and not plan.done and {p.why for p in plan.jobs} == {"no model yet"}
    store.add_job("classifier", {})  # queued already (a second press, or another program): not queued twice
    plan = navigation_plan(store)
    assert [p.label for p in plan.jobs] == ["regression A", "regression B", "recogniser"] and plan.under_way == ("classifier",)


def test_up_to_date_models_are_left_out_until_new_data_arrives(store: ProjectStore) -> None:
    long_pass(store, "A")
    long_pass(store, "B")
    a, b = store.trajectory("A").id, store.trajectory("B").id
    store.add_model("regression", "models/a.pt", a, {"input": "columns"})
    store.add_model("classifier", "models/c.pt", None, {"classes": ["A", "B"]})
    plan = navigation_plan(store)
    assert [p.label for p in plan.jobs] == ["regression B"] and plan.current == ("classifier", "regression A")
    # A controller trained before column features (it reads pooled ones) is trained again.
    store.add_model("regression", "models/b0.pt", b, {})
    assert [(p.label, p.why) for p in navigation_plan(store).jobs] == [("regression B", "reads pooled features")]
    store.add_model("regression", "models/b.pt", b, {"input": "columns"})
    assert navigation_plan(store).done
    long_pass(store, "A")  # a new pass of A: its controller and the classifier learn from it
    plan = navigation_plan(store)
    assert [(p.label, p.why) for p in plan.jobs] == [("classifier", "new data since"), ("regression A", "new data since")]
    store.rename_trajectory("B", "Bee")  # the classifier names trajectories: it must learn the new name
    assert "classifier" in jobs(store)
    assert [p.label for p in navigation_plan(store, stale_only=False).jobs] == ["classifier", "regression A", "regression Bee"]


def test_what_cannot_be_trained_yet_is_named_with_its_fix(store: ProjectStore) -> None:
    plan = navigation_plan(store)
    assert plan.jobs == () and "record a second one" in plan.blocked[0]
    record(store, "A", frames=5)  # recorded in the simulator (ground truth kept): the people head can be trained, last
    store.add_trajectory("B")
    plan = navigation_plan(store)
    assert [p.label for p in plan.jobs] == ["regression A", "people"]
    assert any("B has no complete pass: record one, or delete it" in b for b in plan.blocked)
    # A short pass: nothing 4 m from the mark to tell the place from elsewhere.
    short = record(store, "B", frames=8)
    store.add_mark("intersection", "B", store.frames(short)[-3:], edge_to="A", turn=0.0)
    plan = navigation_plan(store)
    assert "recogniser" not in [p.label for p in plan.jobs]
    assert any("edge B->A" in b and "record a longer pass of B" in b for b in plan.blocked), plan.blocked


def test_the_recogniser_job_refuses_a_bad_edge_before_any_work(
    store: ProjectStore, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from tng_studio.learning import train

    a = long_pass(store, "A")
    long_pass(store, "B")
    store.add_mark("intersection", "A", store.frames(a)[10:13], edge_to="B", turn=1.57)
    store.add_edge("B", "A")  # added in the Graph tab, never marked
    monkeypatch.setattr(train, "_encoder", lambda ctx: pytest.fail("the job loaded the encoder before checking the edges"))
    with open(tmp_path / "job.log", "w") as log, pytest.raises(TrainingError) as refused:
        train.job_recogniser(JobContext(store, store.add_job("recogniser", {}), log))
    assert "edge B->A has no intersection snapshot: mark it while recording B, or remove the edge (Graph tab)" in str(refused.value)
    assert any("edge B->A has no intersection snapshot" in b for b in navigation_plan(store).blocked)


def test_the_checklist_is_ticked_from_the_project(store: ProjectStore) -> None:
    def ticks() -> dict[str, bool]:
        return {s.key: s.done for s in checklist(store)}

    assert ticks() == {"record": False, "second": False, "mark": False, "train": False, "goal": False}
    a = long_pass(store, "A")
    assert ticks()["record"] and not ticks()["second"]
    long_pass(store, "B")
    store.add_edge("B", "A")  # an edge without a snapshot is not a marked meeting
    steps = {s.key: s for s in checklist(store)}
    assert steps["second"].done and not steps["mark"].done and "B → A has no snapshot" in steps["mark"].note
    store.remove_edge("B", "A")
    store.add_mark("intersection", "A", store.frames(a)[10:13], edge_to="B", turn=1.57)
    steps = {s.key: s for s in checklist(store)}
    assert steps["mark"].done and not steps["train"].done and steps["train"].can_act
    assert steps["train"].note == "to train: classifier, regression A, regression B, recogniser"
    job = store.add_job("classifier", {})
    assert "1 job(s) queued or running" in {s.key: s for s in checklist(store)}["train"].note
    store.set_job_status_if(job.id, ["queued"], "cancelled")
    for kind, tid in (("classifier", None), ("regression", store.trajectory("A").id), ("regression", store.trajectory("B").id)):
        store.add_model(kind, f"models/{kind}{tid}.pt", tid, {"classes": ["A", "B"], "input": "columns"})
    store.add_model("recogniser", "models/r.pt", None, {"trajectory_names": ["A", "B"]})
    assert ticks() == {"record": True, "second": True, "mark": True, "train": True, "goal": False}
    # What a trip drives without (the people head) may still be training: a goal can be clicked, and the step says so.
    store.add_job("people", {})
    steps = {s.key: s for s in checklist(store)}
    assert steps["train"].done and steps["goal"].note.startswith("still training: people (the robot drives without it")
    # The last step ticks by the trip that arrived in the studio, and the checklist says it is done.
    steps = checklist(store, arrived="goal 1: PA 100.0% in 19.1 s")
    assert all(s.done for s in steps) and steps[-1].note.startswith("the robot reached goal 1: PA 100.0%")
    assert "<b>Done.</b> the robot reached goal 1" in checklist_html(steps) and "Next:" not in checklist_html(steps)


def test_tng_studio_train_trains_what_navigation_needs_by_default(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from tng_studio.cli import main

    monkeypatch.setenv("TNG_PROJECTS", str(tmp_path))
    with ProjectStore.create(tmp_path / "cli", world="office") as store:
        long_pass(store, "A")
        store.add_trajectory("B")
        store.add_model("regression", "models/a.pt", store.trajectory("A").id, {"input": "columns"})
    assert main(["train", "--project", "cli"]) == 1  # nothing it can train: it says what and why
    out = capsys.readouterr().out
    assert "not trained: B has no complete pass" in out and "up to date: regression A" in out and "nothing to train" in out
    with ProjectStore.open(tmp_path / "cli") as store:
        store.delete_trajectory("B")
    assert main(["train", "--project", "cli"]) == 1
    assert "the trajectory classifier needs two recorded trajectories" in capsys.readouterr().out
    assert main(["train", "--project", "cli", "--kind", "navigation", "--trajectory", "A"]) == 2  # a usage error, named
    assert "--kind navigation trains what every trajectory needs" in capsys.readouterr().err
