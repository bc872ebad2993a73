"""The Teach tab: drive (hold buttons, keys), record passes, mark intersections and goals, manage
trajectories, put the robot somewhere; and the recorded paths in the 3D view."""

from __future__ import annotations

import html
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, cast

import viser

from sim.geometry import Polyline
from sim.robot import Command
from sim.world import Pose2D
from tng_studio.errors import UsageError
from tng_studio.store import TRAJECTORY_NAME_RE, Edge, ProjectStore, Snapshot
from tng_studio.studio.callbacks import guarded, notify, set_value
from tng_studio.teach import TeachingService

if TYPE_CHECKING:
    from tng_studio.studio.server import Studio

# A dropdown never changes its value on its own: one whose options come from the project starts
# at a placeholder, keeps what the operator chose while it is an option, and falls back to the
# placeholder (never to another trajectory) when it goes; an action with the placeholder is refused.
NEW = "(new trajectory)"
CHOOSE = "(choose a trajectory)"
COUNTS_HZ = 2.0  # the trajectories table is rebuilt this often (sent only when it changed: the live counts while recording)
BUTTON_HOLD_S = 0.3  # watchdog: a held button repeats every 0.1 s; a lost release stops within this
KEY_HOLD_S = 0.6  # a held key repeats only after the OS's repeat delay (about 0.5 s)
HOLD_HZ = 10.0
PATH_EVERY = 3  # draw every third recorded frame of a pass
# How the robot turns from the trajectory being recorded onto the one an intersection leads to
# (radians, left positive). The navigator turns in place by it at a crossing (over 30 degrees);
# without it an operator-marked edge is treated as running alongside (no turn).
TURNS = {"straight on / alongside": 0.0, "left (90°)": math.pi / 2, "right (90°)": -math.pi / 2, "back (180°)": math.pi}


@dataclass(frozen=True)
class DriveKey:
    """A driving key and button: ``v``/``w`` are multiples of the speed and turn-rate settings."""

    key: str
    label: str
    v: float
    w: float
    icon: Any


# The ROS teleop_twist_keyboard layout (keys that do not move viser's 3D camera), on a 3x3 grid.
DRIVE_KEYS = (
    DriveKey("U", "Arc left", 1.0, 0.5, viser.Icon.ARROW_UP_LEFT),
    DriveKey("I", "Forward", 1.0, 0.0, viser.Icon.ARROW_UP),
    DriveKey("O", "Arc right", 1.0, -0.5, viser.Icon.ARROW_UP_RIGHT),
    DriveKey("J", "Left", 0.0, 1.0, viser.Icon.ROTATE_2),
    DriveKey("K", "Stop", 0.0, 0.0, viser.Icon.HAND_STOP),
    DriveKey("L", "Right", 0.0, -1.0, viser.Icon.ROTATE_CLOCKWISE_2),
    DriveKey(",", "Back", -1.0, 0.0, viser.Icon.ARROW_DOWN),
)


def _grid_css(uuids: list[str]) -> str:
    """Lay the drive buttons out three to a row like the keys (their wrappers are full-width blocks
    by default); the last one (Back, key ',') sits under the middle one."""
    sel = ", ".join(f"div:has(> button[id='{u}'])" for u in uuids)
    cell = "display: inline-block; width: 33.3%; margin: 0 !important; padding: 0 0.2em 0.4em 0.2em !important;"
    return f"<style>{sel} {{ {cell} }} div:has(> button[id='{uuids[-1]}']) {{ margin-left: 33.3% !important; }}</style>"


class TeachPanel:
    def __init__(self, studio: Studio) -> None:
        self.studio = studio
        self.loop = studio.loop
        gui = studio.server.gui
        self._lock = threading.Lock()
        self._warned: dict[int, float] = {}
        self._live_path: list[tuple[float, float]] = []
        self._live_color = "#333333"
        self._last_live_draw = 0.0
        self._names: list[str] = []
        self._counts: dict[str, dict[str, int]] = {}
        self._recording_name: str | None = None  # the trajectory the service was recording at the last refresh
        self._last_counts = 0.0

        with gui.add_folder("Drive"):
            buttons = []
            for dk in DRIVE_KEYS:
                b = gui.add_button(f"{dk.label} {dk.key.lower()}", icon=dk.icon, color="red" if dk.key == "K" else None)
                self._wire_button(b, dk)
                buttons.append(b)
                cmd = gui.add_command(f"Drive: {dk.label}", hotkey=cast(Any, dk.key), description=f"key {dk.key.lower()}")
                cmd.on_trigger(self._key_handler(dk))
            gui.add_html(_grid_css([b._impl.uuid for b in buttons]))
            self.speed = gui.add_slider("Speed (m/s)", min=0.1, max=1.0, step=0.05, initial_value=0.5)
            self.turn = gui.add_slider("Turn rate (rad/s)", min=0.2, max=2.0, step=0.1, initial_value=0.8)

        with gui.add_folder("Record"):
            self.trajectory = gui.add_dropdown("Trajectory", (NEW,), initial_value=NEW)
            self.new_name = gui.add_text("New trajectory name", initial_value="")
            self.start_btn = gui.add_button("Start pass", icon=viser.Icon.PLAYER_RECORD, color="red")
            self.stop_btn = gui.add_button("Stop pass", icon=viser.Icon.PLAYER_STOP)
            self.discard_btn = gui.add_button("Discard pass…", icon=viser.Icon.TRASH, color="gray")
            self.target = gui.add_dropdown(
                "Intersection toward",
                (CHOOSE,),
                initial_value=CHOOSE,
                hint="The other trajectory the robot can turn onto here (the edge of the graph this mark creates)",
            )
            self.turn_onto = gui.add_dropdown("Turn onto it", tuple(TURNS), initial_value=next(iter(TURNS)))
            self.mark_btn = gui.add_button("Mark intersection", icon=viser.Icon.ARROWS_SPLIT)
            self.goal_label = gui.add_text("Goal label", initial_value="")
            self.goal_btn = gui.add_button("Mark goal", icon=viser.Icon.FLAG)
            self.undo_btn = gui.add_button(
                "Undo last mark", icon=viser.Icon.ARROW_BACK_UP, color="gray", hint="Takes the whole mark back, with the edge it created"
            )
            self.redo_btn = gui.add_button("Redo mark", icon=viser.Icon.ARROW_FORWARD_UP, color="gray", hint="Makes the undone mark again")
            self.counts = gui.add_html("")
        with gui.add_folder("Trajectories", expand_by_default=False):
            self.manage = gui.add_dropdown("Trajectory to edit", (CHOOSE,), initial_value=CHOOSE)
            self.rename_to = gui.add_text("Rename to", initial_value="")
            self.rename_btn = gui.add_button("Rename", icon=viser.Icon.PENCIL)
            self.delete_btn = gui.add_button("Delete…", icon=viser.Icon.TRASH, color="red")
        with gui.add_folder("Robot", expand_by_default=False):
            starts = [s.name for s in studio.world.starts] + [f"route {r.name}" for r in studio.world.routes]
            self.start_pose = gui.add_dropdown("Start pose", tuple(starts), initial_value=starts[0])
            self.reset_btn = gui.add_button("Put the robot there", icon=viser.Icon.MAP_PIN)
            self.place = gui.add_checkbox("Place robot by clicking the floor", initial_value=False)

        self.start_btn.on_click(guarded("Start pass")(self._start_pass))
        self.stop_btn.on_click(guarded("Stop pass")(self._stop_pass))
        self.discard_btn.on_click(guarded("Discard pass")(self._discard_pass))
        self.mark_btn.on_click(guarded("Mark intersection")(self._mark_intersection))
        self.goal_btn.on_click(guarded("Mark goal")(self._mark_goal))
        self.undo_btn.on_click(guarded("Undo last mark")(self._undo))
        self.redo_btn.on_click(guarded("Redo mark")(self._redo))
        self.rename_btn.on_click(guarded("Rename trajectory")(self._rename))
        self.delete_btn.on_click(guarded("Delete trajectory")(self._delete))
        self.reset_btn.on_click(guarded("Put the robot there")(self._reset))
        studio.floor.add_mode("Place robot", self.place, self._floor_click)
        self.loop.add_listener(self._collect_live_path)
        self.refresh()

    # ---- driving ------------------------------------------------------------------------

    def _command(self, dk: DriveKey) -> Command:
        return Command(dk.v * float(self.speed.value), dk.w * float(self.turn.value))

    def may_drive(self, client_id: int | None, client: viser.ClientHandle | None, quiet: bool = False) -> bool:
        """Whether ``client_id`` holds the drive lock (taking it if free); tells the client why not."""
        if client_id is None:
            return False
        if self.studio.lock.acquire(client_id):
            return True
        now = time.monotonic()
        if not quiet or now - self._warned.get(client_id, 0.0) > 3.0:
            self._warned[client_id] = now
            notify(
                client,
                "Driving",
                f"client {self.studio.lock.holder} is driving; press 'Take over driving' to drive from this browser",
                color="orange",
                seconds=5,
            )
        return False

    def _wire_button(self, button: viser.GuiButtonHandle, dk: DriveKey) -> None:
        def hold(event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
            if self.may_drive(event.client_id, event.client, quiet=True):
                if dk.key == "K":
                    self.loop.stop_driving(by=f"client {event.client_id}")
                else:
                    self.loop.drive(self._command(dk), BUTTON_HOLD_S, f"client {event.client_id}")

        def release(event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
            # A button's click arrives on release (pointer up): stop at once rather than at the watchdog.
            if self.studio.lock.holder == event.client_id:
                self.loop.stop_driving()

        button.on_hold(hold, callback_hz=HOLD_HZ)
        button.on_click(release)

    def _key_handler(self, dk: DriveKey) -> Callable[[viser.CommandEvent], None]:
        def on_key(event: viser.CommandEvent) -> None:
            if not self.may_drive(event.client_id, event.client, quiet=True):
                return
            if dk.key == "K":
                self.loop.stop_driving(by=f"client {event.client_id}")
            else:
                self.loop.drive(self._command(dk), KEY_HOLD_S, f"client {event.client_id}")

        return on_key

    def _require_driver(self, event: viser.GuiEvent[Any]) -> None:
        if not self.may_drive(event.client_id, event.client):
            raise UsageError(f"client {self.studio.lock.holder} is driving; take over driving first")

    # ---- recording ----------------------------------------------------------------------

    def _start_pass(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        self._require_driver(event)
        if self.loop.autopilot is not None:
            raise UsageError("Start pass: the robot is navigating to a goal; press Stop navigating (Navigate tab) first")
        choice = self.trajectory.value
        if choice == NEW:
            name = self.new_name.value.strip()
            if not name:
                raise UsageError(
                    "New trajectory name: is empty; type a name (1-40 letters, digits, spaces, '.', '-' or '_'), "
                    "or pick an existing trajectory under 'Trajectory'"
                )
            if not TRAJECTORY_NAME_RE.fullmatch(name):
                raise UsageError(f"New trajectory name: {name!r} is not allowed; use 1-40 letters, digits, spaces, '.', '-' or '_'")
            if name in self._names:
                raise UsageError(
                    f"New trajectory name: {name!r} already exists; pick it under 'Trajectory' to record another pass of it, "
                    "or type a different name"
                )
        else:
            typed = self.new_name.value.strip()
            if typed and typed != choice:
                raise UsageError(
                    f"New trajectory name: {typed!r} is typed, but 'Trajectory' is {choice!r}; choose '{NEW}' under 'Trajectory' "
                    f"to start {typed!r}, or clear the name to record another pass of {choice!r}"
                )
            name = choice
        p = self.loop.call(lambda s: s.start_pass(name, driver="operator"))
        set_value(self.new_name, "")
        self.studio.panels_changed()
        color = self.loop.call(lambda s: s.store.trajectory(p.trajectory_id).color)
        with self._lock:
            self._live_path, self._live_color = [], color
        notify(event.client, "Recording", f"pass {p.number} of {name}: drive along the route, then press Stop pass", "green", 5)

    def _stop_pass(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        self._require_driver(event)
        self.loop.stop_driving()
        p = self.loop.call(lambda s: s.stop_pass())
        with self._lock:
            self._live_path = []
        self.studio.scene.set_path("live", [], "#000000")
        self.studio.panels_changed()
        notify(event.client, "Pass saved", f"pass {p.number}: {p.frame_count} frames, {p.distance:.1f} m", "green", 5)

    def _discard_pass(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        self._require_driver(event)

        def what(s: TeachingService) -> str:
            if s.recording is not None:
                return f"the pass being recorded (pass {s.recording.number} of {s.store.trajectory(s.recording.trajectory_id).name})"
            passes = s.store.passes()
            if not passes:
                raise UsageError("Discard pass: nothing to discard; no pass has been recorded")
            last = passes[-1]
            return f"the last pass (pass {last.number} of {s.store.trajectory(last.trajectory_id).name}, {last.frame_count} frames)"

        description = self.loop.call(what)

        def discard() -> None:
            self.loop.stop_driving()
            p = self.loop.call(lambda s: s.discard_pass())
            with self._lock:
                self._live_path = []
            self.studio.scene.set_path("live", [], "#000000")
            self.studio.panels_changed()
            notify(event.client, "Pass discarded", f"pass {p.number} discarded with its frames and marks", "gray", 5)

        self._confirm(event.client, "Discard pass", f"Discard {description}? Its frames and marks are deleted.", "Discard", discard)

    def _mark_intersection(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        self._require_driver(event)
        target = self.target.value
        if target == CHOOSE:
            others = [n for n in self._names if n != self.loop.state.recording]
            raise UsageError(
                "Intersection toward: choose the trajectory this place leads to (nothing is chosen)"
                if others
                else "Intersection toward: there is no other trajectory yet; record the trajectory this place leads to first"
            )
        turn = TURNS[self.turn_onto.value]

        def mark(s: TeachingService) -> tuple[Snapshot, str, Edge]:
            snap = s.mark_intersection(target, turn=turn)
            src = s.store.trajectory(snap.trajectory_id).name
            return snap, src, s.store.edge(src, target)

        snap, src, edge = self.loop.call(mark)
        self.studio.panels_changed()
        kept = edge.turn if edge.turn is not None else turn
        turned = f"turn {math.degrees(kept):+.0f}°"
        if abs(kept - turn) > 1e-6:
            turned += " (kept from its first mark: remove the edge in the Graph tab to change it)"
        where = f"enters {target} at {edge.entry_m:.1f} m" if edge.entry_m is not None else f"mark {target} → {src} there too"
        text = f"edge {src} → {target}: snapshot of {len(snap.images)} frames, {turned}; {where}"
        notify(event.client, "Intersection marked", text, "green", 8)

    def _mark_goal(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        self._require_driver(event)
        label = self.goal_label.value.strip()
        snap = self.loop.call(lambda s: s.mark_goal(label=label))
        self.studio.panels_changed()
        notify(event.client, "Goal marked", f"goal snapshot {snap.id} ({len(snap.images)} frames)", "green", 5)

    def _undo(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        self._require_driver(event)
        undone = self.loop.call(lambda s: s.undo_last_mark())
        if undone is None:
            raise UsageError("Undo last mark: no mark made in this session")
        self.studio.panels_changed()
        snap = undone.snapshot
        what = f"{snap.kind} snapshot {snap.id} removed"
        if undone.removed_edge is not None:
            what += f", with the edge {undone.removed_edge[0]} → {undone.removed_edge[1]} it created"
        notify(event.client, "Mark removed", f"{what} (Redo mark makes it again)", "gray", 6)

    def _redo(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        self._require_driver(event)
        redone = self.loop.call(lambda s: s.redo_mark())
        if redone is None:
            raise UsageError("Redo mark: no mark has been undone")
        self.studio.panels_changed()
        what = f"{redone.snapshot.kind} snapshot {redone.snapshot.id}"
        if redone.edge is not None:
            what += f" of the edge {redone.edge[0]} → {redone.edge[1]}"
        notify(event.client, "Mark made again", what, "green", 5)

    # ---- trajectories -------------------------------------------------------------------

    def _rename(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        old, new = self.manage.value, self.rename_to.value.strip()
        if old == CHOOSE:
            raise UsageError("Trajectory to edit: choose the trajectory to rename")
        if not new:
            raise UsageError(f"Rename to: is empty; type the new name for {old!r}")
        if new != old and new in self._names:
            raise UsageError(f"Rename to: {new!r} is already a trajectory of this project; choose another name")
        self.loop.call(lambda s: s.store.rename_trajectory(old, new))
        set_value(self.rename_to, "")
        self.studio.panels_changed(select=new)

    def _delete(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        name = self.manage.value
        if name == CHOOSE:
            raise UsageError("Trajectory to edit: choose the trajectory to delete")

        def summary(s: TeachingService) -> str:
            if s.recording is not None and s.store.trajectory(s.recording.trajectory_id).name == name:
                raise UsageError(f"Delete: {name!r} is being recorded; stop or discard the pass first")
            c = s.store.counts()[name]
            return f"{c['passes']} complete passes, {c['frames']} frames, {c['snapshots']} snapshots"

        counts = self.loop.call(summary)

        def delete() -> None:
            self.loop.call(lambda s: s.store.delete_trajectory(name))
            self.studio.panels_changed()
            notify(event.client, "Trajectory deleted", f"{name} deleted", "gray", 5)

        self._confirm(
            event.client,
            "Delete trajectory",
            f"Delete **{name}** ({counts}) and its edges? This cannot be undone.",
            f"Delete {name}",
            delete,
        )

    def _confirm(self, client: viser.ClientHandle | None, title: str, text: str, action: str, fn: Callable[[], None]) -> None:
        if client is None:
            return
        with client.gui.add_modal(title) as modal:
            client.gui.add_markdown(text)
            yes = client.gui.add_button(action, color="red")
            no = client.gui.add_button("Cancel")

        @yes.on_click
        def _(event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
            modal.close()
            guarded(title)(lambda e: fn())(event)

        @no.on_click
        def _(event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
            modal.close()

    # ---- the robot ----------------------------------------------------------------------

    def _reset(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        self._require_driver(event)
        choice = self.start_pose.value
        world = self.studio.world
        if choice.startswith("route "):
            r = world.route(choice.removeprefix("route "))
            pose = Polyline.of(r.waypoints, r.closed).pose_at(0.0)
        else:
            pose = next(s.pose for s in world.starts if s.name == choice)
        self._teleport(pose)

    def _teleport(self, pose: Pose2D) -> None:
        def move(s: TeachingService) -> None:
            if s.recording is not None:
                raise UsageError("Place robot: a pass is being recorded; stop it first (a jump would break its odometry)")
            s.last_observation = s.sim.teleport(pose)

        self.loop.stop_driving()
        self.loop.call(move)

    def _floor_click(self, client: viser.ClientHandle, client_id: int, xy: tuple[float, float]) -> None:
        if not self.may_drive(client_id, client):
            return
        w = self.studio.world
        if not (0 <= xy[0] <= w.size[0] and 0 <= xy[1] <= w.size[1]):
            raise UsageError(f"Place robot: ({xy[0]:.1f}, {xy[1]:.1f}) m is outside the world; click on the floor")
        pose = Pose2D(xy[0], xy[1], self.loop.state.pose.theta)
        clearance = self.loop.call(lambda svc: svc.sim.clearance(pose))
        if clearance < 0.05:
            raise UsageError(f"Place robot: ({xy[0]:.1f}, {xy[1]:.1f}) m is inside a wall or furniture; click on open floor")
        self._teleport(pose)

    # ---- refresh ------------------------------------------------------------------------

    def _collect_live_path(self, frame: Any) -> None:
        if not frame.observed or self.loop.state.recording is None:
            return
        with self._lock:
            self._live_path.append(frame.pose.xy)

    def refresh(self, select: str | None = None) -> None:
        """Re-read trajectories and counts from the store, redraw the recorded paths. ``select`` (a
        renamed trajectory's new name) keeps the dropdowns on the trajectory they showed."""

        def read(s: TeachingService) -> tuple[list[str], dict[str, dict[str, int]], dict[str, Any], str | None, bool, bool]:
            store = s.store
            paths = _paths(store)
            rec = store.trajectory(s.recording.trajectory_id).name if s.recording else None
            return [t.name for t in store.trajectories()], store.counts(), paths, rec, s.can_undo, s.can_redo

        names, counts, paths, recording, can_undo, can_redo = self.loop.call(read)
        renamed = select if select in names else None
        with self._lock:
            self._names, self._counts, self._recording_name = names, counts, recording
        with self.studio.server.atomic():
            self.trajectory.options = (NEW, *names)
            set_value(self.trajectory, _kept(self.trajectory.value, (NEW, *names), renamed, NEW))
            others = [n for n in names if n != (recording or self.trajectory.value)]
            self.target.options = (CHOOSE, *others)
            set_value(self.target, _kept(self.target.value, (CHOOSE, *others), renamed, CHOOSE))
            self.manage.options = (CHOOSE, *names)
            set_value(self.manage, _kept(self.manage.value, (CHOOSE, *names), renamed, CHOOSE))
            if self.undo_btn.disabled == can_undo:  # assign only a change: each is a message to every browser
                self.undo_btn.disabled = not can_undo
            if self.redo_btn.disabled == can_redo:
                self.redo_btn.disabled = not can_redo
            self._show_counts()
        for key, (points, color) in paths.items():
            self.studio.scene.set_path(key, points, color)
        self.studio.scene.remove_paths_except({*paths, "live"})

    def _show_counts(self) -> None:
        """The trajectories table: complete passes and their frames, with the pass being recorded
        counted live (from the simulator loop's state)."""
        state = self.loop.state
        with self._lock:
            counts = {n: dict(c) for n, c in self._counts.items()}
            recording = self._recording_name
        # The loop's state lags a step behind a start or stop: live counts only while both agree.
        live = state.recording if state.recording == recording and state.recording in counts else None
        rows = []
        for n, c in counts.items():
            passes, frames = str(c["passes"]), c["frames"]
            mark = ""
            if n == live:
                passes += " + 1 recording"
                frames += state.pass_frames
                mark = ' class="tng-live"'
            rows.append(
                f'<tr data-name="{html.escape(n)}" data-frames="{frames}"{mark}><td>{html.escape(n)}</td><td>{passes}</td>'
                f"<td>{frames}</td><td>{c['snapshots']}</td></tr>"
            )
        content = (
            '<table class="tng-table" id="tng-counts"><tr><th>trajectory</th><th>passes</th><th>frames</th><th>marks</th></tr>'
            f"{''.join(rows) or '<tr><td colspan=4>no trajectories yet</td></tr>'}</table>"
        )
        if content != self.counts.content:  # each assignment is a message to every browser
            self.counts.content = content

    def tick(self) -> None:
        now = time.monotonic()
        if now - self._last_counts >= 1.0 / COUNTS_HZ:  # (a string compared: sent only when it changed)
            self._last_counts = now
            self._show_counts()
        if now - self._last_live_draw < 1.0:
            return
        self._last_live_draw = now
        with self._lock:
            points, color = list(self._live_path), self._live_color
        if len(points) >= 2:  # with the robot's pose, in one redraw of the 3D view
            self.studio.scene.flush(also=lambda: self.studio.scene.set_path("live", points, color))


def _kept(value: str, options: tuple[str, ...], renamed: str | None, placeholder: str) -> str:
    """A dropdown's value after its options changed: the renamed trajectory's new name when it showed
    the old one, else its value while that is still an option, else the placeholder."""
    if renamed is not None and value not in options:
        return renamed
    return value if value in options else placeholder


def _paths(store: ProjectStore) -> dict[str, tuple[list[tuple[float, float]], str]]:
    """Per pass (complete or recording): its true positions (metres; display only) and colour."""
    colors = {t.id: t.color for t in store.trajectories()}
    out: dict[str, tuple[list[tuple[float, float]], str]] = {}
    for p in store.passes():
        if p.status != "complete":
            continue
        points = [(f.gt_x, f.gt_y) for f in store.frames(p.id)[::PATH_EVERY] if f.gt_x is not None and f.gt_y is not None]
        out[f"pass{p.id}"] = (points, colors[p.trajectory_id])
    return out
