"""The Navigate tab: a gallery of goal images (the project's goal snapshots, frames picked along each
trajectory, uploaded pictures); clicking one sends the robot there with the TNG navigator.

* **Models** (:class:`~tng_studio.studio.navigate_models.ModelCache`): loading takes seconds, so it
  runs on this panel's worker thread (never a UI callback's thread, never the sim thread) with a
  loading notification, and is cached per project state and controller kind.
* **Driving** (:class:`~tng_studio.studio.navigate_session.NavSession`): the navigator is the sim
  loop's autopilot, stepped on the sim thread once per control step. An operator's drive key or
  button during navigation **takes over** (that time is the human time ``τ_h``); **Hand back**
  returns control; **Stop navigating** ends it. ``PA = 100 · (1 − τ_h / τ)``.
* **What it shows** (refreshed at the UI tick, 5 Hz, and only when it changed): the readout
  (:mod:`~tng_studio.studio.navigate_readout`) under the trip's buttons, which therefore keep their
  place whatever the readout says; the camera image's overlay; the active vertex and planned path in
  the SVG graph (here and in the Graph tab) and in 3D.
* **One notification per goal clicked**, updated as the trip is prepared (loading the models, placing
  the goal) into its outcome (navigating, or refused): a notification removed while its successor
  appears lingers on a busy page and reads as out of order.
"""

from __future__ import annotations

import html
import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from tng_studio.errors import TngError, UsageError
from tng_studio.store import Frame, ProjectStore
from tng_studio.studio.callbacks import NoteColor, guarded, notify
from tng_studio.studio.goal_cards import (
    MAX_UPLOAD_BYTES,
    GoalChoice,
    b64_file,
    b64_image,
    card_html,
    hide_buttons_css,
    read_upload,
)
from tng_studio.studio.graph_diagram import PLAN_COLOR, diagram_svg, read_graph
from tng_studio.studio.graph_panel import MARKER_Z
from tng_studio.studio.navigate_models import ModelCache
from tng_studio.studio.navigate_readout import CSS, draw_overlay, in_studio_words, status_html
from tng_studio.studio.navigate_session import NavSession
from tng_studio.studio.scene import hex_rgb
from tng_studio.studio.uploads import UploadLimit

if TYPE_CHECKING:
    from tng_studio.studio.server import Studio

log = logging.getLogger(__name__)

CONTROLLERS = ("regression", "detection")
STRIP_OFFSETS_M = (-4.0, -2.0, 0.0, 2.0, 4.0)  # the frame strip: the picked place and its neighbours
MAX_UPLOADS = 6  # uploaded goal images kept in the gallery (newest first)
MAX_GOAL_CARDS = 24
NAV_Z = 0.09  # the planned path floats above the recorded ones


# ---- the panel ---------------------------------------------------------------------------------


def _settle(note: viser.NotificationHandle | None, title: str, body: str, color: NoteColor, seconds: float) -> None:
    """Turn the trip's progress notification into its outcome (nothing without one: no client)."""
    if note is None:
        return
    # Each assignment sends the whole notification, and a newer one replaces a pending older one.
    note.title, note.body, note.color = title, body, color
    note.loading, note.with_close_button, note.auto_close_seconds = False, True, seconds


def _set_disabled(handle: Any, disabled: bool) -> None:
    """Assign only a change (each assignment is a message to every browser)."""
    if bool(handle.disabled) != disabled:
        handle.disabled = disabled


@dataclass
class _Strip:
    """One trajectory's frame picker: a slider in metres and five clickable frames around it."""

    name: str
    frames: list[Frame]
    distances: np.ndarray
    slider: Any
    html: Any
    buttons: list[Any]
    shown: list[Frame | None]


class NavigatePanel:
    def __init__(self, studio: Studio) -> None:
        self.studio = studio
        self.loop = studio.loop
        gui = studio.server.gui
        self._lock = threading.RLock()
        # One rebuild of the gallery's and strips' GUI elements at a time: the project can change from a
        # UI callback's thread and from the ticker's at once, and viser refuses a folder entered twice.
        self._rebuilding = threading.Lock()
        self._reader = ProjectStore.open(studio.store.root)  # this panel's reads (under self._lock)
        self._cache = ModelCache(studio.store.root)
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="tng-navigate")
        self._generation = 0
        self._session: NavSession | None = None
        self._preparing = ""
        self._uploads: list[GoalChoice] = []
        self._upload_count = 0
        self._goal_buttons: list[Any] = []
        self._goal_choices: list[GoalChoice] = []
        self._strips: dict[str, _Strip] = {}
        self._strip_names: tuple[str, ...] = ()
        self._last_status = ""
        self._last_highlight: tuple[Any, ...] | None = None
        self._announced: NavSession | None = None
        self.last_arrival: str | None = None  # the last trip that arrived, in words (the checklist ticks its last step by it)
        self._tracks: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._models_note = ""
        self._graph_view = None
        self._camera = self.loop.camera

        gui.add_html(CSS)
        # The trip's buttons come first: the readout under them grows and shrinks as the trip goes.
        self.stop_btn = gui.add_button("Stop navigating", icon=viser.Icon.PLAYER_STOP, color="red", disabled=True)
        self.hand_back_btn = gui.add_button("Hand back to the navigator", icon=viser.Icon.ROBOT, color="orange", disabled=True)
        self.status = gui.add_html(status_html(None, "", "", ""))
        # Shown when a goal was refused for models not trained yet: the Train tab's plan, from here.
        self.train_missing_btn = gui.add_button(
            "Train what navigation needs",
            icon=viser.Icon.SCHOOL,
            color="green",
            visible=False,
            hint="queues the missing models",
        )
        self.controller = gui.add_dropdown("Controller", CONTROLLERS, initial_value="regression")
        self.diagram = gui.add_html("")
        self.map_btn = gui.add_button(
            "Show the plan on the graph map", icon=viser.Icon.MAP_2, hint="The graph large, over the 3D view, with the plan highlighted"
        )
        # The cards' hidden buttons are added to these folders later (after their other contents).
        with gui.add_folder("Goal images") as self._gallery_folder:
            self.gallery = gui.add_html("")
            self.upload = gui.add_upload_button(
                "Upload a goal image", icon=viser.Icon.UPLOAD, mime_type="image/png,image/jpeg", hint="PNG or JPEG, at most 2 MB"
            )
        with gui.add_folder("Pick a frame of a trajectory") as self._strips_folder:
            self._strips_empty = gui.add_html("")
        self._gallery_css = gui.add_html("")

        self.stop_btn.on_click(guarded("Stop navigating")(self._stop_clicked))
        self.hand_back_btn.on_click(guarded("Hand back")(self._hand_back))
        self.train_missing_btn.on_click(guarded("Train what navigation needs")(self._train_missing))
        self.map_btn.on_click(guarded("Graph map")(self._open_map))
        fix = f"upload a PNG or JPEG camera picture of at most {MAX_UPLOAD_BYTES // 1_000_000} MB"
        studio.uploads.limit(self.upload, UploadLimit(MAX_UPLOAD_BYTES, "Upload a goal image", fix))
        self.upload.on_upload(guarded("Upload a goal image")(self._uploaded))

        @studio.server.on_client_disconnect
        def _(client: viser.ClientHandle) -> None:
            s = self._session
            if s is not None and s.client_id == client.client_id and not s.snapshot().outcome:
                self._end(f"stopped: client {client.client_id}, who sent the robot, left")

        self.refresh()

    # ---- the gallery ------------------------------------------------------------------------

    def refresh(self, select: str | None = None) -> None:
        """Re-read goal snapshots and trajectories (the project changed)."""
        with self._rebuilding:
            self._refresh()

    def _refresh(self) -> None:
        with self._lock:
            store = self._reader
            goals = store.snapshots(kind="goal")
            names = {t.id: t.name for t in store.trajectories()}
            strips: dict[str, list[Frame]] = {}
            for t in store.trajectories():
                complete = [p for p in store.passes(t.id) if p.status == "complete"]
                if complete:
                    strips[t.name] = store.frames(complete[0].id)
            view = read_graph(store, self.studio.world)
        choices = []
        for s in goals[-MAX_GOAL_CARDS:]:
            if not s.images:
                continue
            label, on = s.label or f"goal {s.id}", names.get(s.trajectory_id, "?")
            # Where the goal was marked; the navigator places it anew from its picture (the readout says where).
            where = f"marked at {s.at_m:.1f} m along {on}" if s.at_m is not None else f"marked on {on}"
            choices.append(GoalChoice(f"goal:{s.id}", f"{label} · {where}", s.images[-1].image))
        self._graph_view = view  # type: ignore[assignment]
        self._tracks = {
            name: (
                np.array([f.odom_distance for f in frames]),
                np.array([(f.gt_x or 0.0, f.gt_y or 0.0) for f in frames]),
            )
            for name, frames in strips.items()
            if frames and frames[0].gt_x is not None
        }
        with self._lock:
            self._goal_choices = choices
        self._rebuild_goal_buttons()
        self._rebuild_strips(strips)
        self._draw_diagram(force=True)

    def _all_choices(self) -> list[GoalChoice]:
        with self._lock:
            return [*self._uploads, *self._goal_choices]

    def _rebuild_goal_buttons(self) -> None:
        choices = self._all_choices()
        for b in self._goal_buttons:
            b.remove()
        buttons = []
        with self._gallery_folder:
            for c in choices:
                b = self.studio.server.gui.add_button(f"go: {c.key}")
                b.on_click(guarded("Navigate")(self._go_handler(c)))
                buttons.append(b)
        self._goal_buttons = buttons
        self._draw_gallery()

    def _draw_gallery(self) -> None:
        choices = self._all_choices()
        reveal = self.stop_btn._impl.uuid  # a click shows the trip's controls and readout
        current = self._session.choice.key if self._session is not None and not self._session.snapshot().outcome else None
        cards = []
        for c, b in zip(choices, self._goal_buttons, strict=False):
            src = b64_image(c.image) if c.image is not None else b64_file(self.studio.store.root / (c.path or ""))
            cards.append(
                card_html(c.key, c.title, src, b._impl.uuid, "current" if c.key == current else "", f"Send the robot to {c.title}", reveal)
            )
        if cards:
            body = f'<div class="tng-gallery" id="tng-gallery">{"".join(cards)}</div>'
        else:
            body = (
                '<div class="tng-empty" id="tng-gallery">No goal snapshots yet: mark one while recording (Teach → Mark goal), '
                "pick a frame of a trajectory below, or upload a picture.</div>"
            )
        self.gallery.content = body
        self._update_hidden_css()

    def _rebuild_strips(self, strips: dict[str, list[Frame]]) -> None:
        names = tuple(strips)
        gui = self.studio.server.gui
        if names != self._strip_names:
            for st in self._strips.values():
                st.slider.remove()
                st.html.remove()
                for b in st.buttons:
                    b.remove()
            self._strips = {}
            self._strips_empty.content = (
                "" if names else '<div class="tng-empty">No recorded trajectories yet: teach one in the Teach tab.</div>'
            )
            with self._strips_folder:
                for name in names:
                    frames = strips[name]
                    distances = np.array([f.odom_distance for f in frames])
                    length = float(distances[-1]) if len(distances) else 0.0
                    slider = gui.add_slider(
                        f"{name} (m along)", min=0.0, max=max(round(length, 1), 0.5), step=0.5, initial_value=round(length / 2 * 2) / 2
                    )
                    strip_html = gui.add_html("")
                    buttons = [gui.add_button(f"go: {name} strip {k}") for k in range(len(STRIP_OFFSETS_M))]
                    st = _Strip(name, frames, distances, slider, strip_html, buttons, [None] * len(STRIP_OFFSETS_M))
                    for k, b in enumerate(buttons):
                        b.on_click(guarded("Navigate")(self._strip_handler(st, k)))
                    slider.on_update(guarded(f"{name} (m along)")(self._slider_handler(st)))
                    self._strips[name] = st
            self._strip_names = names
        else:
            for name, st in self._strips.items():
                st.frames = strips[name]
                st.distances = np.array([f.odom_distance for f in st.frames])
                if len(st.distances):
                    st.slider.max = max(round(float(st.distances[-1]), 1), 0.5)
        for st in self._strips.values():
            self._draw_strip(st)
        self._update_hidden_css()

    def _slider_handler(self, st: _Strip) -> Callable[[viser.GuiEvent[Any]], None]:
        def moved(event: viser.GuiEvent[Any]) -> None:
            self._draw_strip(st)

        return moved

    def _draw_strip(self, st: _Strip) -> None:
        if not st.frames:
            return
        at = float(st.slider.value)
        reveal = self.stop_btn._impl.uuid
        cards = []
        for k, off in enumerate(STRIP_OFFSETS_M):
            want = at + off
            if want < st.distances[0] - 0.25 or want > st.distances[-1] + 0.25:
                st.shown[k] = None
                continue
            i = int(np.argmin(np.abs(st.distances - want)))
            f = st.frames[i]
            st.shown[k] = f
            title = f"{st.name} {f.odom_distance:.1f} m"
            tip = f"Send the robot to {st.name} at {f.odom_distance:.1f} m (frame {f.seq} of its first pass)"
            src = b64_file(self.studio.store.root / f.image)
            cards.append(card_html(f"frame:{f.id}", title, src, st.buttons[k]._impl.uuid, "center" if off == 0 else "", tip, reveal))
        st.html.content = f'<div class="tng-gallery tng-strip" data-trajectory="{html.escape(st.name)}">{"".join(cards)}</div>'

    def _update_hidden_css(self) -> None:
        uuids = [b._impl.uuid for b in self._goal_buttons]
        for st in self._strips.values():
            uuids += [b._impl.uuid for b in st.buttons]
        self._gallery_css.content = hide_buttons_css(uuids)

    def _go_handler(self, choice: GoalChoice) -> Callable[[viser.GuiEvent[viser.GuiButtonHandle]], None]:
        def go(event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
            self.navigate_to(choice, event.client_id, event.client)

        return go

    def _strip_handler(self, st: _Strip, k: int) -> Callable[[viser.GuiEvent[viser.GuiButtonHandle]], None]:
        def go(event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
            f = st.shown[k]
            if f is None:
                raise UsageError(f"{st.name} (m along): no recorded frame there; move the slider onto the recorded route")
            title = f"frame recorded at {f.odom_distance:.1f} m along {st.name}"
            self.navigate_to(GoalChoice(f"frame:{f.id}", title, f.image), event.client_id, event.client)

        return go

    def _uploaded(self, event: viser.GuiEvent[viser.GuiUploadButtonHandle]) -> None:
        f = event.target.value
        image, note = read_upload(f.name, f.content, (self._camera.width, self._camera.height))
        with self._lock:
            self._upload_count += 1
            choice = GoalChoice(f"upload:{self._upload_count}", f"upload {f.name}", None, image)
            self._uploads = [choice, *self._uploads][:MAX_UPLOADS]
        with self._rebuilding:
            self._rebuild_goal_buttons()
        notify(event.client, "Goal image uploaded", f"{f.name} ({note}): sending the robot there", "blue", 5)
        self.navigate_to(choice, event.client_id, event.client)

    # ---- navigating -------------------------------------------------------------------------

    def navigate_to(self, choice: GoalChoice, client_id: int | None, client: viser.ClientHandle | None) -> None:
        """Send the robot to ``choice``: load the models and place the goal on the worker thread,
        then install the navigator as the sim loop's autopilot."""
        if client_id is None:
            return
        if not self.studio.lock.acquire(client_id):
            raise UsageError(
                f"Navigate: client {self.studio.lock.holder} is driving; press 'Take over driving' to send the robot from this browser"
            )
        if self.loop.state.recording is not None:
            raise UsageError(
                f"Navigate: a pass of {self.loop.state.recording} is being recorded; stop it first (Teach → Stop pass) "
                "so the navigator's driving does not become a demonstration"
            )
        kind = str(self.controller.value)
        self._end("stopped: a new goal was chosen", quiet=True)
        with self._lock:
            self._generation += 1
            generation = self._generation
            self._preparing = f"Preparing: {choice.title}"
        self._draw_status(force=True)
        self._worker.submit(self._prepare, choice, kind, generation, client_id, client)

    def _prepare(self, choice: GoalChoice, kind: str, generation: int, client_id: int, client: viser.ClientHandle | None) -> None:
        from tng_studio.navigation.bundle import NavigationError
        from tng_studio.navigation.navigator import Navigator

        note = None
        try:
            if client is not None:
                loading = "" if self._cache.cached(kind) else f"Loading the navigation models ({kind}) — a few seconds…"
                note = client.add_notification(
                    "Navigate", loading or f"Placing the goal: {choice.title}…", loading=True, with_close_button=False
                )
            models = self._cache.get(kind)
            if self._cache.last_load_s is not None:
                untrained = f"; not trained yet: {html.escape(', '.join(models.missing))}" if models.missing else ""
                self._models_note = (
                    f'<div class="sub">models: {kind}, {len(models.controllers)} vertices, {len(models.edges)} edges '
                    f"(loaded in {self._cache.last_load_s:.1f} s){untrained}</div>"
                )
            if note is not None:
                note.body = f"Placing the goal: {choice.title}…"
            with self._lock:
                if generation != self._generation:
                    return
            image = choice.load(self._cache.store)
            started = time.perf_counter()
            goal = models.goal(image)
            refused = models.needs(goal.vertex)
            if refused is not None:
                raise NavigationError(f"{refused}. Not trained yet: {', '.join(models.missing)}")
            log.info("goal placed in %.1f s: %s", time.perf_counter() - started, goal.describe())
            with self._lock:
                if generation != self._generation:
                    return
                session = NavSession(Navigator(models, goal, camera=self._camera), goal, choice, client_id, 1.0 / self.loop.control_hz)
                self._session = session
                self._preparing = ""
                self._last_highlight = None
            self.loop.set_autopilot(session, source="navigator")
            self.studio.panels["live"].overlay = lambda image: draw_overlay(image, session.snapshot())  # type: ignore[attr-defined]
            _settle(note, "Navigating", f"{goal.describe()}; press Stop navigating to stop", "green", 6)
            note = None
        except TngError as exc:
            self._failed(generation, note, str(exc))
            note = None
        except Exception as exc:
            log.exception("preparing the navigation failed")
            self._failed(generation, note, f"internal error: {type(exc).__name__}: {exc} (see the server log)")
            note = None
        finally:
            _settle(note, "Navigate", f"{choice.title}: replaced by the goal chosen after it", "gray", 3)
            self._draw_status(force=True)
            self._draw_gallery()

    def _failed(self, generation: int, note: viser.NotificationHandle | None, message: str) -> None:
        with self._lock:
            if generation == self._generation:
                self._preparing = ""
        said = in_studio_words(message)
        self.train_missing_btn.visible = "Train what navigation needs" in said
        _settle(note, "Navigate: goal refused", said, "red", 20)

    def _open_map(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        graph = self.studio.panels.get("Graph")
        graph_map = getattr(graph, "map", None)
        if graph_map is None:
            raise UsageError("Show the plan on the graph map: this studio has no Graph tab")
        graph_map.open()

    def _train_missing(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        train = self.studio.panels.get("Train")
        if train is None:
            raise UsageError("Train what navigation needs: this studio has no Train tab")
        train.train_needed(event.client)  # type: ignore[attr-defined]
        self.train_missing_btn.visible = False

    def _end(self, reason: str, quiet: bool = False) -> None:
        """Stop the current session (if any) and any goal being prepared."""
        with self._lock:
            self._generation += 1
            self._preparing = ""
            session = self._session
        if session is not None and not session.snapshot().outcome:
            session.stop(reason)
            self.loop.clear_autopilot(session)
        self.loop.stop_driving()
        if not quiet:
            self._draw_status(force=True)

    def _stop_clicked(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        s = self._session
        if (s is None or s.snapshot().outcome) and not self._preparing:
            raise UsageError("Stop navigating: the robot is not navigating")
        self._end(f"stopped by client {event.client_id}")
        notify(event.client, "Navigation stopped", "the robot stopped; click a goal image to go again", "gray", 4)

    def _hand_back(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        s = self._session
        if s is None or s.snapshot().outcome:
            raise UsageError("Hand back: the robot is not navigating; click a goal image to send it somewhere")
        if not self.loop.taken_over:
            raise UsageError("Hand back: the navigator is driving already (drive keys or buttons take over from it)")
        if event.client_id is not None and not self.studio.lock.acquire(event.client_id):
            raise UsageError(f"Hand back: client {self.studio.lock.holder} is driving; only they can hand back")
        self.loop.hand_back()
        notify(event.client, "Handed back", "the navigator drives again", "green", 3)

    # ---- refresh ----------------------------------------------------------------------------

    def tick(self) -> None:
        s = self._session
        snap = s.snapshot() if s is not None else None
        if s is not None and snap is not None and snap.outcome and self.loop.autopilot is s:
            self.loop.clear_autopilot(s)
        running = snap is not None and not snap.outcome
        live = self.studio.panels.get("live")
        if not running and live is not None and getattr(live, "overlay", None) is not None:
            live.overlay = None  # type: ignore[attr-defined]
        _set_disabled(self.stop_btn, not (running or bool(self._preparing)))
        _set_disabled(self.hand_back_btn, not (running and self.loop.taken_over != ""))
        if s is not None and snap is not None and snap.outcome and self._announced is not s:
            self._announced = s
            client = self.studio.server.get_clients().get(s.client_id) if s.client_id is not None else None
            if snap.outcome == "arrived":
                self.last_arrival = f"{s.choice.title}: PA {snap.pa:.1f}% in {snap.total_s:.1f} s"
                notify(client, "Arrived", self.last_arrival, "green", 8)
            elif not snap.outcome.startswith("stopped by") and not snap.outcome.startswith("stopped: a new goal"):
                notify(client, "Navigation ended", snap.outcome, "orange", 10)
            self._draw_gallery()
        self._draw_status()
        self._draw_diagram()

    def _draw_status(self, force: bool = False) -> None:
        s = self._session
        snap = s.snapshot() if s is not None else None
        title = s.choice.title if s is not None else ""
        with self._lock:
            preparing = self._preparing
        goal_at = (s.goal.vertex, float(s.goal.at_m)) if s is not None else None
        text = status_html(None if preparing else snap, title, preparing, self._models_note, goal_at)
        if text == self._last_status and not force:
            return
        self._last_status = text
        self.status.content = text

    def _draw_diagram(self, force: bool = False) -> None:
        s = self._session
        snap = s.snapshot() if s is not None else None
        e = snap.event if snap is not None and not snap.outcome else None
        arrived = snap is not None and snap.outcome == "arrived" and snap.event is not None
        active = e.vertex if e is not None else (snap.event.vertex if arrived and snap is not None else None)
        plan = tuple(e.plan) if e is not None else ()
        legs = tuple((leg.vertex, round(leg.from_m, 1), round(leg.to_m, 1)) for leg in snap.legs) if e is not None and snap else ()
        goal = (s.goal.vertex, round(s.goal.at_m, 1)) if s is not None and (e is not None or arrived) else None
        key = (active, plan, legs, goal)
        if key == self._last_highlight and not force:
            return
        self._last_highlight = key
        view = self._graph_view
        if view is not None:
            svg = diagram_svg(view, None, height=220, active=active, plan=plan, svg_id="tng-nav-graph-svg")  # its own ids
            self.diagram.content = f'<div class="tng-graph" id="tng-nav-graph">{svg}</div>'
        graph = self.studio.panels.get("Graph")
        if graph is not None and hasattr(graph, "set_navigation"):
            graph.set_navigation(active, plan)
        self._draw_3d(active, legs, goal)

    def _draw_3d(self, active: str | None, legs: tuple[tuple[str, float, float], ...], goal: tuple[str, float] | None) -> None:
        scene = self.studio.server.scene
        scene.remove_by_name("/nav")
        view = self._graph_view
        if active is not None and view is not None:
            anchor = next((view.marker(v) for v in view.vertices if v.name == active), None)
            if anchor is not None:
                scene.add_icosphere("/nav/active", radius=0.8, color=hex_rgb(PLAN_COLOR), opacity=0.45, position=(*anchor, MARKER_Z))
                text = f"navigating on {active}" if legs else f"arrived on {active}"
                scene.add_label("/nav/active/label", text, position=(0.0, 0.0, 1.2))
        segments = []
        for vertex, a, b in legs:
            points = self._track(vertex, a, b)
            if len(points) >= 2:
                p = np.array([(x, y, NAV_Z) for x, y in points], np.float32)
                seg = np.stack([p[:-1], p[1:]], axis=1)
                segments.append(seg[np.linalg.norm(seg[:, 1, :2] - seg[:, 0, :2], axis=1) < 1.5])
        if segments:
            scene.add_line_segments("/nav/plan", np.concatenate(segments), colors=hex_rgb(PLAN_COLOR), thickness=0.22)
        if goal is not None:
            xy = self._track_point(*goal)
            if xy is not None:
                scene.add_icosphere("/nav/goal", radius=0.35, color=(47, 158, 68), position=(*xy, 0.6))
                scene.add_label("/nav/goal/label", "goal", position=(0.0, 0.0, 0.6))

    def _track(self, vertex: str, a: float, b: float) -> list[tuple[float, float]]:
        """Display positions (recorded ground truth) along ``vertex`` from ``a`` to ``b`` odometry
        metres (wrapping past the end of a loop)."""
        track = self._tracks.get(vertex)
        if track is None:
            return []
        dist, xy = track
        if b >= a:
            keep = (dist >= a) & (dist <= b)
            return [tuple(p) for p in xy[keep][::2]]
        return [tuple(p) for p in np.concatenate([xy[dist >= a], xy[dist <= b]])[::2]]

    def _track_point(self, vertex: str, at: float) -> tuple[float, float] | None:
        track = self._tracks.get(vertex)
        if track is None or not len(track[0]):
            return None
        i = int(np.argmin(np.abs(track[0] - at)))
        return (float(track[1][i][0]), float(track[1][i][1]))

    def close(self) -> None:
        self._end("stopped: the studio closed", quiet=True)
        self._worker.shutdown(wait=False, cancel_futures=True)
        self._cache.close()
        with self._lock:
            self._reader.close()


__all__ = ["NavigatePanel"]
