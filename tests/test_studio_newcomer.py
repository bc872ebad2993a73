"""A newcomer in a real browser at the size they used (1400×950), from an empty project to the robot
at its goal, with only clicks and keys (the robot's pose read from the studio stands in for their
eyes, to know when to stop): two short trajectories that cross, *North* from the office's central
crossing and *Newcomer* east through it; their meeting marked while recording the second (a mark
refused with nothing chosen, made, undone whole, redone); one button (the checklist's) trains what
navigation needs, in the order checked (Cancel all is test_studio_graph_train's); once the models the trip needs
exist (the people head, queued last, still training), a goal on North is clicked while the robot
stands on Newcomer, and it arrives. On the way: the checklist ticks from the project, the
trajectories table counts the pass it records, standing still records nothing, the Graph tab's
warning clears when a training job (another process) publishes a model, the readout stays in view
when the goal is clicked, the notifications read in order, the status says the navigator drives.
Screenshots of each step: ``StudioPage.tour`` (the README's tour, ``docs/tour/newcomer/``)."""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Iterator
from typing import Any

import pytest
from studio_page import StudioPage, open_page, running_studio, wait_for

from tng_studio.studio import Studio
from tng_studio.studio.framing import project, world_corners
from tng_studio.studio.graph_diagram import MARKERS_APART_M
from tng_studio.studio.scene import CUTAWAY_WALL_M
from tng_studio.studio.teach_panel import CHOOSE
from tng_studio.teach import TeachingService

SIZE = {"width": 1400, "height": 950}
# The office's central corridors cross at (22, 17); start pose "crossing" stands there facing north.
NORTH_M = 10.0  # North's length: its goal's recogniser calibrates on frames more than 4 m from the goal
GOAL_AT_M = 6.0  # where on North the goal is marked
NEWCOMER_START = (17.5, 16.5)  # Newcomer starts here (the east-west corridor's eastbound lane), facing east...
CROSSING_M = 4.4  # ...and reaches the crossing this far along
PAST_MARK_M = 4.3  # on past the mark: far enough for its recogniser to learn what elsewhere looks like
ARRIVED_WITHIN_M = 1.5  # the robot stops this close to where the goal was marked


@pytest.fixture(scope="module")
def studio(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Studio]:
    """An empty project (the office world); the robot in the lobby, facing east."""
    with running_studio(tmp_path_factory.mktemp("studio-newcomer") / "newcomer") as s:
        yield s


@pytest.fixture(scope="module")
def ui(chromium, studio: Studio) -> Iterator[StudioPage]:  # type: ignore[no-untyped-def]
    with open_page(chromium, studio, viewport=SIZE) as page:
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


def _put_robot(ui: StudioPage, studio: Studio, start: str) -> None:
    """Teach → Robot: a start pose, then *Put the robot there*."""
    pose = next(s.pose for s in studio.world.starts if s.name == start)
    ui.choose("Start pose", start)
    ui.click("Put the robot there")
    wait_for(lambda: math.dist(studio.loop.state.pose.xy, pose.xy) < 0.05, 10, f"the robot to stand at {start}")


def _place_robot(ui: StudioPage, studio: Studio, xy: tuple[float, float]) -> None:
    """Teach → Robot: *Place robot by clicking the floor*, a click on the spot, and the box unticked."""
    ui.tick("Place robot by clicking the floor")
    ui.click_floor(*xy)
    wait_for(lambda: math.dist(studio.loop.state.pose.xy, xy) < 0.3, 10, f"the robot to stand at {xy}")
    ui.tick("Place robot by clicking the floor", checked=False)


def _checklist(ui: StudioPage) -> dict[str, str]:
    steps = ui.page.locator("#tng-checklist [data-step]")
    return {str(s.get_attribute("data-step")): str(s.get_attribute("data-done")) for s in steps.all()}


def _edges(studio: Studio) -> list[tuple[str, str]]:
    def names(s: TeachingService) -> list[tuple[str, str]]:
        ids = {t.id: t.name for t in s.store.trajectories()}
        return [(ids[e.src], ids[e.dst]) for e in s.store.edges()]

    return studio.loop.call(names)


# Every notification the page shows, in order, as the page changes (the texts at each change).
NOTIFICATIONS_JS = """() => {
  window.__tngNotes = [];
  const read = () => [...document.querySelectorAll('.mantine-Notification-root')].map(n => n.innerText.replace(/\\s+/g, ' '));
  new MutationObserver(() => {
    const now = read(), last = window.__tngNotes[window.__tngNotes.length - 1];
    if (!last || JSON.stringify(last) !== JSON.stringify(now)) window.__tngNotes.push(now);
  }).observe(document.body, {subtree: true, childList: true, characterData: true});
}"""


def test_a_newcomer_teaches_two_crossing_trajectories_trains_and_the_robot_reaches_a_goal(ui: StudioPage, studio: Studio) -> None:
    page, teach = ui.page, studio.panels["Teach"]
    started = time.monotonic()

    def lap(what: str) -> None:
        print(f"[{time.monotonic() - started:6.1f} s] {what}")

    checklist = page.locator("#tng-checklist")
    checklist.wait_for()
    assert _checklist(ui) == {"record": "0", "second": "0", "mark": "0", "train": "0", "goal": "0"}
    assert checklist.get_attribute("data-next") == "record"
    # The first view shows the whole building beside the controls and the camera window.
    camera = studio.server.get_clients()[ui.client_id].camera  # type: ignore[index]
    corners = project(
        world_corners(studio.world.size, CUTAWAY_WALL_M),
        camera.position,
        camera.look_at,
        camera.fov,
        (camera.image_width, camera.image_height),
    )
    canvas = _box(max(page.locator("canvas").all(), key=lambda c: _box(c)["width"]))
    on_page = [(canvas["x"] + x, canvas["y"] + y) for x, y in corners]
    controls = _box(
        page.get_by_role("tab", name="Teach", exact=True).locator("xpath=ancestor::div[contains(@class, 'mantine-Paper-root')][1]")
    )
    window = _box(page.get_by_text("Robot camera", exact=True).locator("xpath=ancestor::div[contains(@class, 'mantine-Paper-root')][1]"))
    assert all(0 <= x < controls["x"] and canvas["y"] <= y <= SIZE["height"] for x, y in on_page), (on_page, controls)
    assert not any(x < window["x"] + window["width"] and y > window["y"] for x, y in on_page), (on_page, window)
    ui.tour("newcomer-01-empty")

    # North, from the crossing, at the fastest speed; a goal marked on the way.
    page.get_by_text("Robot", exact=True).first.click()  # the Robot folder opens
    _put_robot(ui, studio, "crossing")
    ui.fill("New trajectory name", "North")
    ui.click("Start pass")
    wait_for(lambda: studio.loop.state.recording == "North", 5, "recording to start")
    box = page.get_by_text("Speed (m/s)", exact=True).locator("xpath=following::input[@inputmode='decimal'][1]")
    box.fill("1.0")
    box.press("Tab")
    wait_for(lambda: abs(float(teach.speed.value) - 1.0) < 1e-6, 10, "the speed to reach the server")  # type: ignore[attr-defined]
    _drive_until(ui, studio, GOAL_AT_M)
    ui.fill("Goal label", "north corridor")
    ui.click("Mark goal")
    ui.notification("Goal marked")
    _drive_until(ui, studio, NORTH_M)
    ui.click("Stop pass")
    ui.notification("Pass saved")
    checklist.locator("[data-step='record'][data-done='1']").wait_for()
    assert checklist.get_attribute("data-next") == "second"
    ui.tour("newcomer-02-first-trajectory")
    lap("North recorded")

    # Newcomer, east through the crossing: put the robot in the lobby (it faces east), then click the floor.
    _put_robot(ui, studio, "lobby")
    _place_robot(ui, studio, NEWCOMER_START)
    ui.fill("New trajectory name", "Newcomer")
    lap("placed")
    ui.click("Start pass")
    wait_for(lambda: studio.loop.state.recording == "Newcomer", 5, "recording to start")
    _drive_until(ui, studio, 1.0)
    # While recording, the table counts the pass it records.
    live = page.locator("#tng-counts tr[data-name='Newcomer']", has_text="1 recording")
    live.wait_for()
    wait_for(lambda: int(live.get_attribute("data-frames") or 0) > 5, 5, "live frame counts in the table")
    # Standing still records nothing: a second of control steps, no frame.
    step, still = studio.loop.state.step, studio.loop.state.pass_frames
    wait_for(lambda: studio.loop.state.step >= step + 10, 5, "a second of standing still")
    assert studio.loop.state.pass_frames == still
    lap("still checked")
    _drive_until(ui, studio, CROSSING_M)
    lap("at the crossing")

    # "Intersection toward" shows what was chosen, and nothing was: marking is refused, saying so.
    assert teach.target.value == CHOOSE and teach.target.options == (CHOOSE, "North")  # type: ignore[attr-defined]
    ui.click("Mark intersection")
    assert "nothing is chosen" in ui.notification("choose the trajectory this place leads to")
    lap("refused")
    assert _edges(studio) == []
    ui.choose("Intersection toward", "North")
    ui.choose("Turn onto it", "left (90°)")
    lap("chosen")
    ui.click("Mark intersection")
    ui.notification("Intersection marked")
    lap("mark notified")
    assert _edges(studio) == [("Newcomer", "North")]
    checklist.locator("[data-step='mark'][data-done='1']").wait_for()
    lap("checklist ticked")
    ui.tour("newcomer-03-marked")
    lap("marked")

    ui.click("Undo last mark")
    assert "with the edge Newcomer → North it created" in ui.notification("Mark removed")
    assert _edges(studio) == [] and studio.loop.call(lambda s: s.store.snapshots(kind="intersection")) == []
    checklist.locator("[data-step='mark'][data-done='0']").wait_for()
    ui.click("Redo mark")
    ui.notification("Mark made again")
    assert _edges(studio) == [("Newcomer", "North")]
    assert teach.target.value == "North"  # type: ignore[attr-defined]  # still what the newcomer chose

    at = studio.loop.call(lambda s: s.store.edge("Newcomer", "North").at_m)
    _drive_until(ui, studio, at + PAST_MARK_M)
    ui.click("Stop pass")
    ui.notification("Pass saved")
    (done,) = studio.loop.call(lambda s: s.store.passes("Newcomer"))
    page.locator(f"#tng-counts tr[data-name='Newcomer'][data-frames='{done.frame_count}']", has_text="1").wait_for()
    moved = studio.loop.call(lambda s: [f.odom_distance for f in s.store.frames(done.id)])
    assert min(b - a for a, b in itertools.pairwise(moved)) > 0  # no frame of the robot standing still
    checklist.locator("[data-step='train'][data-done='0']").wait_for()
    lap("Newcomer recorded")
    assert _checklist(ui) == {"record": "1", "second": "1", "mark": "1", "train": "0", "goal": "0"}
    assert checklist.get_attribute("data-next") == "train"
    # The two vertices' markers (and names) in 3D stand apart, though the trajectories meet.
    view = studio.panels["Graph"].view  # type: ignore[attr-defined]
    north, newcomer = (view.marker(v) for v in sorted(view.vertices, key=lambda v: v.name != "North"))
    assert math.dist(north, newcomer) >= min(MARKERS_APART_M, 5.0), (north, newcomer)

    # One button: the classifier, each trajectory's controller (regression), the recognisers, and
    # (the passes were recorded in the simulator) the people head.
    ui.tab("Graph")
    warning = page.locator("#tng-warnings", has_text="Newcomer has no trained controller")
    warning.wait_for()
    ui.tab("Train")
    page.locator("#tng-plan", has_text="classifier, regression North, regression Newcomer, recogniser, people").wait_for()
    last = max([j.id for j in studio.loop.call(lambda s: s.store.jobs())], default=0)
    ui.click("Train now")  # the checklist's own button for its next step: the Train tab's, from above the tabs
    ui.notification("queued, in this order")
    queued = [(j.kind, j.params.get("trajectory", "")) for j in studio.loop.call(lambda s: s.store.jobs()) if j.id > last]
    assert queued == [("classifier", ""), ("regression", "North"), ("regression", "Newcomer"), ("recogniser", ""), ("people", "")]
    page.locator("#tng-plan[data-jobs='0']", has_text="queued or running: classifier").wait_for()  # a second press queues nothing twice
    jobs = range(last + 1, last + 6)
    ui.tour("newcomer-04-training")
    lap("queued")
    # A goal can be driven to once the models its plan uses exist: the people head, queued last (the
    # robot drives on without it), goes on training while the newcomer sends the robot off.
    needed, people = jobs[:4], jobs[4]
    wait_for(lambda: all(studio.runner.status(j).status in ("done", "failed") for j in needed), 60, "the jobs navigation needs", every=0.5)
    failed = {j: studio.runner.status(j).error for j in needed if studio.runner.status(j).status != "done"}
    assert not failed, failed
    assert studio.runner.status(people).status in ("queued", "running", "done")
    checklist.locator("[data-step='train'][data-done='1']").wait_for()  # the checklist says a goal can be clicked
    assert checklist.get_attribute("data-next") == "goal"
    # Every panel follows the project, whoever changes it: the job processes' models clear the warning.
    ui.tab("Graph")
    warning.wait_for(state="detached")
    ui.tour("newcomer-05-trained")
    lap("trained")

    # Back to Newcomer's start (the robot still faces east), and a goal on North is clicked.
    ui.tab("Teach")
    _place_robot(ui, studio, NEWCOMER_START)
    ui.tab("Navigate")
    card = page.locator("#tng-gallery button.tng-goal[data-goal^='goal:']").first
    card.wait_for()
    assert " · marked at " in card.inner_text() and "along North" in card.inner_text()  # where it was marked: not the navigator's place
    page.locator("[data-trajectory='Newcomer'] button.tng-goal").first.scroll_into_view_if_needed()
    card.evaluate("el => el.scrollIntoView({block: 'start'})")  # the newcomer scrolled down to the pictures
    stop = ui.button("Stop navigating")
    tab = page.get_by_role("tab", name="Navigate", exact=True)
    offset = _box(stop)["y"] - _box(tab)["y"]  # the Stop button's place in the tab (scroll aside)
    stop_css = f"[id='{stop.get_attribute('id')}']"
    assert ui.shown(stop_css) == 0, "the Stop button is in view already: the click would not need to show it"
    goal = studio.loop.call(lambda s: s.store.snapshots(kind="goal"))[0].images[-1]
    page.evaluate(NOTIFICATIONS_JS)
    clicked = time.monotonic()
    card.click()
    wait_for(lambda: studio.loop.state.command.v > 0.05, 60, "the robot to move")
    lap(f"first motion {time.monotonic() - clicked:.1f} s after the click (models loaded, goal placed, localised)")
    wait_for(lambda: ui.status()["driver"] == "navigator", 10, "the status to say the navigator drives")
    page.locator("#tng-status", has_text="driving: the navigator (sent by client").wait_for()
    wait_for(lambda: "follow" in ui.nav("states").split(","), 30, "the navigator to localise and follow")
    # The readout (state, PA, the leg's progress) and the trip's buttons are in view, and stay put.
    for part in ("#tng-nav .head", "#tng-pa", "#tng-nav-goal", "#tng-nav .row"):
        wait_for(lambda part=part: ui.shown(part) > 0.99, 5, f"{part} of the readout in view")  # type: ignore[misc]
    assert ui.shown(stop_css) > 0.9 and abs(_box(stop)["y"] - _box(tab)["y"] - offset) < 1.5  # (at the edge, to a pixel)
    assert page.locator("#tng-nav-goal").get_attribute("data-vertex") == "North"
    # The Navigate tab's diagram draws its arrows with markers of its own: a marker is found by id
    # across the page, and one in the hidden Graph tab is not drawn.
    own = page.evaluate(
        """() => [...document.querySelectorAll('#tng-nav-graph path.edge')].map(p => {
            const id = (p.getAttribute('marker-end') || '').slice(5, -1);
            const m = document.getElementById(id);  // what url(#id) resolves to: the page's first
            return m !== null && m.closest('#tng-nav-graph') !== null;
        })"""
    )
    assert own and all(own), own
    ui.tour("newcomer-06-navigating")
    lap("following")
    wait_for(lambda: ui.nav("state") in ("arrived", "stopped"), 90, "the robot to arrive", every=0.25)
    assert ui.nav("state") == "arrived", page.locator("#tng-nav").inner_text()
    assert abs(_box(stop)["y"] - _box(tab)["y"] - offset) < 1.5, "the Stop button moved when the trip ended"
    assert goal.gt_x is not None and goal.gt_y is not None
    error = math.dist(studio.loop.state.pose.xy, (goal.gt_x, goal.gt_y))
    print(f"arrived {error:.2f} m from where the goal was marked; PA {ui.nav('pa')} over {ui.nav('total')} s; states {ui.nav('states')}")
    assert error < ARRIVED_WITHIN_M
    # The checklist's last step ticks by the arrival, and it says the session is done.
    wait_for(lambda: _checklist(ui)["goal"] == "1", 10, "the checklist to tick Click a goal")
    assert all(v == "1" for v in _checklist(ui).values()), _checklist(ui)
    page.locator("#tng-checklist", has_text="Done. the robot reached").wait_for()
    ui.tour("newcomer-07-arrived")
    lap("arrived")
    # The notifications read in order: once "Navigating" shows, nothing says the trip is still being prepared.
    seen = page.evaluate("window.__tngNotes")
    first = next(k for k, texts in enumerate(seen) if any(t.startswith("Navigating") for t in texts))
    assert not any("Placing the goal" in t or "Loading the navigation models" in t for texts in seen[first:] for t in texts), seen
    assert any(t.startswith("Arrived") for texts in seen for t in texts), seen


# ---- the layout (the newcomer's project after the test above: North and Newcomer, the edge Newcomer -> North)

SMALL = {"width": 1280, "height": 800}


def _box(locator: Any) -> dict[str, float]:
    box = locator.bounding_box()
    assert box is not None, f"{locator} is not shown"
    return dict(box)


def _in_view(box: dict[str, float], size: dict[str, int]) -> bool:
    """The box lies within the viewport (to a pixel)."""
    return (
        box["x"] >= -1
        and box["y"] >= -1
        and box["x"] + box["width"] <= size["width"] + 1
        and box["y"] + box["height"] <= size["height"] + 1
    )


def _meets_view(box: dict[str, float], size: dict[str, int]) -> float:
    """The share of the box's area inside the viewport."""
    w = min(box["x"] + box["width"], size["width"]) - max(box["x"], 0)
    h = min(box["y"] + box["height"], size["height"]) - max(box["y"], 0)
    return max(w, 0) * max(h, 0) / (box["width"] * box["height"])


def _inside(inner: dict[str, float], outer: dict[str, float]) -> bool:
    return (
        inner["x"] >= outer["x"] - 0.5
        and inner["y"] >= outer["y"] - 0.5
        and inner["x"] + inner["width"] <= outer["x"] + outer["width"] + 0.5
        and inner["y"] + inner["height"] <= outer["y"] + outer["height"] + 0.5
    )


def test_tabs_share_one_row_and_the_camera_stays_in_view_while_teaching_and_navigating(ui: StudioPage, studio: Studio) -> None:
    page = ui.page
    try:
        for size in (SMALL, SIZE):
            page.set_viewport_size(size)
            tabs = [_box(page.get_by_role("tab", name=name, exact=True)) for name in ("Teach", "Graph", "Train", "Navigate", "Evaluate")]
            assert max(t["y"] for t in tabs) - min(t["y"] for t in tabs) < 2, f"the tabs wrap at {size}: {tabs}"
            assert all(_in_view(t, size) for t in tabs), tabs
        page.set_viewport_size(SMALL)
        ui.tab("Teach")
        camera = ui.camera()
        # The Record controls a teacher uses, each scrolled to as a person would: the camera stays whole in view.
        for name in ("Start pass", "Mark intersection", "Undo last mark", "Forward i"):
            button = ui.button(name)
            button.scroll_into_view_if_needed()
            wait_for(lambda button=button: _in_view(_box(button), SMALL), 10, f"{name!r} to be in view")  # type: ignore[misc]
            assert _meets_view(_box(camera), SMALL) > 0.99, (name, _box(camera))
        assert camera.evaluate("img => img.naturalWidth") >= 320  # the live image, not a placeholder
        ui.tab("Navigate")
        strip = page.locator("[data-trajectory='Newcomer'] button.tng-goal").first
        strip.scroll_into_view_if_needed()
        assert _in_view(_box(strip), SMALL) and _meets_view(_box(camera), SMALL) > 0.99
        # Goal captions wrap inside their cards (and say all of it in a tooltip): none is cut.
        cut = page.locator("button.tng-goal span").evaluate_all(
            "spans => spans.filter(s => s.scrollWidth > s.clientWidth + 1 || s.scrollHeight > s.clientHeight + 1).map(s => s.textContent)"
        )
        assert cut == [], f"goal captions cut: {cut}"
        assert "Newcomer" in (strip.get_attribute("title") or "")
        ui.screenshot("24-layout-navigate-1280")
    finally:
        page.set_viewport_size(SIZE)
        ui.tab("Teach")


def test_the_graph_map_shows_the_graph_large_and_edits_its_edges(ui: StudioPage, studio: Studio) -> None:
    page = ui.page
    graph = studio.panels["Graph"]
    page.set_viewport_size(SMALL)
    ui.tab("Graph")
    try:
        # In the sidebar's diagram too, a long name is whole.
        small = page.locator("#tng-graph-svg")
        name = small.locator("g.vertex[data-name='Newcomer'] text.name")
        assert name.text_content() == "Newcomer" and _inside(_box(name), _box(small))
        ui.click("Open the graph map")
        svg = page.locator("#tng-graph-map-svg")
        svg.wait_for()
        label = svg.locator("g.vertex[data-name='Newcomer'] text.name")
        assert label.text_content() == "Newcomer"
        big, box = _box(svg), _box(label)
        assert _inside(box, big) and _in_view(big, SMALL), (box, big)
        assert big["width"] >= 2 * _box(small)["width"], "the map is not larger than the sidebar's diagram"
        # ... and inside the diagram's own coordinates, where an SVG cuts what it draws (as "ewcom" was cut).
        inside = label.evaluate(
            "t => { const b = t.getBBox(), v = t.ownerSVGElement.viewBox.baseVal;"
            " return b.x >= v.x && b.y >= v.y && b.x + b.width <= v.x + v.width && b.y + b.height <= v.y + v.height; }"
        )
        assert inside, "the name runs out of the diagram"

        # Click North, then Newcomer, and add the edge: North -> Newcomer runs beside Newcomer -> North, not on it.
        svg.locator("g.vertex[data-name='North'] circle").last.click()  # (a ring before it marks the navigated-on vertex)
        wait_for(lambda: graph.map.src.value == "North", 10, "a click on North to fill 'New edge from'")  # type: ignore[attr-defined]
        svg.locator("g.vertex[data-name='Newcomer'] circle").last.click()
        wait_for(lambda: graph.map.dst.value == "Newcomer", 10, "a click on Newcomer to fill 'New edge to'")  # type: ignore[attr-defined]
        ui.click("Add this edge")
        ui.notification("Edge added")
        assert sorted(_edges(studio)) == [("Newcomer", "North"), ("North", "Newcomer")]
        there = svg.locator("path.edge[data-src='Newcomer'][data-dst='North']")
        back = svg.locator("path.edge[data-src='North'][data-dst='Newcomer']")
        back.wait_for(state="attached")  # drawn (an arrow at one height has a box of no height: "hidden")
        (a0, a1), (b0, b1) = _ends(there.get_attribute("d")), _ends(back.get_attribute("d"))
        ux, uy = (a1[0] - a0[0], a1[1] - a0[1])
        norm = (ux * ux + uy * uy) ** 0.5
        apart = abs((b0[0] - a0[0]) * uy - (b0[1] - a0[1]) * ux) / norm  # the lanes' distance across
        assert apart >= 8, f"the two directions' arrows are {apart:.1f} units apart: they run on top of each other"
        assert (ux * (b1[0] - b0[0]) + uy * (b1[1] - b0[1])) < 0, "the two lanes do not point opposite ways"

        # Click an arrow to select it (the new edge is selected: first the other), and remove it from the map.
        svg.locator("path.edge-hit[data-src='Newcomer'][data-dst='North']").click()
        wait_for(lambda: graph.map.edge.value == "Newcomer → North", 10, "a click on the arrow to select it")  # type: ignore[attr-defined]
        svg.locator("path.edge-hit[data-src='North'][data-dst='Newcomer']").click()
        wait_for(lambda: graph.map.edge.value == "North → Newcomer", 10, "a click on the arrow to select it")  # type: ignore[attr-defined]
        svg.locator("path.edge.selected[data-src='North'][data-dst='Newcomer']").wait_for(state="attached")
        ui.click("Remove this edge…")
        ui.click("Remove North → Newcomer")
        ui.notification("Edge removed")
        assert _edges(studio) == [("Newcomer", "North")]
        back.wait_for(state="detached")
        ui.screenshot("25-layout-graph-map-1280")
    finally:
        graph.map.close()  # type: ignore[attr-defined]
        page.set_viewport_size(SIZE)
        ui.tab("Teach")
    page.locator("#tng-graph-map-svg").wait_for(state="hidden")


def _ends(d: str | None) -> tuple[tuple[float, float], tuple[float, float]]:
    """The two ends of a straight SVG path ``M x,y L x,y``."""
    assert d is not None and d.startswith("M") and " L" in d, d
    start, end = d[1:].split(" L")
    a, b = (tuple(float(c) for c in p.split(",")) for p in (start, end))
    return (a[0], a[1]), (b[0], b[1])
