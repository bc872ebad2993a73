"""A newcomer in the Teach and Train tabs, in a real browser at the size they used (1400×950), with
only clicks and keys: the checklist says what comes next and ticks it from the project; nothing is
marked toward a trajectory nobody chose; the trajectories table counts the pass while it records;
a mark is undone whole (its edge goes with it) and redone; one button queues what navigation needs
in the order that makes goals reachable soonest; Cancel all stops it all."""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import pytest
from studio_page import StudioPage, open_page, running_studio, wait_for

from sim.expert import Expert
from sim.sim import Sim
from sim.world import World
from tng_studio.store import ProjectStore
from tng_studio.studio import Studio
from tng_studio.studio.teach_panel import CHOOSE
from tng_studio.teach import TeachingService

SIZE = {"width": 1400, "height": 950}


@pytest.fixture(scope="module")
def studio(tmp_path_factory: pytest.TempPathFactory, office: World) -> Iterator[Studio]:
    """A project with one trajectory already taught: T5, a short expert pass east along the south corridor."""
    root = tmp_path_factory.mktemp("studio-newcomer") / "newcomer"
    with ProjectStore.create(root, "office") as store, Sim(office) as sim:
        service = TeachingService(store, sim)
        service.last_observation = sim.reset(1, "T5")
        expert = Expert(office.route("T5"))
        expert.reset(sim.pose)
        service.start_pass("T5", driver="expert", route="T5")
        for _ in range(40):
            service.step(expert.act(sim.pose, sim.dt), driver="expert")
        service.stop_pass()
    with running_studio(root) as s:  # the robot starts in the lobby, facing east along the same corridor
        yield s


@pytest.fixture(scope="module")
def ui(chromium, studio: Studio) -> Iterator[StudioPage]:  # type: ignore[no-untyped-def]
    with open_page(chromium, studio) as page:
        page.page.set_viewport_size(SIZE)
        yield page


def _drive_until(ui: StudioPage, studio: Studio, metres: float) -> None:
    """Hold key i (the OS repeats a held key every few tens of ms) until the pass has ``metres``."""
    ui.page.mouse.click(700, 600)  # the 3D view has focus (hotkeys are ignored while a text field has it)

    def far_enough() -> bool:
        ui.page.keyboard.press("i")
        return studio.loop.state.pass_distance >= metres

    wait_for(far_enough, 30, f"the pass to reach {metres} m", every=0.08)
    ui.page.keyboard.press("k")
    wait_for(lambda: abs(studio.loop.state.command.v) < 0.01, 5, "the robot to stop")


def _checklist(ui: StudioPage) -> dict[str, str]:
    steps = ui.page.locator("#tng-checklist [data-step]")
    return {str(s.get_attribute("data-step")): str(s.get_attribute("data-done")) for s in steps.all()}


def _edges(studio: Studio) -> list[tuple[str, str]]:
    def names(s: TeachingService) -> list[tuple[str, str]]:
        ids = {t.id: t.name for t in s.store.trajectories()}
        return [(ids[e.src], ids[e.dst]) for e in s.store.edges()]

    return studio.loop.call(names)


def test_a_newcomer_records_marks_undoes_redoes_and_trains_what_navigation_needs(ui: StudioPage, studio: Studio) -> None:
    teach = studio.panels["Teach"]
    checklist = ui.page.locator("#tng-checklist")
    checklist.wait_for()
    assert _checklist(ui) == {"record": "1", "second": "0", "mark": "0", "train": "0", "goal": "0"}
    assert checklist.get_attribute("data-next") == "second"

    # A second trajectory, driven with keys at the fastest speed.
    ui.fill("New trajectory name", "Newcomer")
    ui.click("Start pass")
    wait_for(lambda: studio.loop.state.recording == "Newcomer", 5, "recording to start")
    box = ui.page.get_by_text("Speed (m/s)", exact=True).locator("xpath=following::input[@inputmode='decimal'][1]")
    box.fill("1.0")
    box.press("Tab")
    wait_for(lambda: abs(float(teach.speed.value) - 1.0) < 1e-6, 10, "the speed to reach the server")  # type: ignore[attr-defined]
    _drive_until(ui, studio, 1.0)
    # While recording, the table counts the pass it records.
    live = ui.page.locator("#tng-counts tr[data-name='Newcomer']", has_text="1 recording")
    live.wait_for()
    wait_for(lambda: int(live.get_attribute("data-frames") or 0) > 10, 5, "live frame counts in the table")
    # Standing still records nothing: a second of control steps, no frame.
    step, still = studio.loop.state.step, studio.loop.state.pass_frames
    wait_for(lambda: studio.loop.state.step >= step + 10, 5, "a second of standing still")
    assert studio.loop.state.pass_frames == still

    # "Intersection toward" shows what was chosen, and nothing was: marking is refused, saying so.
    assert teach.target.value == CHOOSE and teach.target.options == (CHOOSE, "T5")  # type: ignore[attr-defined]
    ui.click("Mark intersection")
    assert "nothing is chosen" in ui.notification("choose the trajectory this place leads to")
    assert _edges(studio) == []
    ui.choose("Intersection toward", "T5")
    ui.click("Mark intersection")
    ui.notification("Intersection marked")
    assert _edges(studio) == [("Newcomer", "T5")]
    checklist.locator("[data-step='mark'][data-done='1']").wait_for()
    ui.screenshot("20-newcomer-marked")

    ui.click("Undo last mark")
    assert "with the edge Newcomer → T5 it created" in ui.notification("Mark removed")
    assert _edges(studio) == [] and studio.loop.call(lambda s: s.store.snapshots()) == []
    checklist.locator("[data-step='mark'][data-done='0']").wait_for()
    ui.click("Redo mark")
    ui.notification("Mark made again")
    assert _edges(studio) == [("Newcomer", "T5")]
    assert teach.target.value == "T5"  # type: ignore[attr-defined]  # still what the newcomer chose

    # On past the mark, far enough for its recogniser to learn what elsewhere looks like; then stop.
    at = studio.loop.call(lambda s: s.store.edge("Newcomer", "T5").at_m)
    _drive_until(ui, studio, at + 4.3)
    ui.click("Stop pass")
    ui.notification("Pass saved")
    (done,) = studio.loop.call(lambda s: s.store.passes("Newcomer"))
    ui.page.locator(f"#tng-counts tr[data-name='Newcomer'][data-frames='{done.frame_count}']", has_text="1").wait_for()
    moved = studio.loop.call(lambda s: [f.odom_distance for f in s.store.frames(done.id)])
    assert min(b - a for a, b in itertools.pairwise(moved)) > 0  # no frame of the robot standing still
    checklist.locator("[data-step='train'][data-done='0']").wait_for()
    assert _checklist(ui) == {"record": "1", "second": "1", "mark": "1", "train": "0", "goal": "0"}
    assert checklist.get_attribute("data-next") == "train"
    ui.button("Train now").wait_for()  # the checklist's own button for its next step
    checklist.scroll_into_view_if_needed()
    ui.screenshot("21-newcomer-checklist")

    # One button: the classifier, each trajectory's controller (regression), the recognisers.
    ui.tab("Train")
    ui.page.locator("#tng-plan", has_text="classifier, regression T5, regression Newcomer, recogniser").wait_for()
    last = max([j.id for j in studio.loop.call(lambda s: s.store.jobs())], default=0)
    ui.click("Train what navigation needs")
    ui.notification("queued, in this order")
    queued = [(j.kind, j.params.get("trajectory", "")) for j in studio.loop.call(lambda s: s.store.jobs()) if j.id > last]
    assert queued == [("classifier", ""), ("regression", "T5"), ("regression", "Newcomer"), ("recogniser", "")]
    ui.page.locator("#tng-jobs tr[data-job]").nth(3).wait_for()
    ui.page.locator("#tng-plan[data-jobs='0']", has_text="queued or running: classifier").wait_for()  # a second press queues nothing twice
    checklist.filter(has_text="4 job(s) queued or running").wait_for()
    checklist.scroll_into_view_if_needed()
    ui.screenshot("22-newcomer-training-queued")
    ui.page.set_viewport_size({"width": 1280, "height": 950})
    ui.screenshot("23-newcomer-training-queued-1280")

    ui.click("Cancel all jobs")
    ui.notification("cancelled")
    ids = range(last + 1, last + 5)
    wait_for(lambda: all(studio.runner.status(j).status == "cancelled" for j in ids), 20, "every job to be cancelled", every=0.2)
    ui.page.locator("#tng-jobs tr[data-status='cancelled']").nth(3).wait_for()
    checklist.filter(has_not_text="queued or running").wait_for()
    ui.page.set_viewport_size(SIZE)

    # Every panel follows the project, whoever changes it: a model published by another process (as a
    # training job publishes it) clears the Graph tab's warning without anything pressed here.
    ui.tab("Graph")
    warning = ui.page.locator("#tng-warnings", has_text="Newcomer has no trained controller")
    warning.wait_for()
    with ProjectStore.open(studio.store.root) as job:
        job.add_model("regression", "models/published-elsewhere.pt", job.trajectory("Newcomer").id, {})
    warning.wait_for(state="detached")
    ui.tab("Teach")
