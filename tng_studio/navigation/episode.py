"""One navigation episode in the simulator: start pose, goal image, navigator and safety driver.

The navigator sees only :class:`sim.robot.Observation` (image, odometry); the safety driver and the
scoring see ground truth. An episode succeeds when the navigator says it has arrived within
``success_m`` of the pose the goal image was rendered at, before the time limit.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import cv2
import numpy as np
import torch

from sim.geometry import Polyline, wrap_angle
from sim.robot import CameraSpec
from sim.sim import Sim
from sim.world import Pose2D
from tng_studio.learning.recogniser import describe
from tng_studio.navigation.bundle import NavigationError, NavigationModels
from tng_studio.navigation.navigator import Navigator
from tng_studio.navigation.planner import Plan, PlanError
from tng_studio.navigation.safety import SafetyDriver, SafetySettings, percentage_autonomy, plan_truth
from tng_studio.navigation.session import NavigationSession
from tng_studio.navigation.settings import NavigatorSettings
from tng_studio.navigation.states import NavEvent

if TYPE_CHECKING:
    from sim.world import World
    from tng_studio.store import ProjectStore


@dataclass(frozen=True)
class EpisodeSpec:
    start_route: str
    start_m: float  # route metres of the start pose
    goal_route: str
    goal_m: float
    seed: int = 0


@dataclass(frozen=True)
class EpisodeSettings:
    success_m: float = 0.75
    time_factor: float = 2.5  # time limit: this many times the planned path at the route's speed...
    time_margin_s: float = 30.0  # ...plus this
    trace_every: int = 5  # keep every n-th pose of the driven path for the map


@dataclass
class EpisodeResult:
    spec: EpisodeSpec
    success: bool
    arrived: bool
    reason: str
    pa: float
    human_s: float
    total_s: float
    path_m: float  # planned path length (truth)
    driven_m: float
    goal_error_m: float
    heading_error_deg: float
    takeovers: list[dict[str, Any]]
    relocalisations: int
    steps: int
    wall_s: float
    goal: str = ""
    trace: list[tuple[float, float, bool]] = field(default_factory=list)  # (x, y, human driving)
    goal_s: float = 0.0  # wall seconds placing the goal image (in wall_s), before the robot moves

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall second, the whole episode (goal placement included)."""
        return self.total_s / self.wall_s if self.wall_s > 0 else 0.0

    @property
    def loop_real_time_factor(self) -> float:
        """The same for the control loop alone: render, physics, perception, decision, safety driver, logging."""
        loop = self.wall_s - self.goal_s
        return self.total_s / loop if loop > 0 else 0.0

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["real_time_factor"] = round(self.real_time_factor, 2)
        d["loop_real_time_factor"] = round(self.loop_real_time_factor, 2)
        return d


class EpisodeRunner(Protocol):
    """Runs episodes elsewhere than here one after another (:class:`~tng_studio.navigation.episodes_ray.RayEpisodes`:
    in parallel on a Ray cluster): ``report(index, result)`` as each ends; the results in the specs' order."""

    def __call__(
        self,
        store: ProjectStore,
        world: World,
        controller: str,
        specs: Sequence[EpisodeSpec],
        settings: EpisodeSettings,
        safety: SafetySettings,
        report: Callable[[int, EpisodeResult], None],
    ) -> list[EpisodeResult]: ...


def route_pose(sim: Sim, route: str, s: float) -> Pose2D:
    r = sim.world.route(route)
    return Polyline.of(r.waypoints, r.closed).pose_at(s)


@contextlib.contextmanager
def one_thread() -> Iterator[None]:
    """torch and OpenCV on one thread while inside. An episode computes on one thread wherever it
    runs, so that its numbers do not depend on how many threads a machine or a cluster worker gives
    it (a sum split over threads comes out in another order, and an episode's path follows its
    numbers); a machine's cores are used by episodes side by side (``--ray``), not by one episode."""
    torch_threads, cv_threads = torch.get_num_threads(), cv2.getNumThreads()
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        torch.set_num_threads(torch_threads)
        cv2.setNumThreads(cv_threads)


def run_episode(
    sim: Sim,
    models: NavigationModels,
    spec: EpisodeSpec,
    settings: EpisodeSettings | None = None,
    safety: SafetySettings | None = None,
    navigator_settings: NavigatorSettings | None = None,
    on_event: Callable[[NavEvent, bool], None] | None = None,
) -> EpisodeResult:
    """Drive from ``spec``'s start to its goal; ``on_event(event, human_driving)`` sees every step.
    Computed on one thread (:func:`one_thread`)."""
    with one_thread():
        return _drive(sim, models, spec, settings, safety, navigator_settings, on_event)


def _drive(
    sim: Sim,
    models: NavigationModels,
    spec: EpisodeSpec,
    settings: EpisodeSettings | None,
    safety: SafetySettings | None,
    navigator_settings: NavigatorSettings | None,
    on_event: Callable[[NavEvent, bool], None] | None,
) -> EpisodeResult:
    cfg = settings or EpisodeSettings()
    started = time.perf_counter()
    goal_pose = route_pose(sim, spec.goal_route, spec.goal_m)
    start_pose = route_pose(sim, spec.start_route, spec.start_m)
    obs = sim.reset(spec.seed, start_pose)
    goal_image = sim.render(goal_pose, people=False)

    def failed(reason: str, path_m: float = 0.0) -> EpisodeResult:
        return EpisodeResult(
            spec, False, False, reason, 0.0, 0.0, 0.0, path_m, 0.0, math.inf, 180.0, [], 0, 0, time.perf_counter() - started
        )

    try:
        truth_plan = plan_truth(sim.world, models.edges, start_pose, goal_pose, spec.start_route, spec.goal_route)
    except PlanError as exc:
        return failed(f"the taught graph has no path for this pair: {exc}")

    placing = time.perf_counter()
    try:
        goal = models.goal(goal_image)
    except NavigationError as exc:
        return failed(f"goal refused: {exc}", truth_plan.distance_m)
    goal_s = time.perf_counter() - placing
    navigator = Navigator(models, goal, navigator_settings or NavigatorSettings(), sim.camera)

    def back_to_goal(pose: Pose2D) -> Plan:
        return plan_truth(sim.world, models.edges, pose, goal_pose, spec.goal_route, spec.goal_route)

    driver = SafetyDriver(sim.world, truth_plan, start_pose, safety, speed=sim.world.route(spec.start_route).speed, replan=back_to_goal)
    limit_s = cfg.time_factor * truth_plan.distance_m / max(sim.world.route(spec.start_route).speed, 0.1) + cfg.time_margin_s
    trace: list[tuple[float, float, bool]] = []
    steps = 0
    reason = "time limit"
    session = NavigationSession(navigator, sim.dt, on_event)
    while obs.t < limit_s:
        truth = sim.truth
        human = driver.update(truth, sim.dt)  # the safety driver decides first, from where the robot is
        command, event = session.step(obs, human is not None)
        if session.arrived:
            # The robot stops where its goal matcher says, even if a person is driving it just then
            # (they would hand back a stopped robot; their time counts against PA either way).
            reason = event.message
            break
        asked = session.needs_person
        if asked is not None:
            driver.ask(asked)
        obs = sim.step(human if human is not None else command)
        steps += 1
        if steps % cfg.trace_every == 0:
            trace.append((round(truth.pose.x, 2), round(truth.pose.y, 2), human is not None))
    truth = sim.truth
    arrived = session.arrived
    error = math.dist(truth.pose.xy, goal_pose.xy)
    heading = abs(math.degrees(wrap_angle(truth.pose.theta - goal_pose.theta)))
    success = arrived and error <= cfg.success_m
    if arrived and not success:
        reason = f"stopped {error:.2f} m from the goal (success needs {cfg.success_m} m)"
    return EpisodeResult(
        spec=spec,
        success=success,
        arrived=arrived,
        reason=reason,
        pa=percentage_autonomy(driver.human_s, obs.t),
        human_s=driver.human_s,
        total_s=obs.t,
        path_m=truth_plan.distance_m,
        driven_m=truth.distance,
        goal_error_m=error,
        heading_error_deg=heading,
        takeovers=[k.to_dict() for k in driver.takeovers],
        relocalisations=navigator.relocalisations,
        steps=steps,
        wall_s=time.perf_counter() - started,
        goal=goal.describe(),
        trace=trace,
        goal_s=goal_s,
    )


LAP_START_LATERAL_M = 0.1  # a lap starts up to this far to either side of the route...
LAP_START_YAW_DEG = 5.0  # ...turned up to this much from it (within the safety driver's hand-back limits)
LAP_START_CLEARANCE_M = 0.3  # and at least this far from any obstacle...
LAP_START_STRAIGHT_M = 1.0  # ...on a straight stretch: the route turns less than 10° within this of the start


def on_straight(line: Polyline, s: float) -> bool:
    """The route turns less than 10° within ``LAP_START_STRAIGHT_M`` of ``s`` (closed routes; an open
    route's every place counts): at a corner the route's heading is undefined."""
    return not line.closed or line.straight_at(s, LAP_START_STRAIGHT_M)


def pickable_goal(image: np.ndarray, camera: CameraSpec, need: int) -> bool:
    """Whether an operator would pick ``image`` as a goal picture: it has twice the keypoints a
    recogniser needs (``need``), and what it needs above the horizon. Below the horizon of a camera
    that looks about level lies the floor, whose tiles, boards and skirting look alike along every
    corridor: a view that has keypoints only there (a blank end wall) shows no place, and no
    recogniser could be calibrated on it."""
    features = describe(image)
    height = features.size[1]
    horizon = height / 2 * (1 + math.tan(math.radians(camera.pitch_deg)) / math.tan(math.radians(camera.vfov_deg) / 2))
    return features.count >= 2 * need and int((features.points[:, 1] < horizon).sum()) >= need


def draw_place(sim: Sim, route: str, rng: np.random.Generator, accept: Callable[[Pose2D], bool] | None = None, tries: int = 50) -> float:
    """Metres along ``route`` of a random place on a straight stretch, at least ``LAP_START_CLEARANCE_M``
    from any obstacle, that ``accept`` (if given) likes; the last one drawn if none is found in ``tries``."""
    r = sim.world.route(route)
    line = Polyline.of(r.waypoints, r.closed)
    s = 0.0
    for _ in range(tries):
        s = float(rng.uniform(0.0, line.length))
        on = line.pose_at(s)
        if on_straight(line, s) and sim.clearance(on) >= LAP_START_CLEARANCE_M and (accept is None or accept(on)):
            return s
    return s


def lap_start(sim: Sim, route: str, seed: int) -> tuple[float, Pose2D]:
    """A lap's start from ``seed``: a uniformly random place along the loop (metres) away from its
    corners, the robot shifted sideways and turned a little from the route there. (At a corner the
    route's heading is undefined: a start there counted as a take-over before the robot moved.)"""
    rng = np.random.default_rng(seed)
    r = sim.world.route(route)
    line = Polyline.of(r.waypoints, r.closed)
    for _ in range(50):
        s = float(rng.uniform(0.0, line.length)) if r.closed else 0.0
        on = line.pose_at(s)
        if not on_straight(line, s):
            continue
        d = float(rng.uniform(-LAP_START_LATERAL_M, LAP_START_LATERAL_M))
        yaw = math.radians(float(rng.uniform(-LAP_START_YAW_DEG, LAP_START_YAW_DEG)))
        pose = Pose2D(on.x - d * math.sin(on.theta), on.y + d * math.cos(on.theta), on.theta + yaw)
        if sim.clearance(pose) >= LAP_START_CLEARANCE_M:
            return s, pose
    return 0.0, line.pose_at(0.0)


@dataclass
class LapResult:
    """One lap of a loop by a vertex controller with the safety driver (Table 1)."""

    route: str
    controller: str
    variation: str
    seed: int
    completed: bool
    pa: float
    human_s: float
    total_s: float
    takeovers: list[dict[str, Any]]
    collisions: int
    wall_s: float
    trace: list[tuple[float, float, bool]] = field(default_factory=list)
    start_m: float = 0.0  # where along the loop the lap started (lap_start)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def run_lap(
    sim: Sim,
    encoder: Any,
    controller: Any,
    route: str,
    seed: int,
    controller_kind: str = "regression",
    safety: SafetySettings | None = None,
    trace_every: int = 5,
) -> LapResult:
    """One lap of ``route`` with ``controller`` driving and the safety driver watching, from a start
    drawn from ``seed`` (:func:`lap_start`): laps of a deterministic simulator from one pose would
    all be the same lap."""
    from tng_studio.navigation.planner import Leg, Plan

    started = time.perf_counter()
    r = sim.world.route(route)
    line = Polyline.of(r.waypoints, r.closed)
    start_m, start = lap_start(sim, route, seed)
    obs = sim.reset(seed, start)
    lap = Plan((Leg(route, start_m, start_m + line.length, line.length, None),))
    driver = SafetyDriver(sim.world, lap, sim.pose, safety, speed=r.speed)
    limit_s = 3.0 * line.length / max(r.speed, 0.1) + 30.0
    trace: list[tuple[float, float, bool]] = []
    collisions = steps = 0
    while obs.t < limit_s and driver.progress_m < line.length - 0.3:
        command = controller.act(encoder.encode(obs.image[None]))
        truth = sim.truth
        human = driver.update(truth, sim.dt)
        obs = sim.step(human if human is not None else command)
        collisions += sim.collision
        steps += 1
        if steps % trace_every == 0:
            trace.append((round(truth.pose.x, 2), round(truth.pose.y, 2), human is not None))
    return LapResult(
        route=route,
        controller=controller_kind,
        variation="",
        seed=seed,
        completed=driver.progress_m >= line.length - 0.3,
        pa=percentage_autonomy(driver.human_s, obs.t),
        human_s=driver.human_s,
        total_s=obs.t,
        takeovers=[k.to_dict() for k in driver.takeovers],
        collisions=collisions,
        wall_s=time.perf_counter() - started,
        trace=trace,
        start_m=round(start_m, 2),
    )
