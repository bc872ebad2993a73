"""Is a simulated pass getting anywhere? A pass driven by the expert (or by DAgger) is watched for
progress (:class:`ProgressWatch`); one that stops making progress is discarded, the expert backs out
unrecorded (:func:`back_out`) and a new pass starts there."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from sim.expert import Expert
from sim.geometry import wrap_angle
from sim.robot import Command, Odometry
from sim.world import Pose2D
from tng_studio.store import Pass
from tng_studio.teach.service import TeachingService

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


def stuck_message(p: Pass, trajectory: str, progress_m: float, length_m: float, why: str) -> str:
    """The logged reason a stuck pass was discarded."""
    where = f"{max(progress_m, 0.0):.1f} m of {length_m:.1f} m round the route"
    return f"pass {p.number} of {trajectory} discarded {where}: the robot stopped making progress ({why})"
