"""The teaching service: the one loop that drives the simulator while a trajectory is taught and
writes what the robot sees into the project (the CLI's recorder and the studio's simulator thread).

Operations: start and stop a pass of a (new or existing) trajectory, record steps, mark an
intersection toward another trajectory, mark a goal, undo the last mark and redo it, discard a pass.

A pass keeps a frame only once the robot has moved or turned a little since the last one it kept
(:data:`KEEP_MOVE_M`, :data:`KEEP_TURN`): standing still records nothing.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from sim.geometry import wrap_angle
from sim.robot import Command, Observation
from sim.sim import Sim
from tng_studio.errors import StoreError, TngError
from tng_studio.store import Driver, Frame, MarkChange, Pass, ProjectStore, Snapshot, SnapshotKind

SNAPSHOT_FRAMES = 3  # images per mark
SNAPSHOT_SPACING = 3  # frames between them (0.2 m apart at 0.7 m/s, 10 Hz)
TRACK_M = 0.1  # odometry kept between passes: a point every this many metres
TRACK_TURN = math.radians(2)  # or this much turning
TRACK_IMAGE_M = 0.5  # and the camera's view every this many metres (it ties the drive to the passes it follows)
# A frame is kept only once the robot has moved KEEP_MOVE_M or turned KEEP_TURN (wheel odometry)
# since the last frame the pass kept. A robot standing still sees one view: its frames would repeat
# one image with a zero command (which training leaves out anyway) or, pushing against an
# obstacle, with a command that does nothing, and fill the project with copies. The thresholds are
# half of what one 10 Hz control step covers at the studio's slowest settings (0.1 m/s, 0.2 rad/s),
# so driving at any speed keeps every frame, and far above the odometry's drift at rest.
KEEP_MOVE_M = 0.005
KEEP_TURN = 0.01  # radians (0.57 degrees)


class TeachError(TngError):
    """A teaching operation is not possible now (e.g. marking with no pass being recorded)."""


@dataclass
class _Recording:
    pass_: Pass
    odom0: tuple[float, float, float, float]  # odometry at the pass start
    t0: float
    frames: int = 0
    kept: tuple[float, float] | None = None  # (distance, theta) of the last kept frame, relative to the pass start


@dataclass(frozen=True)
class _MarkRequest:
    """A mark as it was asked for, to make it again (redo)."""

    kind: SnapshotKind
    trajectory_id: int
    frames: tuple[Frame, ...]
    target_id: int | None
    turn: float | None
    entry_m: float | None
    marked_by: str
    label: str


@dataclass(frozen=True)
class UndoneMark:
    """What :meth:`TeachingService.undo_last_mark` took back: the snapshot, and the edge
    (source, target names) when the mark had created it and it went with it."""

    snapshot: Snapshot
    removed_edge: tuple[str, str] | None


@dataclass(frozen=True)
class RedoneMark:
    """What :meth:`TeachingService.redo_mark` made again: the snapshot and, for an intersection,
    its edge (source, target names)."""

    snapshot: Snapshot
    edge: tuple[str, str] | None


class TeachingService:
    """Drives ``sim`` and records into ``store``. Not thread-safe: one owner calls it."""

    def __init__(self, store: ProjectStore, sim: Sim) -> None:
        self.store, self.sim = store, sim
        self._recording: _Recording | None = None
        self._recent: deque[Frame] = deque(maxlen=SNAPSHOT_FRAMES * SNAPSHOT_SPACING)
        self._marks: list[tuple[_MarkRequest, MarkChange]] = []  # marks made in this session, for undo
        self._undone: list[_MarkRequest] = []  # marks undone, for redo (a new mark clears it)
        self.last_observation: Observation | None = None
        self._tracked: tuple[str, float, float] | None = None  # the last odometry track point: (frame, distance, theta)
        self._track_seen: tuple[str, float] | None = None  # the last one kept with its image: (frame, distance)

    # ---- passes ----------------------------------------------------------------------------

    @property
    def recording(self) -> Pass | None:
        return self._recording.pass_ if self._recording else None

    def start_pass(
        self,
        trajectory: str,
        driver: Driver = "operator",
        route: str | None = None,
        seed: int | None = None,
        variation: str = "none",
    ) -> Pass:
        """Start recording a pass of ``trajectory``, creating the trajectory if it is new."""
        if self._recording:
            raise TeachError(f"already recording pass {self._recording.pass_.number} of trajectory {self._current_name()}; stop it first")
        names = {t.name for t in self.store.trajectories()}
        if trajectory not in names:
            self.store.add_trajectory(trajectory, world=self.sim.world.name, route=route)
        obs = self.last_observation
        o = obs.odometry if obs else None
        where = (self.sim.odometry_frame, o.x, o.y, o.theta, o.distance) if o and self.sim.odometry_frame else None
        p = self.store.start_pass(trajectory, driver, seed=seed, variation=variation, odometry=where)
        self._recording = _Recording(p, (o.x, o.y, o.theta, o.distance) if o else (0.0, 0.0, 0.0, 0.0), obs.t if obs else 0.0)
        self._recent.clear()
        return p

    def resume_pass(self, pass_id: int) -> Pass:
        """Continue an interrupted pass (one left 'recording' by a crash, or marked interrupted):
        frames are appended after its last one, odometry distance continuing from there."""
        if self._recording:
            raise TeachError("already recording; stop the current pass first")
        p = self.store.get_pass(pass_id)
        if p.status not in ("recording", "interrupted"):
            raise TeachError(
                f"pass {p.number} of {self.store.trajectory(p.trajectory_id).name} is {p.status}; only an interrupted pass can be resumed"
            )
        p = self.store.claim_pass(pass_id)
        frames = self.store.frames(pass_id)
        last_t = frames[-1].t if frames else 0.0
        obs = self.last_observation
        o = obs.odometry if obs else None
        dist0 = (o.distance if o else 0.0) - (frames[-1].odom_distance if frames else 0.0)
        self._recording = _Recording(
            p,
            (o.x, o.y, o.theta, dist0) if o else (0.0, 0.0, 0.0, dist0),
            (obs.t if obs else 0.0) - last_t - self.sim.dt,
        )
        self._recent.clear()
        return p

    def stop_pass(self) -> Pass:
        rec = self._require_recording("stop a pass")
        done = self.store.finish_pass(rec.pass_.id)  # a refused pass stays recording: drive on, or discard it
        self._recording = None
        return done

    def abandon_pass(self) -> None:
        """Stop recording without finishing: the pass stays as recorded, to resume or discard later."""
        self._recording = None

    def discard_pass(self) -> Pass:
        """Throw away the pass being recorded (or, if none, the last complete one)."""
        if self._recording:
            pid = self._recording.pass_.id
            self._recording = None
        else:
            passes = self.store.passes()
            if not passes:
                raise TeachError("nothing to discard: no pass has been recorded")
            pid = passes[-1].id
        result = self.store.discard_pass(pid)
        self._marks = [m for m in self._marks if self._snapshot_exists(m[1].snapshot_id)]
        self._undone = [m for m in self._undone if all(f.pass_id != pid for f in m.frames)]
        return result

    # ---- the loop --------------------------------------------------------------------------

    def step(self, command: Command, driver: Driver = "operator", label: Command | None = None) -> Observation:
        """Apply ``command`` for one control period. If a pass is running, the frame the driver saw
        when choosing it is recorded with it (or with ``label``: DAgger executes the learner's
        command but keeps the expert's)."""
        if self._recording and self.last_observation is not None:
            self._record(self.last_observation, label or command, driver)
        obs = self.sim.step(command)
        self.last_observation = obs
        if not self._recording:
            self._track(obs)
        return obs

    def _track(self, obs: Observation) -> None:
        """Keep the odometry between passes, every :data:`TRACK_M` or :data:`TRACK_TURN`: it relates
        where one pass ended to where the next began (``graph propose`` maps the passes with it)."""
        o, frame = obs.odometry, self.sim.odometry_frame
        last = self._tracked
        if last is not None and last[0] == frame and o.distance - last[1] < TRACK_M and abs(wrap_angle(o.theta - last[2])) < TRACK_TURN:
            return
        seen = self._track_seen
        keep = obs.image.size > 0 and (seen is None or seen[0] != frame or o.distance - seen[1] >= TRACK_IMAGE_M)
        truth = self.sim.pose
        self.store.add_track_point(frame, (o.x, o.y, o.theta, o.distance), obs.image if keep else None, (truth.x, truth.y, truth.theta))
        self._tracked = (frame, o.distance, o.theta)
        if keep:
            self._track_seen = (frame, o.distance)

    def _record(self, obs: Observation, command: Command, driver: Driver) -> Frame | None:
        """Write ``obs`` (the robot's current view; the simulator is still at its pose), unless the
        robot has not moved or turned since the last kept frame (:data:`KEEP_MOVE_M`); None then."""
        rec = self._recording
        assert rec is not None
        ox, oy, oth, od = rec.odom0
        o = obs.odometry
        # Odometry relative to the pass start: a pass is its own frame of reference.
        c, s = math.cos(-oth), math.sin(-oth)
        dx, dy = o.x - ox, o.y - oy
        rel = (c * dx - s * dy, s * dx + c * dy, wrap_angle(o.theta - oth), o.distance - od)
        if rec.kept is not None and rel[3] - rec.kept[0] < KEEP_MOVE_M and abs(wrap_angle(rel[2] - rec.kept[1])) < KEEP_TURN:
            return None
        truth = self.sim.pose
        frame = self.store.add_frame(
            rec.pass_.id, obs.image, obs.t - rec.t0, command.v, command.w, rel, driver, (truth.x, truth.y, truth.theta)
        )
        rec.frames += 1
        rec.kept = (rel[3], rel[2])
        self._recent.append(frame)
        return frame

    # ---- marks -----------------------------------------------------------------------------

    def mark_intersection(
        self, target: str, turn: float | None = None, entry_m: float | None = None, marked_by: str = "operator"
    ) -> Snapshot:
        """Here, on the trajectory being recorded, ``target`` can be entered: snapshot the last few
        frames for the edge current -> target, created if missing, with the ``turn`` onto the target
        (radians, left positive) and where it enters it (``entry_m``; by default where the target
        marked this crossing back), in one transaction (:meth:`ProjectStore.add_mark`)."""
        rec = self._require_recording("mark an intersection")
        frames = self._snapshot_frames()
        target_id = self.store.trajectory(target).id  # a clear error if the target does not exist
        request = _MarkRequest("intersection", rec.pass_.trajectory_id, tuple(frames), target_id, turn, entry_m, marked_by, "")
        snap = self._mark(request)
        self._undone.clear()  # a new mark: what was undone before it is not redone over it
        return snap

    def mark_goal(self, label: str = "", marked_by: str = "operator") -> Snapshot:
        rec = self._require_recording("mark a goal")
        request = _MarkRequest("goal", rec.pass_.trajectory_id, tuple(self._snapshot_frames()), None, None, None, marked_by, label)
        snap = self._mark(request)
        self._undone.clear()
        return snap

    def _mark(self, request: _MarkRequest) -> Snapshot:
        snap, change = self.store.add_mark(
            request.kind,
            request.trajectory_id,
            request.frames,
            edge_to=request.target_id,
            turn=request.turn,
            entry_m=request.entry_m,
            marked_by=request.marked_by,
            label=request.label,
        )
        self._marks.append((request, change))
        return snap

    def undo_last_mark(self) -> UndoneMark | None:
        """Take back the most recent mark of this session whole (its snapshot, the edge it created,
        what it filled in on edges: :meth:`ProjectStore.undo_mark`); None if there is none."""
        while self._marks:
            request, change = self._marks.pop()
            if not self._snapshot_exists(change.snapshot_id):
                continue  # its pass was discarded, or its edge removed, meanwhile
            snap = self.store.snapshot(change.snapshot_id)
            self.store.undo_mark(change)
            self._undone.append(request)
            removed = None
            if change.edge_created and change.edge_id is not None and not self._edge_exists(change.edge_id):
                removed = self._names(request)
            return UndoneMark(snap, removed)
        return None

    def redo_mark(self) -> RedoneMark | None:
        """Make the most recently undone mark again, as it was; None if nothing was undone."""
        if not self._undone:
            return None
        request = self._undone[-1]
        try:
            snap = self._mark(request)
        except StoreError as exc:
            self._undone.pop()
            raise TeachError(f"cannot redo the {request.kind} mark: {exc}") from exc
        self._undone.pop()
        return RedoneMark(snap, self._names(request) if request.target_id is not None else None)

    def _names(self, request: _MarkRequest) -> tuple[str, str]:
        """(source, target) trajectory names of an intersection mark, as they are called now."""
        assert request.target_id is not None
        return self.store.trajectory(request.trajectory_id).name, self.store.trajectory(request.target_id).name

    @property
    def can_undo(self) -> bool:
        return bool(self._marks)

    @property
    def can_redo(self) -> bool:
        return bool(self._undone)

    def _snapshot_frames(self) -> list[Frame]:
        recent = list(self._recent)
        if not recent:
            raise TeachError("no frame recorded yet in this pass; drive a little before marking")
        picked = recent[::-1][::SNAPSHOT_SPACING][:SNAPSHOT_FRAMES]
        return picked[::-1]

    def _snapshot_exists(self, sid: int) -> bool:
        return bool(self.store.db.execute("SELECT 1 FROM snapshots WHERE id = ?", [sid]).fetchone())

    def _edge_exists(self, edge_id: int) -> bool:
        return bool(self.store.db.execute("SELECT 1 FROM edges WHERE id = ?", [edge_id]).fetchone())

    def _require_recording(self, what: str) -> _Recording:
        if not self._recording:
            raise TeachError(f"cannot {what}: no pass is being recorded; start a pass first")
        return self._recording

    def _current_name(self) -> str:
        return self.store.trajectory(self._recording.pass_.trajectory_id).name if self._recording else ""
