"""The simulated safety driver (the paper's human): it watches ground truth and takes over.

It knows the path the robot should be on — the planned sequence of taught routes joined where
they meet, from the true start to the true goal — and takes over when the robot strays more than
``max_offset_m`` from it, turns more than ``max_heading_deg`` from it, or comes within
``min_clearance_m`` of an obstacle. It then drives back with the scripted expert and hands control
back once within ``handback_offset_m`` and ``handback_heading_deg``. Its driving time is ``τ_h``;
percentage autonomy is ``PA = 100 · (1 − τ_h / τ)``.

Simulator only: this is the one navigation module that reads ground truth.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from sim.expert import Expert
from sim.geometry import Polyline, wrap_angle
from sim.robot import Command
from sim.sim import GroundTruth
from sim.world import Pose2D, Route, World
from tng_studio.navigation.planner import GraphEdge, Plan, PlanError, plan
from tng_studio.teach import route_meetings

REVERSE_MPS = -0.3  # the safety driver backs out of a collision at this speed...
BACK_OUT_S = 1.5  # ...for this long, then steers back to the path for STEER_OUT_S, and so on while it touches...
STEER_OUT_S = 1.5
STEER_PROGRESS_M = 0.15  # ...but goes on steering while that moves the robot this far each STEER_OUT_S (it slides along)
ASKED_MIN_S = 2.0  # asked to take over (the robot is stuck), the safety driver drives at least this long
BEYOND_GOAL_M = 8.0  # the safety driver's path runs on past the goal (an overshoot is the navigator's failure, not a stop)


@dataclass(frozen=True)
class SafetySettings:
    max_offset_m: float = 0.5
    max_heading_deg: float = 45.0
    min_clearance_m: float = 0.15
    handback_offset_m: float = 0.15
    handback_heading_deg: float = 10.0
    corner_window_m: float = 0.75  # at a corner of the path, either heading within this arc length is right

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def percentage_autonomy(human_s: float, total_s: float) -> float:
    """``PA = 100 · (1 − τ_h / τ)``; 100 when nothing was timed."""
    return 100.0 * (1.0 - human_s / total_s) if total_s > 0 else 100.0


def true_graph(world: World, taught: Sequence[GraphEdge]) -> list[GraphEdge]:
    """The taught edges placed exactly on the routes' geometry (route metres): for every taught
    ``src -> dst`` the meeting of the two routes nearest to where it was marked."""
    meetings = route_meetings(world)
    out = []
    for e in taught:
        same = [m for m in meetings if m.src == e.src and m.dst == e.dst]
        if same:
            m = min(same, key=lambda m: abs(m.at - e.at_m))
            out.append(GraphEdge(m.src, m.dst, m.at, m.entry, m.turn))
    return out


def path_polyline(world: World, legs: Plan, step: float = 0.1, beyond_m: float = 0.0) -> Polyline:
    """The planned legs as one open polyline along the routes, continued ``beyond_m`` past the goal
    (so a robot that overshoots is still on a path the expert can follow)."""
    points: list[np.ndarray] = []
    for k_leg, leg in enumerate(legs.legs):
        line = Polyline.of(world.route(leg.vertex).waypoints, world.route(leg.vertex).closed)
        length = leg.distance_m + (beyond_m if k_leg == len(legs.legs) - 1 else 0.0)
        n = max(int(length / step), 1)
        points += [line.point_at(leg.from_m + length * k / n) for k in range(n + 1)]
    pts = [points[0]]
    for p in points[1:]:
        if np.linalg.norm(p - pts[-1]) > 1e-6:
            pts.append(p)
    return Polyline.of(np.array(pts), closed=False)


CAUSES = ("path", "heading", "person", "person out of view", "person, the robot standing", "furniture", "wall", "obstacle", "asked")


@dataclass(frozen=True)
class Takeover:
    """When the safety driver took over, why in words, and the cause as one of :data:`CAUSES`:
    off the path, heading off it, near a person (in the camera's view; out of it, beside or behind
    the robot; or come to a robot standing still), near furniture or a wall (an obstacle the
    ground truth did not name), or asked by the navigator."""

    t: float
    reason: str
    cause: str = ""

    def to_dict(self) -> dict[str, object]:
        return {"t": round(self.t, 1), "reason": self.reason, "cause": self.cause}


def count_causes(takeovers: Iterable[dict[str, object]]) -> dict[str, int]:
    """How many take-overs (as :meth:`Takeover.to_dict` gives them) of each cause, in :data:`CAUSES`' order."""
    counts = collections.Counter(str(k.get("cause", "")) for k in takeovers)
    return {c: counts[c] for c in CAUSES if counts[c]}


def describe_causes(causes: dict[str, int]) -> str:
    return ", ".join(f"{n} {c}" for c, n in causes.items()) or "none"


class SafetyDriver:
    """Call :meth:`update` with the ground truth every control step: it returns the expert's
    command while the safety driver is driving, else None."""

    def __init__(
        self,
        world: World,
        path: Plan,
        start: Pose2D,
        settings: SafetySettings | None = None,
        speed: float | None = None,
        replan: Callable[[Pose2D], Plan] | None = None,
    ) -> None:
        """``replan(pose)``: the path from a robot that has driven past the end of this one (missed
        its goal) back to the goal; without it the safety driver stops there."""
        self.settings = settings or SafetySettings()
        self.world, self.speed, self.replan = world, speed, replan
        self._follow(path, start)
        self.driving = False
        self.human_s = 0.0
        self.takeovers: list[Takeover] = []
        self.offset_m = 0.0
        self.heading_deg = 0.0
        self._backing = True  # while touching: backing out (else steering with the expert)...
        self._phase_s = 0.0  # ...for this long...
        self._phase_from: tuple[float, float] = (0.0, 0.0)  # ...from here
        self._asked: str | None = None  # the navigator asked for a person (why)
        self._driven_s = 0.0  # seconds of the current take-over

    def _follow(self, path: Plan, pose: Pose2D) -> None:
        self.plan = path
        self.line = path_polyline(self.world, path, beyond_m=BEYOND_GOAL_M)
        first = self.world.route(path.legs[0].vertex)
        points = tuple((float(x), float(y)) for x, y in self.line.points)
        self.expert = Expert(Route("plan", False, self.speed or first.speed, points, first.color, ""))
        self.expert.reset(pose)

    def ask(self, reason: str) -> None:
        """The navigator asks for a person (it is stuck): the safety driver takes over at its next
        update and drives at least :data:`ASKED_MIN_S` before it hands back."""
        self._asked = reason

    @property
    def progress_m(self) -> float:
        return self.expert.s

    def errors(self, pose: Pose2D) -> tuple[float, float]:
        """(metres from the path, degrees from its heading) near the expert's place on it."""
        s, d = self.line.project(pose.xy, near=self.expert.s, window=3.0)
        w = self.settings.corner_window_m
        heading = min(abs(wrap_angle(pose.theta - self.line.heading_at(min(max(s + k, 0.0), self.line.length)))) for k in (-w, 0.0, w))
        return d, math.degrees(heading)

    def update(self, truth: GroundTruth, dt: float) -> Command | None:
        s = self.settings
        if self.expert.done and self.replan is not None:
            # The robot went on past the goal (it missed it) to the end of the path: a person who
            # knows the way lets it go round again, on the path from here to the goal.
            try:
                self._follow(self.replan(truth.pose), truth.pose)
            except PlanError:
                self.replan = None
        command = self.expert.act(truth.pose, dt)  # keeps its place on the path every step
        self.offset_m, self.heading_deg = self.errors(truth.pose)
        if not self.driving:
            reason, cause = None, ""
            if self.offset_m > s.max_offset_m:
                reason, cause = f"{self.offset_m:.2f} m from the path", "path"
            elif self.heading_deg > s.max_heading_deg:
                reason, cause = f"heading {self.heading_deg:.0f} degrees off the path", "heading"
            elif truth.clearance < s.min_clearance_m:
                reason, cause = _obstacle_reason(truth)
            elif self._asked is not None:
                reason, cause = f"asked: {self._asked}", "asked"
            self._asked = None
            if reason is None:
                return None
            self.driving = True
            self._driven_s = 0.0
            self.takeovers.append(Takeover(truth.t, reason, cause))
        elif (
            self.offset_m <= s.handback_offset_m
            and self.heading_deg <= s.handback_heading_deg
            and truth.clearance >= s.min_clearance_m
            and (self._driven_s >= ASKED_MIN_S or not self.takeovers[-1].reason.startswith("asked"))
        ):
            self.driving = False
            return None
        self._asked = None
        self.human_s += dt
        self._driven_s += dt
        if not truth.collision:
            self._backing, self._phase_s = True, 0.0
            return command
        # Pressed against something (a wall, a moved prop, a pedestrian): back out first, as a
        # person would; if that does not free it (backing along a wall it touches keeps it
        # touching), steer back towards the path, then back out again. Steering that moves the
        # robot (it slides along a wall it touches side-on) goes on: backing out would undo it.
        if self._phase_s >= (BACK_OUT_S if self._backing else STEER_OUT_S) - 1e-6:
            self._backing = False if self._backing else math.dist(truth.pose.xy, self._phase_from) < STEER_PROGRESS_M
            self._phase_s = 0.0
        if self._phase_s == 0.0:
            self._phase_from = truth.pose.xy
        self._phase_s += dt
        return Command(REVERSE_MPS, 0.0) if self._backing else command


def _obstacle_reason(truth: GroundTruth) -> tuple[str, str]:
    """Words and cause for a take-over near an obstacle. Near a person, what could have prevented
    it is told apart: a person who walked up to a robot standing still (nothing the robot did), one
    beside or behind it, out of the camera's view (nothing a camera-only robot sees), and one in
    view (what waiting for people is for)."""
    what = {"person": "a person", "furniture": "furniture", "wall": "a wall"}.get(truth.nearest, "an obstacle")
    near = f"{truth.clearance:.2f} m from {what}"
    if truth.nearest == "person" and not truth.moving:
        return f"{near}, the robot standing", "person, the robot standing"
    if truth.nearest == "person" and not truth.nearest_in_view:
        return f"{near} out of the camera's view", "person out of view"
    return near, truth.nearest or "obstacle"


def plan_truth(world: World, taught: Sequence[GraphEdge], start: Pose2D, goal: Pose2D, start_route: str, goal_route: str) -> Plan:
    """The path the robot should take, on the routes' geometry (for the safety driver and scoring)."""
    lengths = {r.name: Polyline.of(r.waypoints, r.closed).length for r in world.routes}
    s0, _ = Polyline.of(world.route(start_route).waypoints, world.route(start_route).closed).project(start.xy)
    s1, _ = Polyline.of(world.route(goal_route).waypoints, world.route(goal_route).closed).project(goal.xy)
    return plan(true_graph(world, taught), lengths, (start_route, s0), (goal_route, s1))
