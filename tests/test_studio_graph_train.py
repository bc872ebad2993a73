"""The Graph and Train tabs in a real browser: add an edge with a snapshot from the camera and
delete it again, and start training jobs from the page — one reaches done with its progress at
100% and a model with offline metrics, one fails and shows its error and log."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from studio_page import StudioPage, open_page, running_studio, wait_for

from sim.expert import Expert
from sim.sim import Sim
from sim.world import World
from tng_studio.store import ProjectStore
from tng_studio.studio import Studio
from tng_studio.studio.graph_panel import MARKER_Z
from tng_studio.teach import TeachingService


@pytest.fixture(scope="module")
def studio(tmp_path_factory: pytest.TempPathFactory, office: World) -> Iterator[Studio]:
    """A project with two short expert-driven trajectories (real renders) and an empty one."""
    root = tmp_path_factory.mktemp("studio-graph") / "graph"
    with ProjectStore.create(root, "office") as store, Sim(office) as sim:
        service = TeachingService(store, sim)
        for route in ("T1", "T5"):
            service.last_observation = sim.reset(1, route)
            expert = Expert(office.route(route))
            expert.reset(sim.pose)
            service.start_pass(route, driver="expert", route=route)
            for _ in range(60):
                service.step(expert.act(sim.pose, sim.dt), driver="expert")
            service.stop_pass()
        store.add_trajectory("empty")
    with running_studio(root) as s:
        yield s


@pytest.fixture(scope="module")
def ui(chromium, studio: Studio) -> Iterator[StudioPage]:  # type: ignore[no-untyped-def]
    with open_page(chromium, studio) as page:
        yield page


def test_adding_an_edge_with_a_camera_snapshot_and_removing_it(ui: StudioPage, studio: Studio) -> None:
    ui.tab("Graph")
    ui.page.locator("#tng-graph-svg g.vertex").nth(2).wait_for()
    ui.page.get_by_text("Add edge", exact=True).first.click()  # open the folder
    ui.choose("From", "T1")
    ui.choose("To", "T5")
    ui.click("Add with a snapshot from the camera now")
    ui.notification("Edge added")
    snaps = studio.loop.call(lambda s: s.store.snapshots(kind="intersection", edge=("T1", "T5")))
    assert len(snaps) == 1 and len(snaps[0].images) == 1
    ui.page.locator("#tng-graph-svg path.edge[data-src='T1'][data-dst='T5'][data-snapshots='1']").wait_for(state="attached")
    ui.page.locator("#tng-edge-info img").first.wait_for()
    ui.screenshot("05-graph-edge-added")
    ui.click("Remove edge…")
    ui.click("Remove T1 → T5")
    ui.notification("Edge removed")
    assert studio.loop.call(lambda s: s.store.edges()) == []
    ui.page.locator("#tng-graph-svg path.edge").first.wait_for(state="detached")
    assert ui.page.locator("#tng-warnings", has_text="cannot reach").count() == 1  # validation warnings next to the graph


def test_an_edge_with_a_picked_frame_and_an_edge_without_snapshots(ui: StudioPage, studio: Studio) -> None:
    ui.tab("Graph")
    ui.choose("From", "T5")
    ui.choose("To", "T1")
    ui.page.get_by_text("Frame of 'From'", exact=True).locator("xpath=following::*[@role='slider'][1]").focus()
    for _ in range(10):
        ui.page.keyboard.press("ArrowRight")
    ui.page.locator("xpath=//*[starts-with(normalize-space(text()), 'Picked frame 10 of T5')]").wait_for()
    ui.click("Add with the picked frame as snapshot")
    ui.notification("Edge added")
    frame_10 = studio.loop.call(lambda s: s.store.frames(s.store.passes("T5")[0].id))[10]
    snaps = studio.loop.call(lambda s: s.store.snapshots(kind="intersection", edge=("T5", "T1")))
    assert len(snaps) == 1 and [i.frame_id for i in snaps[0].images] == [frame_10.id]
    ui.page.locator("#tng-graph-svg path.edge[data-src='T5'][data-dst='T1'][data-snapshots='1']").wait_for(state="attached")
    # On the 3D map each vertex is a sphere on its route: a click on T5's selects it here.
    view = studio.panels["Graph"].view  # type: ignore[attr-defined]
    t5 = view.marker(next(v for v in view.vertices if v.name == "T5"))
    assert t5 is not None
    ui.choose("Vertex", "T1")
    ui.click_floor(t5[0], t5[1], z=MARKER_Z)
    ui.notification("selected T5")
    wait_for(lambda: studio.panels["Graph"].vertex.value == "T5", 5, "the Vertex field to follow the click")  # type: ignore[attr-defined]

    ui.choose("From", "T1")
    ui.choose("To", "T5")
    ui.click("Add edge")  # no snapshot yet: drawn dashed, and the validation says so
    ui.notification("Edge added")
    ui.page.locator("#tng-graph-svg path.edge[data-src='T1'][data-dst='T5'][data-snapshots='0']").wait_for(state="attached")
    ui.page.locator("#tng-warnings", has_text="edge T1 -> T5 has no intersection snapshot").wait_for()
    for label in ("T1 → T5", "T5 → T1"):
        ui.choose("Edge", label)
        ui.click("Remove edge…")
        ui.click(f"Remove {label}")
        ui.notification("Edge removed")
    assert studio.loop.call(lambda s: s.store.edges()) == []


def test_a_training_job_started_from_the_page_reaches_100_percent(ui: StudioPage, studio: Studio) -> None:
    ui.tab("Train")
    ui.choose("Model kind", "regression")
    ui.choose("Trajectory to train", "T1")
    ui.click("Train this model")
    row = ui.page.locator("#tng-jobs tr[data-job]").first
    row.wait_for()
    job_id = int(row.get_attribute("data-job") or 0)
    wait_for(lambda: studio.runner.status(job_id).status in ("running", "done"), 60, "the job to run", every=0.2)
    seen = set()

    def finished() -> bool:
        seen.add(row.get_attribute("data-progress"))
        return row.get_attribute("data-status") in ("done", "failed")

    wait_for(finished, 240, "the job to finish in the page", every=0.25)
    assert row.get_attribute("data-status") == "done", studio.runner.status(job_id).error
    assert row.get_attribute("data-progress") == "100"
    assert len(seen) >= 2, f"progress was not seen moving: {seen}"
    # Its loss plot: one point per logged step, drawn by uPlot in the Job folder.
    steps, losses = studio.panels["Train"].chart.data  # type: ignore[attr-defined]
    assert len(steps) >= 3 and np.all(np.isfinite(losses)) and losses[-1] < losses[0], (steps, losses)
    ui.page.get_by_text("Training loss").first.wait_for()
    # The new model with its offline metrics (one pass only: no held-out pass, so its training loss).
    ui.page.locator("#tng-models tr", has_text="regression").filter(has_text="train loss").wait_for()
    ui.screenshot("06-train-done")


def test_a_failed_job_shows_its_error_and_log(ui: StudioPage, studio: Studio) -> None:
    ui.choose("Trajectory to train", "empty")
    ui.click("Train this model")
    error = ui.page.locator("#tng-job-error", has_text="has no complete pass")
    error.wait_for(timeout=120_000)
    ui.page.locator("#tng-job-log", has_text="Traceback").wait_for()
    ui.screenshot("07-train-failed")


def test_train_a_trajectory_and_what_navigation_needs_queue_the_right_jobs(ui: StudioPage, studio: Studio) -> None:
    ui.tab("Train")

    def queued_after(job_id: int) -> list[tuple[str, str]]:
        return [(j.kind, str(j.params.get("trajectory", ""))) for j in studio.loop.call(lambda s: s.store.jobs()) if j.id > job_id]

    def cancel_after(job_id: int) -> None:  # cleanup: these tests check what is queued, not the training
        for j in studio.loop.call(lambda s: s.store.jobs()):
            if j.id > job_id and j.status in ("queued", "running"):
                studio.runner.cancel(j.id)
        wait_for(
            lambda: all(studio.runner.status(j.id).status not in ("queued", "running") for j in studio.loop.call(lambda s: s.store.jobs())),
            30,
            "the jobs to be cancelled",
        )

    last = max(j.id for j in studio.loop.call(lambda s: s.store.jobs()))
    ui.choose("Trajectory to train", "T5")
    ui.click("Train this trajectory's controllers")
    ui.notification("T5: jobs")
    assert queued_after(last) == [("regression", "T5"), ("detection", "T5")]
    cancel_after(last)

    # T1's regression controller is up to date (the 100% test trained it). The classifier waits for
    # 'empty' to be recorded (and says so), and there are no edges for recognisers. The passes were
    # recorded in the simulator, so the people head is queued, last.
    last = max(j.id for j in studio.loop.call(lambda s: s.store.jobs()))
    plan = ui.page.locator("#tng-plan", has_text="up to date: regression T1")
    plan.filter(has_text="to train, in this order: regression T5").wait_for()  # the plan after the cancel
    ui.click_until("Train what navigation needs", lambda: bool(queued_after(last)), "a job queued by the plan")
    text = ui.notification("queued, in this order")
    assert queued_after(last) == [("regression", "T5"), ("people", "")], text
    assert "empty has no complete pass" in text
    ui.page.locator(f"#tng-jobs tr[data-job='{last + 1}']").wait_for()  # the new job is listed
    ui.click("Cancel all jobs")
    ui.notification("cancelled")
    wait_for(
        lambda: all(studio.runner.status(j).status == "cancelled" for j in (last + 1, last + 2)), 30, "the jobs to be cancelled", every=0.2
    )
    ui.choose("Controller kind", "detection")  # detection only when asked
    ui.page.locator("#tng-plan", has_text="detection T1, detection T5").wait_for()
    ui.choose("Controller kind", "regression")
