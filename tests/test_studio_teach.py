"""The Teach tab in a real browser (headless Debian Chromium through Playwright), against a studio on
a free loopback port: the live camera, hold-to-drive with the release watchdog, key driving,
recording a pass, a bad name, marking an intersection (seen in the SVG graph), and two clients
sharing the drive lock, one of them reconnecting. The tests run in order on one studio, as one
operator's session would."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from studio_page import StudioPage, open_page, running_studio, wait_for

from sim.robot import STOP, Command
from sim.world import Pose2D
from tng_studio.studio import Studio
from tng_studio.teach import TeachingService


@pytest.fixture(scope="module")
def studio(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Studio]:
    with running_studio(tmp_path_factory.mktemp("studio-teach") / "teach") as s:
        yield s


@pytest.fixture(scope="module")
def ui(chromium, studio: Studio) -> Iterator[StudioPage]:  # type: ignore[no-untyped-def]
    with open_page(chromium, studio) as page:
        yield page


def _xy(studio: Studio) -> tuple[float, float]:
    return studio.loop.state.pose.xy


def test_the_page_shows_the_live_camera_and_the_3d_world(ui: StudioPage, studio: Studio) -> None:
    wait_for(lambda: ui.camera().count() > 0, 10, "the camera image")
    pixels = ui.camera_pixels()
    assert pixels.shape[0] >= 200 and pixels.shape[1] >= 280, pixels.shape  # shown at twice the camera's 160x120
    assert pixels.std() > 12, "the camera image is blank"
    assert ui.page.locator("canvas").count() >= 1  # the 3D view
    assert ui.page.get_by_text("driving: nobody").count() == 1
    ui.screenshot("01-teach-start")


def test_holding_forward_drives_and_releasing_stops_it(ui: StudioPage, studio: Studio) -> None:
    start = _xy(studio)
    ui.hold("Forward i", 1.5)
    # The command goes to zero at once on release (the click that ends a hold) or by the watchdog.
    # Through a browser on a loaded 2-core box the release can take a while to arrive: how fast it
    # does is `tng-studio bench studio`'s business; here it must stop, and then stay put.
    wait_for(lambda: studio.loop.state.target == STOP, 3.0, "the drive command to stop")
    moved = math.dist(start, _xy(studio))
    assert moved > 0.1, f"the robot moved {moved:.2f} m while the button was held"
    wait_for(lambda: abs(studio.loop.state.command.v) < 0.01, 3.0, "the robot to stand still")
    here = _xy(studio)
    time.sleep(0.5)
    assert math.dist(here, _xy(studio)) < 0.02
    assert ui.status()["holder"] != ""  # the first client to drive holds the lock


def test_a_lost_release_stops_the_robot_within_the_button_watchdog(studio: Studio) -> None:
    """A held button renews its command every 0.1 s; if the release never arrives, the server's
    watchdog stops the robot BUTTON_HOLD_S (0.3 s) after the last renewal, on the server's clock."""
    from sim.robot import Command
    from tng_studio.studio.teach_panel import BUTTON_HOLD_S

    studio.loop.drive(Command(0.3, 0.0), BUTTON_HOLD_S, "test: a button whose release is lost")
    renewed = time.monotonic()
    wait_for(lambda: studio.loop.state.target != STOP, 2.0, "the command to be applied")
    lapsed = wait_for(lambda: studio.loop.state.target == STOP, 2.0, "the watchdog to stop the robot")
    after = time.monotonic() - renewed
    # The deadline is checked at each 10 Hz control step, so one step late at most; the rest is
    # slack for a simulator thread that a loaded machine stalls (without the watchdog it never stops).
    assert after <= BUTTON_HOLD_S + 0.5, f"stopped {after:.2f} s after the last renewal (waited {lapsed:.2f} s)"
    assert after >= BUTTON_HOLD_S - 0.05, f"stopped after {after:.2f} s, before its {BUTTON_HOLD_S} s deadline"


def _hold_and_watch(ui: StudioPage, studio: Studio, button: str, seconds: float) -> tuple[list[Command], Pose2D, Pose2D]:
    """Hold ``button``; returns the drive commands the server applied meanwhile, and the poses before and after."""
    seen: list[Command] = []
    holding = threading.Event()
    holding.set()

    def watch() -> None:
        while holding.is_set():
            if studio.loop.state.target != STOP:
                seen.append(studio.loop.state.target)
            time.sleep(0.02)

    before = studio.loop.state.pose
    watcher = threading.Thread(target=watch)
    watcher.start()
    ui.hold(button, seconds)
    wait_for(lambda: studio.loop.state.target == STOP and abs(studio.loop.state.command.v) < 0.01, 3.0, f"{button} to stop")
    holding.clear()
    watcher.join()
    return seen, before, studio.loop.state.pose


def _set_number(ui: StudioPage, label: str, value: str, handle: object | None = None) -> None:
    """Type a value into a slider's number box (beside the slider) and leave it; with the server's
    ``handle``, until the server has it (as a person types it again when a busy page lost it)."""
    box = ui.page.get_by_text(label, exact=True).locator("xpath=following::input[@inputmode='decimal'][1]")
    for _ in range(3):
        box.fill(value)
        box.press("Tab")
        if handle is None:
            return
        try:
            wait_for(lambda: abs(handle.value - float(value)) < 1e-6, 8, f"{label} = {value} on the server")  # type: ignore[attr-defined]
            return
        except AssertionError:
            continue
    raise AssertionError(f"{label}: {value} typed three times never reached the server")


def test_each_drive_button_moves_as_labelled_at_the_speed_set(ui: StudioPage, studio: Studio) -> None:
    teach = studio.panels["Teach"]
    _set_number(ui, "Speed (m/s)", "0.3", teach.speed)
    _set_number(ui, "Turn rate (rad/s)", "0.6", teach.turn)
    wait_for(lambda: abs(teach.speed.value - 0.3) < 1e-6 and abs(teach.turn.value - 0.6) < 1e-6, 20, "the sliders to reach the server")  # type: ignore[attr-defined]
    expected = {"Back ,": (-0.3, 0.0), "Right l": (0.0, -0.6), "Arc left u": (0.3, 0.3), "Arc right o": (0.3, -0.3)}
    for button, (v, w) in expected.items():
        seen, before, after = _hold_and_watch(ui, studio, button, 1.0)
        assert seen and all(abs(c.v - v) < 1e-6 and abs(c.w - w) < 1e-6 for c in seen), (button, set(seen))
        ahead = (after.x - before.x) * math.cos(before.theta) + (after.y - before.y) * math.sin(before.theta)
        turned = math.remainder(after.theta - before.theta, 2 * math.pi)
        assert (ahead > 0.05) if v > 0 else (ahead < -0.05) if v < 0 else abs(ahead) < 0.05, (button, ahead)
        assert (turned > 0.1) if w > 0 else (turned < -0.1) if w < 0 else abs(turned) < 0.05, (button, turned)
    # Stop: a command that would go on for half a minute (a stuck key, say) ends at a click on Stop k.
    studio.loop.drive(Command(0.2, 0.0), 30.0, "test: a command that does not lapse")
    wait_for(lambda: studio.loop.state.target != STOP, 2.0, "the command to be applied")
    ui.click("Stop k")
    wait_for(lambda: studio.loop.state.target == STOP, 3.0, "Stop k to stop the robot")
    _set_number(ui, "Speed (m/s)", "0.5", teach.speed)  # back to the defaults for the tests that follow
    _set_number(ui, "Turn rate (rad/s)", "0.8", teach.turn)
    # A page starved by software WebGL on a loaded machine may take seconds to send a typed value.
    wait_for(lambda: abs(teach.speed.value - 0.5) < 1e-6 and abs(teach.turn.value - 0.8) < 1e-6, 20, "the default speeds")  # type: ignore[attr-defined]


def test_keys_drive_with_key_repeat_and_k_stops(ui: StudioPage, studio: Studio) -> None:
    ui.page.mouse.click(300, 450)  # focus the 3D view (hotkeys are ignored while a text field has focus)
    theta0 = studio.loop.state.pose.theta
    for _ in range(12):  # a held key: the OS repeats it about every 30-80 ms
        ui.page.keyboard.press("j")
        time.sleep(0.08)
    ui.page.keyboard.press("k")
    wait_for(lambda: studio.loop.state.target == STOP, 0.5, "k to stop the robot")
    turned = abs(math.remainder(studio.loop.state.pose.theta - theta0, 2 * math.pi))
    assert turned > math.radians(20), f"turned {math.degrees(turned):.0f} degrees on key j"
    xy = _xy(studio)
    for _ in range(10):
        ui.page.keyboard.press("i")
        time.sleep(0.08)
    wait_for(lambda: studio.loop.state.target == STOP, 1.5, "the key watchdog to stop the robot")
    assert math.dist(xy, _xy(studio)) > 0.15
    # Every other key of the layout asks for its command (signs of v and w; speeds 0.5 m/s, 0.8 rad/s).
    for key, (v, w) in {"u": (0.5, 0.4), "o": (0.5, -0.4), "l": (0.0, -0.8), ",": (-0.5, 0.0)}.items():
        ui.page.keyboard.press(key)
        wait_for(lambda: studio.loop.state.target != STOP, 1.5, f"key {key!r} to drive")
        target = studio.loop.state.target
        assert abs(target.v - v) < 1e-6 and abs(target.w - w) < 1e-6, (key, target)
        ui.page.keyboard.press("k")
        wait_for(lambda: studio.loop.state.target == STOP, 1.0, "k to stop the robot")


def test_recording_a_pass_writes_frames_to_the_project(ui: StudioPage, studio: Studio) -> None:
    ui.fill("New trajectory name", "Corridor")
    ui.click("Start pass")
    wait_for(lambda: studio.loop.state.recording == "Corridor", 5, "recording to start")
    ui.hold("Forward i", 2.0)
    wait_for(lambda: studio.loop.state.pass_frames >= 15, 5, "frames to be recorded")
    assert int(ui.status()["frames"] or 0) > 0 or studio.loop.state.pass_frames > 0
    ui.screenshot("02-teach-recording")
    ui.click("Stop pass")
    wait_for(lambda: studio.loop.state.recording is None, 5, "the pass to stop")
    passes = studio.loop.call(lambda s: s.store.passes("Corridor"))
    assert len(passes) == 1 and passes[0].status == "complete" and passes[0].frame_count >= 15
    frames = studio.loop.call(lambda s: s.store.frames(passes[0].id))
    assert all((studio.store.root / f.image).is_file() for f in frames)
    assert max(f.v for f in frames) > 0.2  # the operator's command is recorded with each frame
    ui.page.locator("#tng-counts", has_text="Corridor").wait_for()


def test_a_bad_trajectory_name_is_explained_and_nothing_is_lost(ui: StudioPage, studio: Studio) -> None:
    ui.choose("Trajectory", "(new trajectory)")
    ui.fill("New trajectory name", "Corridor")
    ui.click("Start pass")
    text = ui.notification("already exists")
    assert "New trajectory name" in text and "'Corridor'" in text and "pick it under 'Trajectory'" in text
    assert studio.loop.state.recording is None
    ui.fill("New trajectory name", "")
    ui.click("Start pass")
    assert "is empty" in ui.notification("is empty")
    passes = studio.loop.call(lambda s: s.store.passes("Corridor"))
    assert len(passes) == 1 and passes[0].frame_count >= 15  # the recorded pass is untouched


def test_marking_an_intersection_creates_an_edge_with_a_snapshot_shown_in_the_graph(ui: StudioPage, studio: Studio) -> None:
    ui.choose("Trajectory", "(new trajectory)")
    ui.fill("New trajectory name", "Hall")
    ui.click("Start pass")
    wait_for(lambda: studio.loop.state.recording == "Hall", 5, "recording of Hall to start")
    ui.hold("Left j", 0.8)
    ui.hold("Forward i", 1.5)
    wait_for(lambda: studio.loop.state.pass_frames >= 10, 5, "frames of Hall")
    ui.choose("Intersection toward", "Corridor")
    ui.click("Mark intersection")
    ui.notification("Intersection marked")
    ui.click("Stop pass")
    wait_for(lambda: studio.loop.state.recording is None, 5, "the pass to stop")
    edge = studio.loop.call(lambda s: s.store.edge("Hall", "Corridor"))
    snaps = studio.loop.call(lambda s: s.store.snapshots(kind="intersection", edge=("Hall", "Corridor")))
    assert edge.at_m is not None and len(snaps) == 1 and len(snaps[0].images) >= 1
    ui.tab("Graph")
    arrow = ui.page.locator("#tng-graph-svg path.edge[data-src='Hall'][data-dst='Corridor']")
    # Drawn, not "visible": an arrow between two markers at one height is a path whose box has no
    # height, which Playwright calls hidden (how the recorded passes lie depends on the held keys).
    arrow.wait_for(state="attached")
    assert arrow.get_attribute("data-snapshots") == "1"
    assert ui.page.locator("#tng-graph-svg g.vertex").count() == 2
    ui.choose("Edge", "Hall → Corridor")  # (no dropdown picks for the operator)
    ui.page.locator("#tng-edge-info img").first.wait_for()  # the edge's snapshot images are shown
    ui.screenshot("03-graph-after-intersection")
    ui.tab("Teach")


def _put_robot_at_start(studio: Studio) -> None:
    """Put the robot at the world's first start pose, as Teach → Robot → 'Put the robot there' does:
    the office's lobby, heading east along a corridor with metres clear ahead. The tests before leave
    it where their holds and keys took it, and on a busy machine those go further than asked: in one
    run it was left facing the corridor's wall with its nose on it (x 13.20 m, y 3.63 m, heading 90°;
    the wall's face is at y 4.125), and 117 holds of Forward in 480 s moved it 2 cm (issue 24)."""
    pose = studio.world.starts[0].pose

    def move(service: TeachingService) -> None:
        service.last_observation = service.sim.teleport(pose)

    studio.loop.stop_driving()
    studio.loop.call(move)
    wait_for(lambda: math.dist(_xy(studio), pose.xy) < 0.05, 5, "the robot to be at the start")


def _drive_lock_state(studio: Studio, *pages: StudioPage) -> str:
    """What the server and the pages say about driving, for a failure message: read before the test's
    pages close (a failure report reads the first page after the second one left, when nobody drives)."""
    s = studio.loop.state
    shown = [p.page.evaluate("() => document.querySelector('#tng-status')?.dataset.holder ?? '(no status)'") for p in pages]
    return (
        f"lock holder {studio.lock.holder}, clients {sorted(studio.server.get_clients())}, unregistered connections "
        f"{studio.connections.stranded()}; pose {s.pose}, command {s.command}; the pages show holders {shown}"
    )


def test_two_browsers_share_the_robot_and_one_drives_at_a_time(chromium, ui: StudioPage, studio: Studio, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    _put_robot_at_start(studio)
    other = StudioPage.open(chromium, studio)

    def drive_forward(what: str, cap: float) -> None:
        """Hold Forward on the second page until the robot has moved 10 cm."""
        start = _xy(studio)

        def held_and_moved() -> bool:  # a starved browser may deliver press and release almost together: hold again
            other.hold("Forward i", 1.0)
            return math.dist(start, _xy(studio)) > 0.1

        try:
            wait_for(held_and_moved, cap, what, every=0.0)
        except AssertionError as exc:
            raise AssertionError(f"{exc}: {_drive_lock_state(studio, ui, other)}") from None

    try:
        if ui.status()["holder"] == "":  # run alone: nobody has driven yet, so the first browser takes the lock
            ui.click("Take over driving")
            wait_for(lambda: studio.lock.holder is not None, 10, "the first browser to hold the lock")
        holder = ui.status()["holder"] or str(studio.lock.holder)
        assert holder != ""
        other.page.locator(f"#tng-status[data-holder='{holder}']").wait_for()  # the second browser sees who drives
        before = _xy(studio)
        other.hold("Forward i", 0.8)
        assert "is driving" in other.notification("is driving")
        time.sleep(0.3)
        assert math.dist(before, _xy(studio)) < 0.02, "a client without the lock moved the robot"
        other.click("Take over driving")
        wait_for(lambda: studio.lock.holder is not None and str(studio.lock.holder) != holder, 5, "the take-over")
        new_holder = str(studio.lock.holder)
        ui.page.locator(f"#tng-status[data-holder='{new_holder}']").wait_for()  # the first browser sees it too
        ui.notification("took over driving")
        drive_forward("the new driver to move the robot", 120)
        other.screenshot("04-second-client-driving")

        # The driver's page reconnects onto a connection viser never registers (a reconnect can do that:
        # see server.Connections). viser ignores that page's input, so the studio closes the connection
        # and the page reconnects; then its operator drives again, and the page says so.
        driver = studio.lock.holder
        other.retry_socket()
        wait_for(lambda: studio.lock.holder is None, 10, "the lock to be let go when the old connection closes")
        other.page.locator("#tng-status[data-holder='']").wait_for()  # the page says that nobody drives
        wait_for(lambda: bool(studio.connections.stranded()), 10, "the page's new connection, not registered by viser")
        stranded = set(studio.connections.stranded())
        drive_forward("the operator to drive again after the reconnect", 30)
        assert stranded & set(studio.connections.closed_stranded), "the page drove on without the studio reconnecting it"
        again = studio.lock.holder
        assert again is not None and again != driver and again not in stranded
        other.page.locator(f"#tng-status[data-holder='{again}']").wait_for()  # the page says who drives: itself
        other.page.get_by_text(f"You are client {again}.").wait_for()
    finally:
        other.close()
    wait_for(lambda: studio.lock.holder is None, 5, "the lock to be released when its holder leaves")
