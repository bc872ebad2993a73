"""The studio's simulator thread: the one owner of the :class:`~sim.sim.Sim`, the
:class:`~tng_studio.teach.TeachingService` and the project store connection they write through.

It steps the robot at the control rate (10 Hz) paced to the wall clock, and between control steps
renders extra display frames from the pose extrapolated with the applied command, so the camera view
in the browser moves at ``display_fps`` (30) while recorded frames stay the real 10 Hz observations.

Everything else reaches the simulator, the teaching service or the store through :meth:`SimLoop.call`
(run a function on this thread between frames and wait for its result) or :meth:`SimLoop.drive`
(set the command, with a deadline: a watchdog stops the robot when the deadline passes, because a
browser sends no key-up and no button-release for a held key). UI callbacks never step or render.

An **autopilot** (:meth:`SimLoop.set_autopilot`, e.g. the navigator) is called on this thread once
per control step with the latest :class:`~sim.robot.Observation` and drives instead of the operator.
An operator command while it is installed (:meth:`drive`, or :meth:`stop_driving` with ``by``)
**takes over**: from then on the operator's command is applied and the autopilot is told
``human=True`` (it keeps perceiving, as the navigator does under a safety driver) until
:meth:`hand_back`.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from sim.robot import STOP, CameraSpec, Command, Observation
from sim.sim import Sim, SimConfig
from sim.world import Pose2D, World
from tng_studio.store import ProjectStore
from tng_studio.teach import TeachingService

log = logging.getLogger(__name__)
T = TypeVar("T")

CALL_TIMEOUT_S = 30.0

# An autopilot: ``fn(observation, human)`` on the sim thread each control step; returns the command
# to apply (ignored while the operator has taken over: ``human`` True), or None when it is done.
Autopilot = Callable[[Observation, bool], Command | None]


@dataclass(frozen=True)
class LiveFrame:
    """One display frame: the camera image (RGB uint8) and the robot's true pose (metres, radians)."""

    image: np.ndarray
    pose: Pose2D
    t: float  # simulator seconds since reset
    observed: bool  # True for a real control-step observation, False for an extrapolated display frame


@dataclass(frozen=True)
class LiveState:
    """What the panels show about the loop, read without waiting for it."""

    pose: Pose2D
    command: Command  # the command applied after acceleration limits
    target: Command  # the command asked for now (STOP once its deadline passed)
    driver: str  # who set the target ("" when stopped)
    recording: str | None  # trajectory name of the pass being recorded
    pass_number: int | None
    pass_frames: int  # frames recorded so far in that pass
    pass_distance: float  # odometry metres of that pass
    step: int
    display_fps: float  # display frames produced per second (measured over the last second)
    autopilot: str = ""  # "" none; "driving": the autopilot drives; "taken over": the operator does


@dataclass
class _Drive:
    command: Command = STOP
    deadline: float = 0.0  # time.monotonic() after which the command lapses to STOP
    source: str = ""


class SimLoop:
    """Runs the simulator on its own thread. Start with :meth:`start`, end with :meth:`close`."""

    def __init__(self, store: ProjectStore, world: World, control_hz: int = 10, display_fps: int = 30, start: str | None = None) -> None:
        if display_fps < control_hz or display_fps % control_hz:
            raise ValueError(f"display_fps={display_fps}: expected a multiple of control_hz={control_hz}")
        self.store, self.world = store, world
        self.control_hz, self.display_fps = control_hz, display_fps
        self.camera = CameraSpec()  # the robot's camera: what its images are and what a goal picture is fitted to
        self._start = start
        self.sim: Sim | None = None
        self.service: TeachingService | None = None
        self._calls: queue.SimpleQueue[tuple[Callable[[TeachingService], Any], Future[Any]]] = queue.SimpleQueue()
        self._drive = _Drive()
        self._drive_lock = threading.Lock()
        self._autopilot: Autopilot | None = None
        self._autopilot_source = ""
        self._taken_over = False
        self._taken_by = ""
        self._listeners: list[Callable[[LiveFrame], None]] = []
        self._error_listeners: list[Callable[[str], None]] = []
        self._state_lock = threading.Lock()
        self._state: LiveState | None = None
        self._stop = threading.Event()
        # Set by a drive command that starts a standing robot: the control loop steps at once instead
        # of at its next 10 Hz tick (up to 100 ms later), re-phasing its schedule to the press.
        self._start_now = threading.Event()
        self._ready = threading.Event()
        self._failed: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="tng-sim-loop", daemon=True)
        self._frame_times: list[float] = []

    # ---- control from other threads ------------------------------------------------------

    def start(self, timeout: float = 60.0) -> None:
        """Start the thread and wait until the simulator is built and the robot placed."""
        self._thread.start()
        if not self._ready.wait(timeout):
            raise RuntimeError(f"the simulator did not start within {timeout:.0f} s")
        if self._failed is not None:
            raise self._failed

    def add_listener(self, fn: Callable[[LiveFrame], None]) -> None:
        """``fn`` is called on the sim thread with every display frame: keep it cheap (set a handle)."""
        self._listeners.append(fn)

    def add_error_listener(self, fn: Callable[[str], None]) -> None:
        """``fn(message)`` is called when the loop had to stop recording (e.g. the disk is full)."""
        self._error_listeners.append(fn)

    def call(self, fn: Callable[[TeachingService], T], timeout: float = CALL_TIMEOUT_S) -> T:
        """Run ``fn(service)`` on the sim thread between frames; return its result or raise its error."""
        if threading.current_thread() is self._thread:
            assert self.service is not None
            return fn(self.service)
        if self._stop.is_set():
            raise RuntimeError("the simulator loop has stopped")
        fut: Future[T] = Future()
        self._calls.put((fn, fut))
        return fut.result(timeout)

    def drive(self, command: Command, hold_s: float, source: str) -> None:
        """Drive with ``command`` until ``hold_s`` seconds from now unless renewed (the watchdog).
        While an autopilot is installed this takes over from it (until :meth:`hand_back`)."""
        with self._drive_lock:
            now = time.monotonic()
            was_idle = now > self._drive.deadline or self._drive.command == STOP
            self._drive = _Drive(command, now + hold_s, source)
            if was_idle and command != STOP and self._autopilot is None:
                self._start_now.set()
            if self._autopilot is not None and not self._taken_over:
                self._taken_over, self._taken_by = True, source

    def stop_driving(self, by: str = "") -> None:
        """Stop the robot. With ``by`` (an operator's stop key) while an autopilot drives, the
        operator takes over; without it (a released button, a teleport) the autopilot is left alone."""
        with self._drive_lock:
            self._drive = _Drive()
            if by and self._autopilot is not None and not self._taken_over:
                self._taken_over, self._taken_by = True, by

    def set_autopilot(self, fn: Autopilot | None, source: str = "autopilot") -> None:
        """Install ``fn`` to drive from the next control step (None: remove it and stop the robot).
        A held operator command still pending is dropped, so it does not count as a take-over."""
        with self._drive_lock:
            self._autopilot, self._autopilot_source = fn, source
            self._taken_over, self._taken_by = False, ""
            self._drive = _Drive()

    def clear_autopilot(self, fn: Autopilot) -> bool:
        """Remove ``fn`` if it is still the installed autopilot (True) and stop the robot."""
        with self._drive_lock:
            if self._autopilot is not fn:
                return False
            self._autopilot, self._autopilot_source = None, ""
            self._taken_over, self._taken_by = False, ""
            self._drive = _Drive()
            return True

    def hand_back(self) -> bool:
        """End an operator take-over: the autopilot drives again. False if nothing was taken over."""
        with self._drive_lock:
            if self._autopilot is None or not self._taken_over:
                return False
            self._taken_over, self._taken_by = False, ""
            self._drive = _Drive()
            return True

    @property
    def autopilot(self) -> Autopilot | None:
        return self._autopilot

    @property
    def autopilot_source(self) -> str:
        """The installed autopilot's name, as given to :meth:`set_autopilot` ("" when none is)."""
        with self._drive_lock:
            return self._autopilot_source

    @property
    def taken_over(self) -> str:
        """Who took over from the autopilot ("" when nobody did or no autopilot is installed)."""
        with self._drive_lock:
            return self._taken_by if self._taken_over else ""

    @property
    def state(self) -> LiveState:
        with self._state_lock:
            assert self._state is not None, "SimLoop.state read before start()"
            return self._state

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)
        while True:
            try:
                _, fut = self._calls.get_nowait()
            except queue.Empty:
                break
            fut.set_exception(RuntimeError("the simulator loop has stopped"))

    # ---- the thread ----------------------------------------------------------------------

    def _target(self, now: float) -> tuple[Command, str]:
        with self._drive_lock:
            d = self._drive
            pilot, pilot_source, taken, taken_by = self._autopilot, self._autopilot_source, self._taken_over, self._taken_by
        operator = now <= d.deadline
        if pilot is None:
            return (d.command, d.source) if operator else (STOP, "")
        assert self.service is not None and self.service.last_observation is not None
        try:
            command = pilot(self.service.last_observation, taken)
        except Exception:
            log.exception("the autopilot failed; it is removed and the robot stopped")
            command = None
        if command is None:
            self.clear_autopilot(pilot)
            return (d.command, d.source) if operator else (STOP, "")
        if taken:
            return (d.command, d.source) if operator else (STOP, taken_by)
        return command, pilot_source

    def _run(self) -> None:
        try:
            self.sim = Sim(self.world, SimConfig(control_hz=self.control_hz, camera=self.camera))
            self.service = TeachingService(self.store, self.sim)
            self.service.last_observation = self.sim.reset(0, self._start)
        except BaseException as exc:  # reported to start()
            self._failed = exc
            self._ready.set()
            return
        obs = self.service.last_observation
        self._publish(LiveFrame(obs.image, self.sim.pose, obs.t, True), STOP, "")
        self._ready.set()
        try:
            self._loop()
        finally:
            self.sim.close()

    def _loop(self) -> None:
        assert self.sim is not None and self.service is not None
        sim, service = self.sim, self.service
        period = 1.0 / self.control_hz
        subframes = self.display_fps // self.control_hz
        next_step = time.monotonic()
        while not self._stop.is_set():
            self._run_calls()
            self._start_now.clear()
            target, source = self._target(time.monotonic())
            try:
                obs = service.step(target)
            except Exception as exc:  # e.g. a full disk while recording: stop recording, keep the loop alive
                log.exception("step failed")
                self._fail_recording(exc)
                obs = sim.step(target)
                service.last_observation = obs
            self._publish(LiveFrame(obs.image, sim.pose, obs.t, True), target, source)
            moving = abs(sim.command.v) > 1e-3 or abs(sim.command.w) > 1e-3
            for k in range(1, subframes):
                if not moving and self._start_now.is_set():
                    break
                self._sleep_until(next_step + k * period / subframes, wake=not moving)
                self._run_calls()
                if self._stop.is_set():
                    return
                if moving:
                    pose = _extrapolate(sim.pose, sim.command, k * period / subframes)
                    self._publish(LiveFrame(sim.render(pose), pose, obs.t + k * period / subframes, False), target, source)
            next_step += period
            now = time.monotonic()
            if next_step < now - period:  # fell behind (a slow call or a busy machine): skip, do not race to catch up
                next_step = now
            if not moving and self._start_now.is_set():
                next_step = now  # a press while standing: step now (simulated time still advances 0.1 s a step)
            self._sleep_until(next_step, wake=not moving)

    def _sleep_until(self, when: float, wake: bool = False) -> None:
        # Wake early for calls: a UI action waits at most a few milliseconds. With ``wake``, a drive
        # command that starts the standing robot ends the wait too.
        while not self._stop.is_set():
            left = when - time.monotonic()
            if left <= 0 or (wake and self._start_now.is_set()):
                return
            if wake:
                self._start_now.wait(min(left, 0.01))
            else:
                time.sleep(min(left, 0.01))
            if not self._calls.empty():
                self._run_calls()

    def _run_calls(self) -> None:
        assert self.service is not None
        while True:
            try:
                fn, fut = self._calls.get_nowait()
            except queue.Empty:
                return
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                fut.set_result(fn(self.service))
            except BaseException as exc:
                fut.set_exception(exc)

    def _fail_recording(self, exc: Exception) -> None:
        assert self.service is not None
        if self.service.recording is not None:
            try:
                self.service.stop_pass()
            except Exception:
                log.exception("could not close the pass after a recording error")
                self.service.abandon_pass()  # kept as recorded: the operator resumes or discards it
        for fn in self._error_listeners:
            fn(f"recording stopped: {exc}")

    def _publish(self, frame: LiveFrame, target: Command, source: str) -> None:
        assert self.sim is not None and self.service is not None
        now = time.monotonic()
        self._frame_times = [t for t in self._frame_times if now - t < 1.0]
        self._frame_times.append(now)
        rec = self.service.recording
        name = number = None
        frames, distance = 0, 0.0
        if rec is not None and frame.observed:
            p = self.store.get_pass(rec.id)
            name, number, frames, distance = self._trajectory_name(p.trajectory_id), p.number, p.frame_count, p.distance
        elif rec is not None and self._state is not None:
            last = self._state
            name, number, frames, distance = last.recording, last.pass_number, last.pass_frames, last.pass_distance
        state = LiveState(
            pose=frame.pose,
            command=self.sim.command,
            target=target,
            driver=source,
            recording=name,
            pass_number=number,
            pass_frames=frames,
            pass_distance=distance,
            step=self.service.last_observation.step if self.service.last_observation else 0,
            display_fps=float(len(self._frame_times)),
            autopilot="" if self._autopilot is None else "taken over" if self._taken_over else "driving",
        )
        with self._state_lock:
            self._state = state
        for fn in self._listeners:
            try:
                fn(frame)
            except Exception:
                log.exception("display listener failed")

    def _trajectory_name(self, trajectory_id: int) -> str:
        return self.store.trajectory(trajectory_id).name


def _extrapolate(pose: Pose2D, command: Command, dt: float) -> Pose2D:
    """Where a robot at ``pose`` moving with ``command`` is ``dt`` seconds later (a display guess)."""
    theta = pose.theta + command.w * dt
    mid = pose.theta + command.w * dt / 2
    x, y = pose.x + command.v * dt * math.cos(mid), pose.y + command.v * dt * math.sin(mid)
    return Pose2D(x, y, math.atan2(math.sin(theta), math.cos(theta)))
