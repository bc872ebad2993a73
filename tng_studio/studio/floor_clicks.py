"""Clicks on the 3D view's floor, shared by the panels that want them.

viser has one kind of scene-level click (a ray from the camera) and removes its callbacks all at
once, so one object owns that callback. A panel registers a *mode*: a checkbox and what to do with
the floor point. At most one mode is on: switching one on switches the others off (their
checkboxes follow), and the scene callback is there only while a mode is on, so an ordinary click
in the 3D view (to orbit the camera) does nothing.

A click on a scene node (a vertex marker) is followed by a scene-level click at the same spot;
:meth:`FloorClicks.node_clicked` tells this object to ignore that one.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import viser

from tng_studio.studio.callbacks import guarded, set_value
from tng_studio.studio.scene import floor_point

NODE_CLICK_S = 0.3  # a scene click this soon after a node's click belongs to the node

FloorHandler = Callable[[viser.ClientHandle, int, tuple[float, float]], None]


@dataclass
class _Mode:
    title: str  # names the mode in error notifications
    checkbox: viser.GuiCheckboxHandle
    handler: FloorHandler


class FloorClicks:
    def __init__(self, server: viser.ViserServer) -> None:
        self.server = server
        self._modes: list[_Mode] = []
        self._active: _Mode | None = None
        self._node_click = 0.0
        self._lock = threading.Lock()

    def add_mode(self, title: str, checkbox: viser.GuiCheckboxHandle, handler: FloorHandler) -> None:
        """While ``checkbox`` is ticked, a click on the floor calls ``handler(client, client_id, (x, y))``.
        An error it raises (its message names the value and the fix) is shown to that client under ``title``."""
        mode = _Mode(title, checkbox, handler)
        self._modes.append(mode)
        checkbox.on_update(lambda _event: self._toggled(mode))

    def node_clicked(self) -> None:
        self._node_click = time.monotonic()

    @property
    def active(self) -> str | None:
        with self._lock:
            return self._active.title if self._active else None

    def _toggled(self, mode: _Mode) -> None:
        with self._lock:
            had_callback = self._active is not None
            others = [m for m in self._modes if m is not mode and m.checkbox.value] if mode.checkbox.value else []
            if mode.checkbox.value:
                self._active = mode
            elif self._active is mode:
                self._active = None
            wants_callback = self._active is not None
        for other in others:
            set_value(other.checkbox, False)
        if wants_callback and not had_callback:
            self.server.scene.on_click()(self._clicked)
        elif had_callback and not wants_callback:
            self.server.scene.remove_click_callback("all")

    def _clicked(self, event: viser.SceneClickEvent) -> None:
        if time.monotonic() - self._node_click < NODE_CLICK_S:
            return
        with self._lock:
            mode = self._active
        xy = floor_point(event.ray_origin, event.ray_direction)
        if mode is None or xy is None:
            return
        handler = mode.handler

        def handle(e: viser.SceneClickEvent) -> None:
            handler(e.client, e.client_id, xy)

        guarded(mode.title)(handle)(event)  # errors reach the client that clicked, as for any callback
