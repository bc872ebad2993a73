"""The teaching service: the one loop that drives the simulator while a trajectory is taught and
writes what the robot sees into the project (the CLI's recorder and the studio's simulator thread).

Operations: start and stop a pass of a (new or existing) trajectory, record steps, mark an
intersection toward another trajectory, mark a goal, undo the last mark and redo it, discard a pass.

A pass keeps a frame only once the robot has moved or turned a little since the last one it kept
(:data:`KEEP_MOVE_M`, :data:`KEEP_TURN`): standing still records nothing.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from sim.expert import Expert, HumanNoise
from sim.geometry import Polyline, wrap_angle
from sim.sim import Command, Observation, Odometry, Sim
from sim.world import Pose2D, Route, World
from tng_studio.errors import StoreError, TngError
from tng_studio.jobs import JobContext
from tng_studio.store import Driver, Frame, MarkChange, Pass, ProjectStore, Snapshot, SnapshotKind

SNAPSHOT_FRAMES = 3  # images per mark
SNAPSHOT_SPACING = 3  # frames between them (0.2 m apart at 0.7 m/s, 10 Hz)
TRACK_M = 0.1  # odometry kept between passes: a point every this many metres
TRACK_TURN = math.radians(2)  # or this much turning
LEAD_IN_M = 40.0  # record --continuous: the drive to a route's start follows the route for its last metres
TRACK_IMAGE_M = 0.5  # and the camera's view every this many metres (it ties the drive to the passes it follows)
AUTO_MARKED = "auto (simulator route geometry)"
# A frame is kept only once the robot has moved KEEP_MOVE_M or turned KEEP_TURN (wheel odometry)
# since the last frame the pass kept. A robot standing still sees one view: its frames would repeat
# one image with a zero command (which training leaves out anyway) or, pushing against an
# obstacle, with a command that does nothing, and fill the project with copies. The thresholds are
# half of what one 10 Hz control step covers at the studio's slowest settings (0.1 m/s, 0.2 rad/s),
# so driving at any speed keeps every frame, and far above the odometry's drift at rest.
KEEP_MOVE_M = 0.005
KEEP_TURN = 0.01  # radians (0.57 degrees)

# A simulated pass (the expert's, or DAgger's) is watched for progress (:class:`ProgressWatch`):
# over the last STUCK_WINDOW_S it must have been commanded at least STUCK_MIN_COMMANDED_M of wheel
# travel before it is judged (standing still, waiting or creeping on purpose is no failure), and then
# it has stopped making progress when its wheels turned less than STALL_FRACTION of what was
# commanded (blocked), or the robot moved less than SLIP_FRACTION of what its wheels turned (slipping
# against an obstacle: wheel odometry counts metres the robot never drove). A few seconds, so the
# ramp of the acceleration limits and a slow turn on the spot are never mistaken for it; a quarter,
# so a robot that moves at all, however badly, is left to its driver.
STUCK_WINDOW_S = 2.0
STUCK_MIN_COMMANDED_M = 0.3
STALL_FRACTION = 0.25
SLIP_FRACTION = 0.25
# How a stuck simulated pass ends: it is discarded with its reason logged, the expert backs out
# (unrecorded) and a new pass starts there, up to STUCK_ATTEMPTS passes per lap asked for. Not cut
# and resumed: a pass is one continuous drive whose odometry weighs the graph's edges and relates
# it to the passes around it, and once the wheels have slipped its odometry counts metres never
# driven, in every later frame; cutting frames cannot take them out. A simulated pass costs only
# compute to drive again, so discarding it loses nothing a person did. (An operator's pass is the
# operator's to keep or discard.)
STUCK_ATTEMPTS = 3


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


# ---- progress (is a simulated pass getting anywhere?) ----------------------------------------


@dataclass(frozen=True)
class _Motion:
    commanded: float  # m of wheel travel the command asks for over one step
    wheels: float  # m the wheels turned (wheel odometry)
    seen: float  # m the robot moved (the simulator's pose: the expert's truth)


class ProgressWatch:
    """Judges whether a simulated pass is getting anywhere (see :data:`STUCK_WINDOW_S`): from the
    command executed, the wheel odometry, and the motion the robot really made (the simulator's
    pose, the truth the expert drives by). Turning counts as wheel travel of the turn rate times
    half the track. Call :meth:`update` after every step; it returns why the pass is stuck, or None."""

    def __init__(self, dt: float, track: float) -> None:
        self.dt, self.half_track = dt, track / 2
        self._window: deque[_Motion] = deque(maxlen=max(1, round(STUCK_WINDOW_S / dt)))
        self._last: tuple[Odometry, Pose2D] | None = None

    def clear(self) -> None:
        """Forget the motion so far (a new pass starts)."""
        self._window.clear()
        self._last = None

    def update(self, command: Command, odometry: Odometry, pose: Pose2D) -> str | None:
        last, self._last = self._last, (odometry, pose)
        if last is None:
            return None
        o, p = last
        r = self.half_track
        self._window.append(
            _Motion(
                (abs(command.v) + abs(command.w) * r) * self.dt,
                abs(odometry.distance - o.distance) + abs(wrap_angle(odometry.theta - o.theta)) * r,
                math.dist(pose.xy, p.xy) + abs(wrap_angle(pose.theta - p.theta)) * r,
            )
        )
        if len(self._window) < (self._window.maxlen or 0):
            return None
        commanded = sum(m.commanded for m in self._window)
        wheels = sum(m.wheels for m in self._window)
        seen = sum(m.seen for m in self._window)
        if commanded < STUCK_MIN_COMMANDED_M:
            return None
        seconds = len(self._window) * self.dt
        if wheels < STALL_FRACTION * commanded:
            return f"its wheels were blocked: commanded {commanded:.2f} m of wheel travel in {seconds:.1f} s, they turned {wheels:.2f} m"
        if seen < SLIP_FRACTION * wheels:
            return f"its wheels slipped: they turned {wheels:.2f} m in {seconds:.1f} s while the robot moved {seen:.2f} m"
        return None


def back_out(service: TeachingService, expert: Expert, limit_s: float = 30.0) -> bool:
    """Let ``expert`` back the robot out of where it is stuck, recording nothing; True once it is
    clear and following its route again (within ``limit_s``)."""
    assert service.recording is None, "backing out is never recorded"
    sim = service.sim
    expert.back_out(sim.pose)
    for _ in range(int(limit_s / sim.dt)):
        command = expert.act(sim.pose, sim.dt)
        if not expert.recovering:
            return True
        service.step(command, driver="expert")
    return False


# ---- where routes meet (the simulator-only operator who knows the building) -----------------


@dataclass(frozen=True)
class Meeting:
    """A place where route ``src`` can be left for route ``dst``."""

    src: str
    dst: str
    at: float  # arc length along src where the mark is made (and where the robot leaves src)
    entry: float  # arc length along dst where it is entered
    turn: float  # radians, heading of dst at entry minus heading of src at the mark


TURNING = math.radians(30)  # a meeting with a larger turn is a crossing: the robot turns there


def route_meetings(world: World, near: float = 1.2, max_turn_deg: float = 100.0, step: float = 0.1) -> list[Meeting]:
    """Where each route can be left for another, from the routes' geometry: stretches of ``src``
    where ``dst`` passes within ``near`` metres, ahead of the robot, heading within
    ``max_turn_deg`` of it (also 1 m after the entry). One meeting per stretch. Where the routes
    run alongside (turn within :data:`TURNING`) it is marked where the stretch begins and the
    target is entered where the headings agree best; where they cross, it is marked at the
    crossing itself (the source point closest to the target), where the robot turns onto it."""
    lines = {r.name: Polyline.of(r.waypoints, r.closed) for r in world.routes}
    out: list[Meeting] = []
    for src in world.routes:
        for dst in world.routes:
            if dst.name != src.name:
                out += meetings_between(src.name, lines[src.name], dst.name, lines[dst.name], near, max_turn_deg, step)
    return out


def meetings_between(
    src: str,
    a: Polyline,
    dst: str,
    b: Polyline,
    near: float = 1.2,
    max_turn_deg: float = 100.0,
    step: float = 0.1,
    span: tuple[float, float] | None = None,
) -> list[Meeting]:
    """The meetings of :func:`route_meetings` between two lines in one frame: routes from a world
    file, or (for :mod:`tng_studio.navigation.propose`) two recorded paths aligned by images.
    ``span`` limits the search to that stretch of arc length along ``a``."""
    lo, hi = span if span is not None else (0.0, a.length)
    samples = np.arange(max(0.0, lo), min(a.length, hi), step)
    hits: list[tuple[float, float, float, float] | None] = []
    for s in samples:
        p = a.point_at(float(s))
        h = a.heading_at(float(s))
        sb, d = b.project(p)
        if d > near:
            hits.append(None)
            continue
        q = b.point_at(sb)
        ahead = (q[0] - p[0]) * math.cos(h) + (q[1] - p[1]) * math.sin(h)
        turn = wrap_angle(b.heading_at(sb) - h)
        # The target must keep that direction for a while after the entry (not be about
        # to turn back on itself at a corner).
        later = wrap_angle(b.heading_at(sb + 1.0) - h)
        ok = ahead >= -0.05 and max(abs(turn), abs(later)) <= math.radians(max_turn_deg)
        hits.append((float(s), sb, turn, d) if ok else None)
    return meetings_from_hits(src, dst, hits, a.closed and span is None)


def meetings_from_hits(src: str, dst: str, hits: list[tuple[float, float, float, float] | None], closed: bool) -> list[Meeting]:
    """One meeting per stretch of consecutive hits ``(s along src, s along dst, turn, distance)``
    (None where ``dst`` is not reachable), as :func:`route_meetings` marks them."""
    n = len(hits)
    if n == 0 or all(h is None for h in hits):
        return []
    # On a closed route start scanning just after a gap so a stretch across the seam stays whole.
    start = next((i for i in range(n) if hits[i] is None), 0) if closed else 0
    order = [(start + k) % n for k in range(n)] if closed else list(range(n))
    found, current = [], []
    for i in [*order, None]:
        h = hits[i] if i is not None else None
        if h is not None:
            current.append(h)
        elif current:
            # Alongside: enter the target where the source's heading is matched best within the stretch.
            entry = min(current, key=lambda c: abs(c[2]))
            if abs(entry[2]) <= TURNING:
                found.append(Meeting(src, dst, current[0][0], entry[1], entry[2]))
            else:  # a crossing: mark, leave and enter where the routes are closest
                cross = min(current, key=lambda c: c[3])
                found.append(Meeting(src, dst, cross[0], cross[1], cross[2]))
            current = []
    return found


# ---- recording with the scripted expert ------------------------------------------------------


@dataclass(frozen=True)
class PassSummary:
    trajectory: str
    number: int
    frames: int
    distance: float
    seconds: float
    marks: int
    collisions: int
    discarded: tuple[str, ...] = ()  # why passes of this lap were discarded before it (:data:`STUCK_ATTEMPTS`)


def record_expert_pass(
    service: TeachingService,
    route: Route,
    seed: int,
    meetings: Sequence[Meeting] = (),
    goal_at: float | None = None,
    variation: str = "none",
    noise: HumanNoise | None = None,
    progress: Callable[[float], None] | None = None,
) -> PassSummary:
    """Drive one lap of ``route`` with the noisy expert and record it as a pass of the trajectory of
    the same name; at each meeting mark an intersection, at ``goal_at`` (arc length) a goal. A pass
    that stops making progress is discarded and driven again (:func:`drive_expert_lap`)."""
    sim = service.sim
    started = time.perf_counter()
    service.last_observation = sim.reset(seed, route.name)
    expert = Expert(route, noise=noise or HumanNoise(), seed=seed)
    expert.reset(sim.pose)
    return drive_expert_lap(service, expert, route, started, meetings, goal_at, variation, seed, progress)


def drive_expert_lap(
    service: TeachingService,
    expert: Expert,
    route: Route,
    started: float,
    meetings: Sequence[Meeting] = (),
    goal_at: float | None = None,
    variation: str = "none",
    seed: int | None = None,
    progress: Callable[[float], None] | None = None,
) -> PassSummary:
    """Record one lap of ``route`` driven by ``expert`` (located on it) from where the robot is, marking as
    :func:`record_expert_pass` says. A pass that stops making progress (:class:`ProgressWatch`) is
    discarded, the expert backs out and a new lap starts there (:data:`STUCK_ATTEMPTS`; why each
    was discarded is in the summary); TeachError when no attempt got round."""
    sim = service.sim
    watch = ProgressWatch(sim.dt, sim.config.limits.track)
    length = expert.line.length
    discarded: list[str] = []
    for attempt in range(STUCK_ATTEMPTS):
        watch.clear()
        lap0 = expert.progress
        # The first lap starts where the route does (marks are placed by arc length); a lap driven
        # again after a discarded one starts where that one was given up.
        marks = _LapMarks(service, route.name, meetings, goal_at, start=expert.s if attempt else 0.0, length=length)
        p = service.start_pass(route.name, driver="expert", route=route.name, seed=seed, variation=variation)
        collisions, why = 0, None
        while why is None and expert.progress - lap0 < length and not expert.done:
            command = expert.act(sim.pose, sim.dt)
            obs = service.step(command, driver="expert")
            collisions += sim.collision
            marks.reached(expert.progress - lap0)
            if progress:
                progress(min(expert.progress - lap0, length))
            why = watch.update(command, obs.odometry, sim.pose)
        if why is None:
            done = service.stop_pass()
            seconds = time.perf_counter() - started
            return PassSummary(route.name, done.number, done.frame_count, done.distance, seconds, marks.made, collisions, tuple(discarded))
        service.discard_pass()
        discarded.append(stuck_message(p, route.name, expert.progress - lap0, length, why))
        # On an open route a lap from here would not cover the route: give up.
        if not route.closed or not back_out(service, expert):
            break
    raise TeachError(f"could not record a pass of {route.name}: " + "; ".join(discarded))


def stuck_message(p: Pass, trajectory: str, progress_m: float, length_m: float, why: str) -> str:
    """The logged reason a stuck pass was discarded."""
    where = f"{max(progress_m, 0.0):.1f} m of {length_m:.1f} m round the route"
    return f"pass {p.number} of {trajectory} discarded {where}: the robot stopped making progress ({why})"


class _LapMarks:
    """The marks a scripted lap makes as it goes: an intersection at each meeting, a goal at
    ``goal_at`` (arc length along the route). A lap starting at arc length ``start`` of a closed
    route of ``length`` reaches them in order round from there."""

    def __init__(
        self,
        service: TeachingService,
        route: str,
        meetings: Sequence[Meeting],
        goal_at: float | None,
        start: float = 0.0,
        length: float = math.inf,
    ) -> None:
        self.service, self.route = service, route
        self.ahead = (lambda at: (at - start) % length) if start else (lambda at: at)
        self.pending = sorted(meetings, key=lambda m: self.ahead(m.at))
        self.goal_at = None if goal_at is None else self.ahead(goal_at)
        self.made = 0

    def reached(self, s: float) -> None:
        """The lap has come ``s`` metres since it started."""
        while self.pending and s >= self.ahead(self.pending[0].at):
            m = self.pending.pop(0)
            self.service.mark_intersection(m.dst, turn=m.turn, entry_m=m.entry, marked_by=AUTO_MARKED)
            self.made += 1
        if self.goal_at is not None and s >= self.goal_at:
            self.service.mark_goal(label=f"{self.route} goal", marked_by=AUTO_MARKED)
            self.goal_at = None
            self.made += 1


def _record_continuous(
    service: TeachingService,
    routes: Sequence[Route],
    passes: int,
    seed: int = 0,
    variation: str = "none",
    meetings: Sequence[Meeting] = (),
    on_start: Callable[[Route, int], None] | None = None,
    progress: Callable[[Route, int, float], None] | None = None,
    on_pass: Callable[[PassSummary], None] | None = None,
) -> list[PassSummary]:
    """:func:`record_routes` as one person teaching in one session would record: the
    robot is placed once, drives ``passes`` laps of each route one after another, and is driven
    (unrecorded, along the routes: :func:`sim.lanes.lane_path`) from each route's start to the
    next's. Odometry is never reset, so every pass shares one frame of reference with the drive
    between them kept as the odometry track: what ``graph propose`` maps the passes with."""
    from sim.lanes import lane_graph, lane_path

    sim = service.sim
    world = sim.world
    noise = HumanNoise()
    service.last_observation = sim.reset(seed * 1000 + 17, routes[0].name)
    lanes = lane_graph(world)
    summaries = []
    for r, route in enumerate(routes):
        if r > 0:
            path = lane_path(world, sim.pose, route, lanes, lead_in=LEAD_IN_M)
            _drive_to_start(service, route, path, noise, seed * 1000 + 900 + r)
        expert = Expert(route, noise=noise, seed=seed * 1000 + 17 * (r + 1))
        expert.reset(sim.pose)
        length = expert.line.length
        mine = [m for m in meetings if m.src == route.name]
        for k in range(passes):
            started = time.perf_counter()
            if on_start:
                on_start(route, k)
            goal_at = length * 0.5 if meetings and k == 0 else None
            lap = (lambda s, route=route, k=k, length=length: progress(route, k, s / length)) if progress else None
            marks = mine if k < passes - 1 or passes == 1 else []
            summary = drive_expert_lap(service, expert, route, started, marks, goal_at, variation, seed, lap)
            summaries.append(summary)
            if on_pass:
                on_pass(summary)
    return summaries


def _drive_to_start(service: TeachingService, route: Route, path: Sequence[tuple[float, float]], noise: HumanNoise, seed: int) -> None:
    """Drive (not recording) along ``path`` to the start of ``route``."""
    sim = service.sim
    transit = Route(f"to {route.name}", False, route.speed, tuple(path), route.color, f"the drive to the start of {route.name}")
    expert = Expert(transit, noise=noise, seed=seed)
    expert.reset(sim.pose)
    limit = int(3 * expert.line.length / (route.speed * sim.dt)) + 200
    for _ in range(limit):
        if expert.done:
            return
        service.step(expert.act(sim.pose, sim.dt), driver="expert")
    raise TeachError(f"the drive to the start of {route.name} did not get there in {limit} steps (stuck at {sim.pose})")


def _hex(color: tuple[float, float, float]) -> str:
    return "#" + "".join(f"{round(c * 255):02x}" for c in color)


def record_routes(
    store: ProjectStore,
    sim: Sim,
    routes: Sequence[Route],
    passes: int,
    seed: int = 0,
    variation: str = "none",
    meetings: Sequence[Meeting] = (),
    on_start: Callable[[Route, int], None] | None = None,
    progress: Callable[[Route, int, float], None] | None = None,
    on_pass: Callable[[PassSummary], None] | None = None,
    continuous: bool = False,
) -> list[PassSummary]:
    """``passes`` expert-driven passes of each route into trajectories of the same names (created when
    missing, in the route's colour), each from a fresh start; or, ``continuous``, all in one session
    without resetting odometry (:func:`_record_continuous`). ``meetings`` (from :func:`route_meetings`) are marked as
    intersections on every pass but the last, which stays clean for held-out evaluation (on the only
    pass when there is one), and a goal is marked half-way round on the first pass when meetings are
    given. ``progress(route, pass index, fraction of the lap)``."""
    service = TeachingService(store, sim)
    existing = {t.name for t in store.trajectories()}
    for route in routes:  # every vertex exists before intersections toward it are marked
        if route.name not in existing:
            store.add_trajectory(route.name, world=store.world, route=route.name, color=_hex(route.color))
    if continuous:
        return _record_continuous(service, routes, passes, seed, variation, meetings, on_start, progress, on_pass)
    summaries = []
    for r, route in enumerate(routes):
        mine = [m for m in meetings if m.src == route.name]
        length = max(1e-6, Polyline.of(route.waypoints, route.closed).length)
        for k in range(passes):
            marks = mine if k < passes - 1 or passes == 1 else []
            goal_at = length * 0.5 if meetings and k == 0 else None
            if on_start:
                on_start(route, k)
            lap = (lambda s, route=route, k=k, length=length: progress(route, k, s / length)) if progress else None
            summary = record_expert_pass(service, route, seed * 1000 + k + 17 * (r + 1), marks, goal_at, variation, progress=lap)
            summaries.append(summary)
            if on_pass:
                on_pass(summary)
    return summaries


def job_record(ctx: JobContext) -> int | None:
    """A job that records expert-driven passes of the project world's routes (simulator worlds):
    ``params.routes`` (names; default all), ``params.passes`` (default 3), ``params.mark`` (default
    true: intersections and goals where the routes meet, as ``record --all`` does)."""
    from sim.world import load_world
    from tng_studio.pass_length import pass_length_problem, route_length

    store = ctx.store
    world = load_world(store.world)
    names = ctx.params.get("routes") or [r.name for r in world.routes]
    passes = int(ctx.params.get("passes", 3))
    if passes < 1:
        raise TeachError(f"record job: params.passes={passes}; record at least one pass")
    routes = [world.route(n) for n in names]
    meetings = route_meetings(world) if ctx.params.get("mark", True) else []
    total = len(routes) * passes
    done = 0

    def progress(route: Route, k: int, fraction: float) -> None:
        ctx.progress((done + min(fraction, 1.0)) / total, message="")

    def on_start(route: Route, k: int) -> None:
        ctx.progress(done / total, message=f"recording {route.name} pass {k + 1} of {passes}", force=True)

    def on_pass(summary: PassSummary) -> None:
        nonlocal done
        done += 1
        for reason in summary.discarded:
            ctx.log(reason)
        ctx.log(f"{summary.trajectory} pass {summary.number}: {summary.frames} frames, {summary.distance:.1f} m, {summary.marks} marks")
        expected = route_length(store, store.trajectory(summary.trajectory))
        if (problem := pass_length_problem(summary.distance, expected)) and expected:
            ctx.log(f"{summary.trajectory} pass {summary.number}: {problem} ({expected[1]}); `tng-studio project check` lists it")

    with Sim(world) as sim:
        record_routes(store, sim, routes, passes, meetings=meetings, on_start=on_start, progress=progress, on_pass=on_pass)
    return None
