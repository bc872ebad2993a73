"""The Teach, Graph and Train tabs' housekeeping in a real browser, through the page: mark a goal and
undo it, discard a pass (confirmed), rename a trajectory, delete one (cancelled, then confirmed), put
the robot at a start pose, rename a vertex, export and import the graph, and cancel a training job."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from studio_page import StudioPage, open_page, running_studio, wait_for

from tng_studio.studio import Studio


@pytest.fixture(scope="module")
def studio(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Studio]:
    with running_studio(tmp_path_factory.mktemp("studio-manage") / "manage") as s:
        yield s


@pytest.fixture()
def ui(chromium, studio: Studio) -> Iterator[StudioPage]:  # type: ignore[no-untyped-def]
    """A fresh page for each test (the studio, and what the tests recorded in it, stay)."""
    with open_page(chromium, studio) as page:
        yield page


def _record(ui: StudioPage, studio: Studio, name: str | None, seconds: float = 1.2) -> None:
    """One short pass: of a new trajectory ``name``, or (None) of the one chosen under 'Trajectory'."""
    if name is not None:
        ui.choose("Trajectory", "(new trajectory)")
        ui.fill("New trajectory name", name)
    ui.click("Start pass")
    wait_for(lambda: studio.loop.state.recording is not None, 5, "recording to start")
    ui.hold("Forward i", seconds)
    wait_for(lambda: studio.loop.state.pass_frames >= 8, 5, "frames to be recorded")


def _passes(studio: Studio, name: str) -> list:  # type: ignore[type-arg]
    return studio.loop.call(lambda s: s.store.passes(name))


def _modal_button(ui: StudioPage, name: str):  # type: ignore[no-untyped-def]
    return ui.page.get_by_role("dialog").get_by_role("button", name=name, exact=True)


def test_a_goal_mark_is_undone_and_a_discarded_pass_is_gone(ui: StudioPage, studio: Studio) -> None:
    _record(ui, studio, "Alpha")
    ui.fill("Goal label", "coffee machine")
    ui.click("Mark goal")
    ui.notification("Goal marked")
    goals = studio.loop.call(lambda s: s.store.snapshots(kind="goal"))
    assert len(goals) == 1 and goals[0].label == "coffee machine"
    ui.click("Undo last mark")
    ui.notification("Mark removed")
    assert studio.loop.call(lambda s: s.store.snapshots(kind="goal")) == []
    ui.click("Mark goal")
    ui.notification("Goal marked")
    ui.click("Stop pass")
    wait_for(lambda: studio.loop.state.recording is None, 5, "the pass to stop")

    ui.choose("Trajectory", "Alpha")  # the dropdown stays at "(new trajectory)" until the operator chooses
    _record(ui, studio, None)  # a second pass of Alpha, then thrown away
    assert len(_passes(studio, "Alpha")) == 2
    ui.click("Discard pass…")
    _modal_button(ui, "Discard").click()
    ui.notification("Pass discarded")
    wait_for(lambda: studio.loop.state.recording is None, 5, "recording to end with the discard")
    kept = _passes(studio, "Alpha")
    assert len(kept) == 1 and kept[0].status == "complete"
    assert len(studio.loop.call(lambda s: s.store.snapshots(kind="goal"))) == 1  # the first pass's goal stays


def test_a_trajectory_is_renamed_and_deleted_only_when_confirmed(ui: StudioPage, studio: Studio) -> None:
    ui.page.get_by_text("Trajectories", exact=True).click()  # the folder is closed by default
    ui.choose("Trajectory to edit", "Alpha")
    ui.fill("Rename to", "Lobby")
    ui.click("Rename")
    ui.page.locator("#tng-counts", has_text="Lobby").wait_for()
    names = [t.name for t in studio.loop.call(lambda s: s.store.trajectories())]
    assert names == ["Lobby"]

    ui.choose("Trajectory to edit", "Lobby")
    ui.click("Delete…")
    dialog = ui.page.get_by_role("dialog")
    dialog.get_by_text("This cannot be undone").wait_for()
    _modal_button(ui, "Cancel").click()
    dialog.wait_for(state="hidden")
    assert [t.name for t in studio.loop.call(lambda s: s.store.trajectories())] == ["Lobby"]

    ui.click("Delete…")
    _modal_button(ui, "Delete Lobby").click()
    ui.notification("Trajectory deleted")
    assert studio.loop.call(lambda s: s.store.trajectories()) == []


def test_the_robot_is_put_at_a_start_pose(ui: StudioPage, studio: Studio) -> None:
    ui.hold("Left j", 0.6)
    ui.page.get_by_text("Robot", exact=True).click()  # the folder is closed by default
    start = studio.world.starts[0].pose
    ui.choose("Start pose", studio.world.starts[0].name)
    ui.click("Put the robot there")
    wait_for(lambda: math.dist(studio.loop.state.pose.xy, start.xy) < 0.05, 5, "the robot to be at the start pose")
    assert abs(math.remainder(studio.loop.state.pose.theta - start.theta, 2 * math.pi)) < 0.05


def test_a_vertex_is_renamed_and_the_graph_exported_and_imported(ui: StudioPage, studio: Studio, tmp_path: Path) -> None:
    _record(ui, studio, "North")
    ui.click("Stop pass")
    wait_for(lambda: studio.loop.state.recording is None, 5, "the pass to stop")
    ui.tab("Graph")
    ui.choose("Vertex", "North")
    ui.fill("Rename vertex to", "Atrium")
    ui.click("Rename vertex")
    ui.page.locator("#tng-graph-svg g.vertex", has_text="Atrium").wait_for()

    ui.page.get_by_text("Import / export", exact=True).click()
    with ui.page.expect_download() as download:
        ui.click("Export graph JSON")
    exported = tmp_path / "graph.json"
    download.value.save_as(exported)
    data = json.loads(exported.read_text())
    assert [n.get("name", n.get("id")) for n in data["nodes"]] == ["Atrium"], data["nodes"]

    data["nodes"][0]["display"] = [0.3, 0.4]  # the marker moved outside the studio (0..1 across the map), imported back
    exported.write_text(json.dumps(data))
    with ui.page.expect_file_chooser() as chooser:
        ui.click("Import graph JSON")
    chooser.value.set_files(str(exported))
    ui.notification("Graph imported")
    wait_for(lambda: studio.loop.call(lambda s: s.store.trajectory("Atrium")).display == (0.3, 0.4), 10, "the imported marker position")
    ui.tab("Teach")


def test_a_training_job_is_cancelled_from_the_page(ui: StudioPage, studio: Studio) -> None:
    ui.tab("Train")
    ui.choose("Model kind", "regression")
    ui.choose("Trajectory to train", "Atrium")
    ui.click("Train this model")
    ui.notification("queued")
    job_id = max(j.id for j in studio.loop.call(lambda s: s.store.jobs()))
    ui.click("Cancel job")  # the job just queued is the one shown
    ui.notification("Cancel job")
    wait_for(lambda: studio.runner.status(job_id).status == "cancelled", 10, "the job to be cancelled")
    ui.page.get_by_text("cancelled").first.wait_for()
    ui.tab("Teach")


def test_the_robot_is_put_down_by_a_click_on_the_map(ui: StudioPage, studio: Studio) -> None:
    spot = (studio.world.starts[0].pose.x + 1.0, studio.world.starts[0].pose.y)  # open floor next to a start pose
    ui.page.get_by_text("Robot", exact=True).click()  # the folder is closed by default
    before = studio.loop.state.pose.xy
    ui.click_floor(*spot)  # without the checkbox, a click on the 3D view only moves the view
    time.sleep(1.0)
    assert math.dist(studio.loop.state.pose.xy, before) < 0.05
    ui.page.get_by_text("Place robot by clicking the floor", exact=True).click()
    ui.click_floor(*spot)
    wait_for(lambda: math.dist(studio.loop.state.pose.xy, spot) < 0.3, 10, "the robot to stand where the map was clicked")
    ui.click_floor(studio.world.size[0] + 5.0, spot[1])  # off the map: refused, saying where
    assert "outside the world" in ui.notification("Place robot")
    assert math.dist(studio.loop.state.pose.xy, spot) < 0.3
    ui.page.get_by_text("Place robot by clicking the floor", exact=True).click()


def test_a_vertex_marker_is_moved_by_a_click_on_the_map_and_the_diagram_follows(ui: StudioPage, studio: Studio) -> None:
    _record(ui, studio, "Plaza")
    ui.click("Stop pass")
    wait_for(lambda: studio.loop.state.recording is None, 5, "the pass to stop")
    ui.page.get_by_text("Robot", exact=True).click()
    ui.tick("Place robot by clicking the floor")
    wait_for(lambda: studio.floor.active == "Place robot", 5, "robot placement to be on")
    ui.tab("Graph")
    ui.choose("Vertex", "Plaza")
    ui.tick("Move its marker: click the map")
    wait_for(lambda: studio.floor.active == "Move marker", 5, "marker moving to be on")
    assert studio.panels["Teach"].place.value is False  # type: ignore[attr-defined]  # one floor-click mode at a time

    w, h = studio.world.size
    spot = (0.25 * w, 0.75 * h)
    robot = studio.loop.state.pose.xy
    ui.click_floor(*spot)
    ui.notification("Marker moved")
    display = studio.loop.call(lambda s: s.store.trajectory("Plaza")).display
    assert display is not None and math.dist((display[0] * w, display[1] * h), spot) < 0.3, display
    assert math.dist(studio.loop.state.pose.xy, robot) < 0.05  # the robot stayed put
    # The diagram is laid out like the map (north up): Plaza's circle moved to the same spot.
    circle = ui.page.locator('#tng-graph-svg g.vertex[data-name="Plaza"] circle').last
    wait_for(lambda: abs(float(circle.get_attribute("cx") or 0) - (40 + 0.25 * 360)) < 3, 10, "the diagram's circle to move")
    assert abs(float(circle.get_attribute("cy") or 0) - (30 + 0.25 * 260)) < 3
    ui.screenshot("11-graph-marker-moved")

    ui.click_floor(-4.0, spot[1])  # off the map: refused, nothing changes
    assert "outside the map" in ui.notification("Move marker")
    assert studio.loop.call(lambda s: s.store.trajectory("Plaza")).display == display
    ui.tick("Move its marker: click the map", checked=False)
    wait_for(lambda: studio.floor.active is None, 5, "floor clicks to be off")
    ui.tab("Teach")
