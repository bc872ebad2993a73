"""Navigating with the detection controller, in a real browser: the Navigate tab's *Controller*
set to "detection", a frame of L1 clicked, and while the robot follows L1 the streamed camera image
carries the detected "direction of movement" box and the PID error, and the readout says them.
The project is the session's ``detection_loops`` (a detector per trajectory), copied."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from studio_page import ARTIFACTS, StudioPage, open_page, running_studio, wait_for

from sim.geometry import Polyline
from tng_studio.studio import Studio

BOX_RGB = (60, 220, 90)  # navigate_readout.draw_overlay: a confident box is drawn in this green


@pytest.fixture(scope="module")
def studio(detection_loops: tuple[Path, int], tmp_path_factory: pytest.TempPathFactory) -> Iterator[Studio]:
    root = tmp_path_factory.mktemp("studio-detection") / "det"
    shutil.copytree(detection_loops[0], root)
    with running_studio(root) as s:
        yield s


@pytest.fixture(scope="module")
def ui(chromium, studio: Studio) -> Iterator[StudioPage]:  # type: ignore[no-untyped-def]
    with open_page(chromium, studio, "Navigate") as page:
        yield page


def test_the_detection_controller_drives_with_its_box_and_pid_error_on_the_camera(ui: StudioPage, studio: Studio) -> None:
    page = ui.page
    ui.choose("Controller", "detection")
    strip = page.locator("[data-trajectory='L1'] button.tng-goal")
    strip.nth(2).wait_for()
    r = studio.world.route("L1")
    start = Polyline.of(r.waypoints, r.closed).pose_at(3.0)
    studio.loop.call(lambda s: setattr(s, "last_observation", s.sim.teleport(start)))  # setup: on L1, the goal ahead
    strip.last.click()
    wait_for(lambda: ui.nav("state") == "follow", 90, "the navigator to follow L1")
    page.locator("#tng-nav", has_text="detection: confidence").wait_for()
    assert "PID error" in page.locator("#tng-nav").inner_text()

    def boxed() -> bool:
        streamed = np.asarray(studio.panels["live"].camera.image)  # type: ignore[attr-defined]
        green = np.all(np.abs(streamed.astype(int) - BOX_RGB) < 30, axis=2)
        return int(green.sum()) > 40  # the box's outline, the arrow to its centre

    wait_for(boxed, 10, "the detection box on the streamed camera image")
    streamed = np.asarray(studio.panels["live"].camera.image)  # type: ignore[attr-defined]
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(ARTIFACTS / "12-navigate-detection-camera.png"), streamed[:, :, ::-1])
    ui.camera().scroll_into_view_if_needed()
    assert ui.camera_pixels().std() > 12, "the camera image is blank"
    ui.screenshot("12-navigate-detection")
    # On a busy machine the robot may reach the goal at any moment, even between seeing the button
    # enabled and clicking it: then there is nothing to stop. So the wait ends when a click stops the
    # trip or the trip arrives.
    ui.press_until("Stop navigating", lambda: studio.loop.autopilot is None, "the trip to stop or arrive", timeout=120)
    wait_for(lambda: ui.nav("state") in ("stopped", "arrived"), 120, "the navigation to end")  # as the page shows it: a starved page lags
