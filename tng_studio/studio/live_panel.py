"""The robot camera window and the top of the controls: the live camera image with who is driving,
recording and navigation state and counters, in a window floating at the 3D view's bottom left (a
viser panel: it stays in view whatever the controls on the right are scrolled to, and the operator
can drag or minimise it); above the tabs, which client you are and the take-over button. Also moves
the robot in the 3D view with every display frame. A panel may draw on the streamed camera image
(:attr:`LivePanel.overlay`: the Navigate tab's detection box or turn arrow)."""

from __future__ import annotations

import html
import logging
import math
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING

import cv2
import numpy as np
import viser

from sim.world import Pose2D
from tng_studio.studio import assets
from tng_studio.studio.callbacks import guarded, notify
from tng_studio.studio.graph_diagram import PLAN_COLOR
from tng_studio.studio.sim_loop import LiveFrame

if TYPE_CHECKING:
    from tng_studio.studio.server import Studio

log = logging.getLogger(__name__)

# GUI order of the elements above the tabs (the tabs come after them).
DISPLAY_SCALE = 2
JUMP_M = 0.5  # a move this long between two control steps is a reset: shown in 3D at once
ORDER_YOU, ORDER_TAKE = 0.25, 0.3
# The camera window: 15 px from the 3D view's left and bottom edges, as wide as the image it shows
# (the camera's 160 × 120 at DISPLAY_SCALE) plus the window's padding.
CAMERA_WINDOW_X, CAMERA_WINDOW_Y, CAMERA_WINDOW_W = 15, -15, 344
# How much of the 3D view's bottom left the camera window covers (pixels, its margin included): the
# image, the window's tab and the two lines of status under it.
CAMERA_WINDOW_COVERS = (CAMERA_WINDOW_X + CAMERA_WINDOW_W, 400)


def driving_pill(autopilot: str, pilot: str, taken_by: str, holder: int | None) -> tuple[str, str]:
    """Who drives the robot (for ``data-driver``) and the pill that says so: the autopilot while it
    drives (``autopilot`` "driving"; ``pilot`` its name, e.g. navigator), the person who took over
    from it (``taken_by``), else the client holding the drive lock (``holder``), else nobody."""
    pilot = pilot or "autopilot"
    if autopilot == "driving":
        sent = f" (sent by client {holder})" if holder is not None else ""
        return pilot, f'<span class="tng-pill" style="background:{PLAN_COLOR}">driving: the {html.escape(pilot)}{sent}</span>'
    if autopilot == "taken over":
        who = taken_by or (f"client {holder}" if holder is not None else "the operator")
        return who, f'<span class="tng-pill tng-rec">driving: {html.escape(who)} (took over from the {html.escape(pilot)})</span>'
    if holder is not None:
        return f"client {holder}", f'<span class="tng-pill tng-drive">driving: client {holder}</span>'
    return "", '<span class="tng-pill tng-idle">driving: nobody</span>'


class LivePanel:
    def __init__(self, studio: Studio) -> None:
        self.studio = studio
        gui = studio.server.gui
        gui.add_html(assets.css(), order=0.0)
        blank = np.zeros((120, 160, 3), np.uint8)
        self.window = gui.add_panel()
        with self.window.add_tab("Robot camera", viser.Icon.CAMERA):
            self.camera = gui.add_image(blank, format="jpeg", jpeg_quality=85)
            self.status = gui.add_html("")
        self.window.float(x=CAMERA_WINDOW_X, y=CAMERA_WINDOW_Y, width=CAMERA_WINDOW_W)
        self.take = gui.add_button("Take over driving", icon=viser.Icon.STEERING_WHEEL, color="gray", order=ORDER_TAKE)
        self._last_status = ""
        self._shown_pose: Pose2D | None = None
        self._lock = threading.Lock()
        # Called on the sim thread with each display image (RGB, DISPLAY_SCALE x the camera); returns
        # the image to stream. Keep it cheap: it runs up to display_fps times a second.
        self.overlay: Callable[[np.ndarray], np.ndarray] | None = None
        self.take.on_click(guarded("Take over")(self._take_over))
        studio.lock.changed.append(lambda holder: self.tick())
        studio.loop.add_listener(self._on_frame)
        studio.loop.add_error_listener(lambda message: studio.broadcast("Recording", message))

        @studio.server.on_client_connect
        def _(client: viser.ClientHandle) -> None:
            client.gui.add_html(
                f'<div class="tng-status">You are <b>client {client.client_id}</b>.</div>',
                order=ORDER_YOU,
            )

    def _on_frame(self, frame: LiveFrame) -> None:
        # On the sim thread: only cheap handle updates (viser queues them).
        # Sent at twice the camera's size: the browser shows a GUI image at its pixel size.
        image = cv2.resize(frame.image, None, fx=DISPLAY_SCALE, fy=DISPLAY_SCALE, interpolation=cv2.INTER_LINEAR)
        overlay = self.overlay
        if overlay is not None:
            try:
                image = overlay(image)
            except Exception:
                log.exception("camera overlay failed; it is switched off")
                self.overlay = None
        self.camera.image = image
        # The 3D view redraws on every change (viser renders on demand, in software WebGL without a
        # GPU): the robot moves there only when it moved, at most once a second (scene.MOVES_HZ) while
        # driving, at once when it jumped (a reset or a click on the map).
        last = self._shown_pose
        if frame.observed and (
            last is None
            or math.dist(last.xy, frame.pose.xy) > 0.002
            or abs(math.remainder(last.theta - frame.pose.theta, math.tau)) > 0.002
        ):
            jumped = last is None or math.dist(last.xy, frame.pose.xy) > JUMP_M
            self._shown_pose = frame.pose
            self.studio.scene.set_robot(frame.pose, now=jumped)

    def _take_over(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        cid = event.client_id
        if cid is None:
            return
        before = self.studio.lock.take_over(cid)
        if before is not None and before != cid:
            self.studio.loop.stop_driving()
            other = self.studio.server.get_clients().get(before)
            notify(other, "Driving", f"client {cid} took over driving", color="orange", seconds=6)

    def refresh(self, select: str | None = None) -> None:
        self.tick()

    def tick(self) -> None:
        self.studio.scene.flush()  # the robot's last pose, once its turn has come
        s = self.studio.loop.state
        holder = self.studio.lock.holder
        loop = self.studio.loop
        driver, drive = driving_pill(s.autopilot, loop.autopilot_source, loop.taken_over, holder)
        if s.recording is not None:
            rec = (
                f'<span class="tng-pill tng-rec">● REC</span> <b>{html.escape(s.recording)}</b> pass {s.pass_number}: '
                f"<b>{s.pass_frames}</b> frames, {s.pass_distance:.1f} m"
            )
        else:
            rec = '<span class="tng-pill tng-idle">not recording</span>'
        speed = f"v {s.command.v:+.2f} m/s, ω {s.command.w:+.2f} rad/s"
        text = (
            f'<div class="tng-status" id="tng-status" data-holder="{holder if holder is not None else ""}" '
            f'data-driver="{html.escape(driver)}" data-frames="{s.pass_frames}" '
            f'data-x="{s.pose.x:.3f}" data-y="{s.pose.y:.3f}" data-theta="{s.pose.theta:.3f}">'
            f"{drive} {rec}<br>pose x {s.pose.x:.2f} m, y {s.pose.y:.2f} m, heading {np.degrees(s.pose.theta):.0f}° · {speed} "
            f"· camera {s.display_fps:.0f} fps</div>"
        )
        with self._lock:
            if text == self._last_status:
                return
            self._last_status = text
        self.status.content = text
