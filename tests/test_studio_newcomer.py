"""A newcomer in the Teach and Train tabs, in a real browser at the size they used (1400×950), with
only clicks and keys: the checklist says what comes next and ticks it from the project; nothing is
marked toward a trajectory nobody chose; the trajectories table counts the pass while it records;
a mark is undone whole (its edge goes with it) and redone; one button queues what navigation needs
in the order that makes goals reachable soonest; Cancel all stops it all."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from typing import Any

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


# ---- the layout (the newcomer's project after the test above: T5 and Newcomer, the edge Newcomer -> T5) --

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
        small = page.locator("#tng-graph-svg:visible")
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

        # Click T5, then Newcomer, and add the edge: T5 -> Newcomer runs beside Newcomer -> T5, not on it.
        svg.locator("g.vertex[data-name='T5'] circle").click()
        wait_for(lambda: graph.map.src.value == "T5", 10, "a click on T5 to fill 'New edge from'")  # type: ignore[attr-defined]
        svg.locator("g.vertex[data-name='Newcomer'] circle").click()
        wait_for(lambda: graph.map.dst.value == "Newcomer", 10, "a click on Newcomer to fill 'New edge to'")  # type: ignore[attr-defined]
        ui.click("Add this edge")
        ui.notification("Edge added")
        assert sorted(_edges(studio)) == [("Newcomer", "T5"), ("T5", "Newcomer")]
        there = svg.locator("path.edge[data-src='Newcomer'][data-dst='T5']")
        back = svg.locator("path.edge[data-src='T5'][data-dst='Newcomer']")
        back.wait_for()
        (a0, a1), (b0, b1) = _ends(there.get_attribute("d")), _ends(back.get_attribute("d"))
        ux, uy = (a1[0] - a0[0], a1[1] - a0[1])
        norm = (ux * ux + uy * uy) ** 0.5
        apart = abs((b0[0] - a0[0]) * uy - (b0[1] - a0[1]) * ux) / norm  # the lanes' distance across
        assert apart >= 8, f"the two directions' arrows are {apart:.1f} units apart: they run on top of each other"
        assert (ux * (b1[0] - b0[0]) + uy * (b1[1] - b0[1])) < 0, "the two lanes do not point opposite ways"

        # Click an arrow to select it (the new edge is selected: first the other), and remove it from the map.
        svg.locator("path.edge-hit[data-src='Newcomer'][data-dst='T5']").click()
        wait_for(lambda: graph.map.edge.value == "Newcomer → T5", 10, "a click on the arrow to select it")  # type: ignore[attr-defined]
        svg.locator("path.edge-hit[data-src='T5'][data-dst='Newcomer']").click()
        wait_for(lambda: graph.map.edge.value == "T5 → Newcomer", 10, "a click on the arrow to select it")  # type: ignore[attr-defined]
        svg.locator("path.edge.selected[data-src='T5'][data-dst='Newcomer']").wait_for()
        ui.click("Remove this edge…")
        ui.click("Remove T5 → Newcomer")
        ui.notification("Edge removed")
        assert _edges(studio) == [("Newcomer", "T5")]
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
