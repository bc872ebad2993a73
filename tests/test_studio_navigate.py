"""The Navigate and Evaluate tabs in a real browser (headless Debian Chromium through Playwright)
against a studio on the taught loops project (L1 and L2 taught, regression controllers and the
classifier trained, no edges). One page load serves every check, in order, as one operator's
session would: pick a frame of L1 about 27 m along, click it, watch the navigator localise, follow
(with a take-over by a drive key and a hand-back) and arrive; a refused upload and a refused goal;
the Evaluate tab refusing an experiment that does not fit the project and showing a report."""

from __future__ import annotations

import math
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from studio_page import ARTIFACTS, StudioPage, open_page, running_studio, wait_for

from sim.geometry import Polyline
from sim.robot import STOP, Command
from sim.world import Pose2D
from tng_studio.errors import UsageError
from tng_studio.studio import Studio
from tng_studio.studio.goal_cards import MAX_UPLOAD_BYTES, read_upload
from tng_studio.studio.navigate_readout import STATE_COLORS
from tng_studio.studio.scene import hex_rgb

GOAL_M = (25.0, 30.0)  # the goal frame: this far along L1's first pass
START_BEFORE_M = 12.0  # the robot starts this far before it (the sim runs in real time: ~20 s of driving)


@pytest.fixture(scope="module")
def studio(taught_loops: tuple[Path, str]) -> Iterator[Studio]:
    projects, name = taught_loops  # the session-wide project: navigating reads it only
    with running_studio(Path(str(projects)) / name) as s:
        yield s


@pytest.fixture(scope="module")
def ui(chromium, studio: Studio) -> Iterator[StudioPage]:  # type: ignore[no-untyped-def]
    with open_page(chromium, studio, "Navigate") as page:
        yield page


@pytest.fixture(autouse=True)
def no_trip_left_running(studio: Studio) -> Iterator[None]:
    """Each test starts with the robot not navigating: a test that failed mid-trip must not make
    the next one fail for a trip it did not start."""
    yield
    panel = studio.panels["Navigate"]
    if studio.loop.autopilot is not None:
        panel._end("stopped after the test", quiet=True)  # type: ignore[attr-defined]
        wait_for(lambda: studio.loop.autopilot is None, 10, "the trip to end")


def test_click_a_frame_of_l1_and_the_robot_gets_there_with_a_take_over(ui: StudioPage, studio: Studio) -> None:
    page = ui.page
    strip = page.locator("[data-trajectory='L1'] button.tng-goal")
    strip.nth(2).wait_for()
    # The slider picks the place: two steps of 0.5 m to the right move the strip's centre by 1 m.
    before = float(strip.nth(2).inner_text().split()[1])
    page.get_by_role("slider").first.focus()
    page.keyboard.press("ArrowRight")
    page.keyboard.press("ArrowRight")
    wait_for(lambda: abs(float(strip.nth(2).inner_text().split()[1]) - (before + 1.0)) < 0.3, 10, "the strip to follow the slider")
    cards = [(float(strip.nth(k).inner_text().split()[1]), k) for k in range(strip.count())]
    at, k = min((c for c in cards if GOAL_M[0] <= c[0] <= GOAL_M[1]), key=lambda c: abs(c[0] - 27.5))
    frame_id = int((strip.nth(k).get_attribute("data-goal") or "frame:0").split(":")[1])
    goal = studio.loop.call(lambda s: s.store.frame(frame_id))
    # Start a few metres before the goal (setup, not the story: the Teach tab can put the robot on a route's start only).
    r = studio.world.route("L1")
    start = Polyline.of(r.waypoints, r.closed).pose_at(max(at - START_BEFORE_M, 0.0))
    studio.loop.call(lambda s: setattr(s, "last_observation", s.sim.teleport(start)))

    # The trip's buttons keep their place in the tab whatever the readout under them shows.
    stop, tab = ui.button("Stop navigating"), page.get_by_role("tab", name="Navigate", exact=True)
    stop_css = f"[id='{stop.get_attribute('id')}']"

    def stop_place() -> float:
        return float(stop.bounding_box()["y"] - tab.bounding_box()["y"])  # type: ignore[index]

    idle_place = stop_place()
    t0 = time.monotonic()
    strip.nth(k).click()
    wait_for(lambda: studio.loop.state.command.v > 0.05, 120, "the robot to move")
    print(f"[{time.monotonic() - t0:.1f} s] first motion after the click (models loaded, goal placed, localised)")
    # Take over at once, on the robot's first motion (the navigator drives only once it has
    # localised): on a busy machine the page can show a state many seconds late, and the trip must
    # not end first. What the page shows is checked while the robot waits for the operator.
    assert studio.loop.state.autopilot == "driving"
    # The streamed camera image carries the navigator's view: a banner in its driving state's colour
    # and the regression controller's commanded turn as an arrow.
    streamed = np.asarray(studio.panels["live"].camera.image)  # type: ignore[attr-defined]
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(ARTIFACTS / "08-navigate-camera-following.png"), streamed[:, :, ::-1])
    driving = [hex_rgb(STATE_COLORS[s]) for s in ("localise", "follow", "turn", "approach")]
    assert min(np.abs(streamed[4, 4].astype(int) - c).max() for c in driving) < 40, streamed[4, 4]

    # A drive key takes over: that time is human time, and PA drops below 100.
    page.mouse.click(300, 450)  # focus the 3D view (hotkeys are ignored while a field has focus)
    for _ in range(4):
        page.keyboard.press("i")
        time.sleep(0.08)
    print(f"[{time.monotonic() - t0:.1f} s] keys pressed")
    wait_for(lambda: ui.nav("taken") == "1", 30, "the take-over to show")
    assert studio.loop.state.autopilot == "taken over"
    wait_for(lambda: ui.status()["driver"] == f"client {ui.client_id}", 30, "the status to say who took over")
    wait_for(lambda: "follow" in ui.nav("states").split(","), 30, "the readout's timeline to show following")
    states = ui.nav("states").split(",")
    assert states[0] == "localise" and states.index("follow") > 0, states  # state text: localising, then following
    # The click brought the readout (state, PA, the leg's progress) and the trip's buttons into view.
    for part in ("#tng-nav .head", "#tng-pa", "#tng-nav .row", stop_css):
        wait_for(lambda part=part: ui.shown(part) > 0.99, 5, f"{part} in view after the click")  # type: ignore[misc]
    assert abs(stop_place() - idle_place) < 1.5, "the Stop button moved when the trip started"
    page.locator("#tng-status", has_text=f"driving: client {ui.client_id} (took over from the navigator)").wait_for()
    page.locator("#tng-nav", has_text="taken over").wait_for()
    h1 = float(ui.nav("human"))
    wait_for(lambda: float(ui.nav("human")) >= h1 + 0.8, 15, "τ_h to grow while taken over")
    assert float(ui.nav("pa")) < 100.0
    # While taken over the robot waits for the operator: the readout, the active vertex in both
    # diagrams, g's probabilities and the camera (with the take-over banner) can be looked at.
    page.locator("#tng-pa", has_text="PA").wait_for()
    page.locator("#tng-nav-graph g.vertex.active[data-name='L1']").wait_for()
    ui.tab("Graph")  # the Graph tab's diagram too (a tab's controls are drawn while it is shown)
    page.locator("#tng-graph-svg g.vertex.active[data-name='L1']").wait_for()
    ui.tab("Navigate")
    ui.button("Hand back to the navigator").wait_for()
    assert page.locator(".tng-prob[data-name='L1']").count() == 1
    ui.camera().scroll_into_view_if_needed()
    assert ui.camera_pixels().std() > 12, "the camera image is blank"
    ui.screenshot("09-navigate-taken-over")
    print(f"[{time.monotonic() - t0:.1f} s] taken over")
    ui.click("Hand back to the navigator")
    wait_for(lambda: ui.nav("taken") == "0", 10, "the hand-back")
    human = float(ui.nav("human"))

    print(f"[{time.monotonic() - t0:.1f} s] handed back")
    assert float(ui.nav("human")) == pytest.approx(human, abs=0.15), "τ_h kept growing after the hand-back"
    assert studio.loop.state.autopilot in ("driving", "")  # the navigator drives again (or has arrived already)

    wait_for(lambda: ui.nav("state") in ("arrived", "stopped"), 150, "arrival", every=0.25)
    took = time.monotonic() - t0
    assert ui.nav("state") == "arrived", page.locator("#tng-nav").inner_text()
    # The readout keeps the goal recogniser's match that stopped the robot (a starved page may skip
    # every update on the way; this one stays).
    row = page.locator("#tng-recogniser", has_text="fired")
    row.wait_for()
    matched, need = (int(row.get_attribute(f"data-{a}") or 0) for a in ("inliers", "need"))
    assert matched >= need > 0, f"the readout's match: {matched} / {need}"
    assert "arrived" in ui.nav("states").split(",")
    assert abs(stop_place() - idle_place) < 1.5, "the Stop button moved when the trip ended"
    page.locator("#tng-nav-say", has_text="arrived").wait_for()  # the state in words
    pose = studio.loop.state.pose
    assert goal.gt_x is not None and goal.gt_y is not None
    error = math.dist(pose.xy, (goal.gt_x, goal.gt_y))
    pa, total = float(ui.nav("pa")), float(ui.nav("total"))
    assert 0.0 < pa < 100.0 and total > 0
    ui.camera().scroll_into_view_if_needed()
    ui.screenshot("10-navigate-arrived")
    step = page.locator("#tng-nav-step").get_attribute("data-ms")
    print(
        f"navigation: {took:.1f} s in the browser; stopped {error:.2f} m from the goal frame; PA {pa:.1f} over {total:.1f} s; "
        f"navigator step {step} ms"
    )
    assert error < 1.5, f"stopped {error:.2f} m from where the goal frame was taken"
    assert studio.loop.autopilot is None and studio.loop.state.autopilot == ""


def test_an_uploaded_goal_image_sends_the_robot_and_stop_navigating_stops_it(ui: StudioPage, studio: Studio) -> None:
    # The operator's own picture of a place on L1 (here: a recorded frame's JPEG file, about 35 m along).
    frames = studio.loop.call(lambda s: s.store.frames(s.store.passes("L1")[0].id))
    goal = min(frames, key=lambda f: abs(f.odom_distance - 35.0))
    picture = (studio.store.root / goal.image).read_bytes()
    # The robot starts 10 m past the goal, so the trip goes round the loop (about 44 m, a minute and
    # a half of driving): a starved page can show a state a minute late, and the trip must still be on
    # when the click lands.
    r = studio.world.route("L1")
    start = Polyline.of(r.waypoints, r.closed).pose_at(45.0)
    studio.loop.call(lambda s: setattr(s, "last_observation", s.sim.teleport(start)))
    upload = studio.panels["Navigate"].upload  # type: ignore[attr-defined]
    field = ui.page.locator(f"#file_upload_{upload._impl.uuid}")
    field.set_input_files(files=[{"name": "kitchen-door.jpg", "mimeType": "image/jpeg", "buffer": picture}])
    ui.notification("sending the robot there")
    wait_for(lambda: ui.nav("state") == "follow", 90, "the navigator to follow")
    wait_for(lambda: studio.loop.state.command.v > 0.05, 10, "the robot to drive")
    card = ui.page.locator("#tng-gallery button.tng-goal.current")  # the upload joined the gallery, marked as the current goal
    assert card.count() == 1 and "kitchen-door.jpg" in card.inner_text()
    # press(), not click(): Playwright's click waits for the page to hold the button still for two
    # frames, which a page starved of CPU withheld until the trip had ended.
    presses = ui.press_until("Stop navigating", lambda: studio.loop.autopilot is None, "the trip to end")
    assert presses, f"the trip ended before Stop was clicked: {ui.nav('state')}"
    wait_for(lambda: ui.nav("state") == "stopped", 10, "the page to say stopped")
    ui.page.locator("#tng-nav-say", has_text="stopped by client").wait_for()
    assert studio.loop.autopilot is None and studio.loop.state.autopilot == ""
    wait_for(lambda: abs(studio.loop.state.command.v) < 0.01, 3, "the robot to stand still")
    stood = studio.loop.state.pose.xy
    time.sleep(1.0)
    assert math.dist(studio.loop.state.pose.xy, stood) < 0.02, "the robot moved after Stop navigating"
    assert ui.button("Stop navigating").is_disabled()


def _seconds_until(timeline: list[list[object]], state: str) -> float:
    """Navigation seconds before the last stretch in ``state`` began, from a session's timeline."""
    last = max(i for i, (name, _) in enumerate(timeline) if name == state)
    return sum(float(seconds) for _, seconds in timeline[:last])  # type: ignore[arg-type]


def test_a_robot_pushed_against_a_wall_under_navigation_says_it_is_stuck(ui: StudioPage, studio: Studio) -> None:
    """The newcomer's robot sat against a wall for minutes at PA 100 %. Here it is navigating, and
    is then carried up against the corridor wall facing it, its controller pushing on into the wall
    as the newcomer's did (a trained controller may as well turn away, which is not being stuck):
    its wheels turn (slip) and its camera's view does not change, and within 10 s the page says it
    is stuck and asks for a take-over."""
    frames = studio.loop.call(lambda s: s.store.frames(s.store.passes("L1")[0].id))
    goal = min(frames, key=lambda f: abs(f.odom_distance - 35.0))
    picture = (studio.store.root / goal.image).read_bytes()
    r = studio.world.route("L1")
    line = Polyline.of(r.waypoints, r.closed)
    studio.loop.call(lambda s: setattr(s, "last_observation", s.sim.teleport(line.pose_at(5.0))))
    upload = studio.panels["Navigate"].upload  # type: ignore[attr-defined]
    ui.page.locator(f"#file_upload_{upload._impl.uuid}").set_input_files(
        files=[{"name": "far-door.jpg", "mimeType": "image/jpeg", "buffer": picture}]
    )
    wait_for(lambda: ui.nav("state") == "follow", 90, "the navigator to follow")

    def against_the_wall(s: Any) -> float:
        here = s.sim.truth.pose
        facing = Pose2D(here.x, here.y, here.theta + math.pi / 2)  # turned to face the corridor's side wall
        step = 0.0
        while (
            s.sim.clearance(
                Pose2D(facing.x + (step + 0.02) * math.cos(facing.theta), facing.y + (step + 0.02) * math.sin(facing.theta), facing.theta)
            )
            > 0.01
        ):
            step += 0.02
        s.last_observation = s.sim.teleport(
            Pose2D(facing.x + step * math.cos(facing.theta), facing.y + step * math.sin(facing.theta), facing.theta)
        )
        return session.total_s  # navigation seconds (simulated) when it was carried there

    class IntoTheWall:
        def act(self, encoded: Any) -> Command:
            return Command(0.3, 0.0)

    session = studio.panels["Navigate"]._session.session  # type: ignore[attr-defined]
    controllers = session.navigator.models.controllers
    taught = controllers["L1"]
    controllers["L1"] = IntoTheWall()
    try:
        carried = studio.loop.call(against_the_wall)
        wait_for(lambda: ui.nav("state") == "stuck", 60, "the page to say stuck")
    finally:
        controllers["L1"] = taught
    # when the navigator said stuck, in navigation seconds: the page shows it later on a busy machine
    said = studio.loop.call(lambda s: _seconds_until(session.timeline, "stuck"))
    took = said - carried
    ui.page.locator("#tng-nav-stuck", has_text="press a drive key (U I O J K L ,").wait_for()  # the studio's keys
    text = ui.page.locator("#tng-nav-say").inner_text()
    print(f"stuck after {took:.1f} s of navigation against the wall: {text}")
    assert took <= 10.0, f"it took {took:.1f} s to notice"
    assert text.startswith("stuck: commanded") and "take over" in text, text
    assert studio.loop.state.target == STOP, "a stuck robot is asked to stand"
    # The applied command is after the acceleration limits: it reaches zero a step or two later.
    wait_for(lambda: abs(studio.loop.state.command.v) < 0.01, 10, "the stuck robot to stand")
    ui.camera().scroll_into_view_if_needed()
    ui.screenshot("10b-navigate-stuck")
    ui.click("Stop navigating")
    wait_for(lambda: ui.nav("state") == "stopped", 10, "the page to say stopped")


def test_an_upload_that_is_not_an_image_is_refused(ui: StudioPage, studio: Studio) -> None:
    upload = studio.panels["Navigate"].upload  # type: ignore[attr-defined]
    field = ui.page.locator(f"#file_upload_{upload._impl.uuid}")
    field.set_input_files(files=[{"name": "notes.txt", "mimeType": "text/plain", "buffer": b"drive to the kitchen, please\n"}])
    text = ui.notification("is not an image")
    assert "notes.txt" in text and "PNG or JPEG" in text and "2 MB" in text, text
    assert studio.loop.autopilot is None


def test_a_goal_the_classifier_cannot_place_is_refused_saying_why(ui: StudioPage, studio: Studio) -> None:
    blank = np.full((120, 160, 3), 128, np.uint8)  # a grey picture: no trajectory looks like it, no keypoints
    _, png = cv2.imencode(".png", blank)
    upload = studio.panels["Navigate"].upload  # type: ignore[attr-defined]
    ui.page.locator(f"#file_upload_{upload._impl.uuid}").set_input_files(
        files=[{"name": "grey.png", "mimeType": "image/png", "buffer": png.tobytes()}]
    )
    text = ui.notification("goal refused")
    print(f"refused: {text}")
    assert "goal image" in text, text
    assert studio.loop.autopilot is None
    ui.page.locator("#tng-gallery button.tng-goal[data-goal^='upload:']", has_text="grey.png").wait_for()  # kept in the gallery


def test_evaluate_runs_an_experiment_as_a_process_and_shows_a_report(
    ui: StudioPage, studio: Studio, request: pytest.FixtureRequest
) -> None:
    ui.tab("Evaluate")
    # Navigation runs on any world whose trajectories are its routes; controllers on the loops.
    ui.choose("Experiment", "controllers — laps of each loop (loops world)")
    ui.click("Run experiment")
    progress = ui.page.locator("#tng-eval[data-state='running']")
    progress.filter(has_text="tng-studio experiment controllers --quick").wait_for()
    assert "--controllers regression" in " ".join(studio.panels["Evaluate"]._proc.args)  # type: ignore[attr-defined]
    ui.click("Cancel experiment")
    ui.page.locator("#tng-eval[data-state='cancelled']").wait_for()
    wait_for(lambda: studio.panels["Evaluate"]._proc.poll() is not None, 10, "the experiment process to end")  # type: ignore[attr-defined]
    # A finished run of the project (as `tng-studio experiment` writes it) is shown: tables and images.
    run = studio.store.root / "runs" / "controllers-seed0-20260101-000000"
    run.mkdir(parents=True)
    request.addfinalizer(lambda: shutil.rmtree(run))
    (run / "report.md").write_text(
        "# Controllers experiment (Table 1) — project lp, seed 0\n\n| loop | controller | PA before | PA after |\n"
        "|---|---|---|---|\n| L1 | regression | 99.5 | 98.7 |\n\n![PA](pa.png)\n\n![map](map.png)\n"
    )
    for name, color in (("pa.png", (40, 170, 60)), ("map.png", (60, 60, 200))):
        cv2.imwrite(str(run / name), np.full((90, 180, 3), color, np.uint8))
    ui.page.locator("table", has_text="regression").filter(has_text="98.7").wait_for()
    ui.page.get_by_text("PA heatmap").wait_for()
    ui.page.locator("table", has_text="98.7").scroll_into_view_if_needed()
    ui.screenshot("11-evaluate-report")


def test_evaluate_refuses_an_experiment_the_project_does_not_fit(tmp_path: Path) -> None:
    """Table 1 runs on the loops world only; navigation on any world, but only where the trajectories
    are the world's routes (starts and goals are drawn on them)."""
    from tng_studio.store import ProjectStore
    from tng_studio.studio.evaluate_panel import EXPERIMENTS, experiment_command

    by_name = {e.name: e for e in EXPERIMENTS}
    office = ProjectStore.create(tmp_path / "office-proj", world="office")
    with pytest.raises(UsageError, match=r"is of world 'office'.*runs in the 'loops' world"):
        experiment_command(office, by_name["controllers"], quick=True)
    office.add_trajectory("Newcomer")
    with pytest.raises(UsageError, match=r"trajectories Newcomer are not routes of world .office.*--world office --all"):
        experiment_command(office, by_name["navigation"], quick=True)
    office.close()


def test_read_upload_limits_and_fits_the_camera() -> None:
    with pytest.raises(Exception, match=r"over the limit of 2,000,000 bytes"):
        read_upload("big.png", b"0" * (MAX_UPLOAD_BYTES + 1), (160, 120))
    _, png = cv2.imencode(".png", np.zeros((300, 600, 3), np.uint8))
    image, note = read_upload("wide.png", png.tobytes(), (160, 120))
    assert image.shape == (120, 160, 3) and "cropped" in note and "resized" in note
    _, tiny = cv2.imencode(".png", np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(UsageError, match=r"10×10 pixels; upload a camera picture of at most 4096×4096 and at least 32×32"):
        read_upload("tiny.png", tiny.tobytes(), (160, 120))
    _, jpeg = cv2.imencode(".jpg", np.zeros((5000, 40, 3), np.uint8))
    with pytest.raises(UsageError, match=r"40×5000 pixels; upload a camera picture of at most 4096×4096"):
        read_upload("tall.jpg", jpeg.tobytes(), (160, 120))
    with pytest.raises(
        UsageError,
        match=r"is not an image \(its first bytes are neither PNG nor JPEG\); upload a PNG or JPEG camera picture of at most 2 MB",
    ):
        read_upload("notes.txt", b"hello, this is text", (160, 120))


def png_bomb(side: int) -> bytes:
    """A real PNG of side×side black pixels at one bit each: a file of about a megabyte that decodes to
    ``side**2`` pixels."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    row = b"\x00" * (1 + (side + 7) // 8)  # filter byte, then the row's bits
    packer = zlib.compressobj(9)
    idat = b"".join(packer.compress(row) for _ in range(side)) + packer.flush()
    header = struct.pack(">IIBBBBB", side, side, 1, 0, 0, 0, 0)  # 1-bit greyscale
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def test_a_png_bomb_is_refused_from_its_header_naming_the_limit() -> None:
    bomb = png_bomb(20_000)
    assert len(bomb) < MAX_UPLOAD_BYTES  # small enough to pass the byte limit; 400 million pixels decoded
    with pytest.raises(UsageError, match=r"bomb.png is 20000×20000 pixels; upload a camera picture of at most 4096×4096"):
        read_upload("bomb.png", bomb, (160, 120))


def test_refusals_name_the_train_tab_in_the_studio_not_a_command() -> None:
    from tng_studio.studio.navigate_readout import in_studio_words

    said = in_studio_words("no regression controller for T2: tng-studio train --project demo --kind regression")
    assert said == "no regression controller for T2: train it in the Train tab (Train what navigation needs)", said
    assert "tng-studio" not in in_studio_words("edge T1->T2 has no trained recogniser: tng-studio train --project my-lab --kind recogniser")
