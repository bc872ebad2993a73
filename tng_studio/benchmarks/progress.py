"""Does the progress watch notice, and only when it should? (``tng-studio bench progress``)

Two measurements, in the simulator without rendering:

- **Nose on a bench**: the robot placed beside a lane, its bumper against the near end of the bench
  nearest the lane (:func:`nose_on_bench`). The expert steering back toward the lane pushes into it:
  for ``--push-s`` seconds without being told to back out (what a DAgger pass stored before), then
  again with the watch, which names the failure, and the expert backing out and driving on.
- **Ordinary laps**: one lap of every route of every bundled world by the expert with a person's
  deviations: how often the watch fires (it should never), and each lap's wheel odometry against
  its route's length (what ``project check`` compares, :data:`~tng_studio.project_check.PASS_LENGTH_TOLERANCE`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

from sim.expert import Expert, HumanNoise
from sim.geometry import Polyline, wrap_angle
from sim.robot import ROBOT_LENGTH
from sim.sim import Sim, SimConfig
from sim.world import Pose2D, World, bundled_worlds, load_world
from tng_studio.teach import STUCK_WINDOW_S, ProgressWatch

BESIDE_LANE_M = 0.6  # how far off the lane the robot stands nose-on: more than DAgger's take-over distance


def nose_on_bench(world: World, route_name: str, lateral: float = BESIDE_LANE_M) -> Pose2D:
    """A pose ``lateral`` metres beside ``route_name``'s lane (toward the bench nearest it), heading
    along the lane, its bumper 2 cm short of that bench's near end: the expert steering back toward
    the lane from here pushes into the bench."""
    line = Polyline.of(world.route(route_name).waypoints, world.route(route_name).closed)
    bench = min((p for p in world.props if p.kind == "bench"), key=lambda p: line.project(p.pose.xy)[1])
    s, _ = line.project(bench.pose.xy)
    heading = line.heading_at(s)
    if abs(math.sin(wrap_angle(bench.pose.theta - heading))) > 0.01:
        raise ValueError(f"the bench nearest {route_name} does not lie along its lane")
    lane = line.point_at(s)
    side = math.copysign(1.0, math.sin(math.atan2(bench.pose.y - lane[1], bench.pose.x - lane[0]) - heading))
    back = bench.size[0] / 2 + ROBOT_LENGTH / 2 + 0.02
    x = lane[0] - back * math.cos(heading) - side * lateral * math.sin(heading)
    y = lane[1] - back * math.sin(heading) + side * lateral * math.cos(heading)
    return Pose2D(float(x), float(y), heading)


@dataclass(frozen=True)
class Pushing:
    seconds: float
    commanded: tuple[float, float]  # the expert's (v, ω) on the last step
    wheel_m: float  # wheel odometry
    moved_m: float  # the robot's true travel


@dataclass(frozen=True)
class Recovery:
    noticed_s: float  # seconds from the start until the watch named the failure
    reason: str
    back_out_s: float  # backing out and turning toward the lane
    driven_m: float  # route progress in the ``after_s`` seconds that followed
    after_s: float
    fired_after: int  # times the watch fired while it drove on
    collisions_after: int  # steps touching anything while it drove on


@dataclass(frozen=True)
class Lap:
    world: str
    route: str
    route_m: float
    wheel_m: float
    fired: int


def push(sim: Sim, route_name: str, start: Pose2D, seconds: float) -> Pushing:
    """The expert without the watch, from ``start``, for ``seconds``."""
    sim.reset(0, start)
    expert = Expert(sim.world.route(route_name))
    expert.reset(sim.pose)
    command = expert.act(sim.pose, sim.dt)
    for _ in range(round(seconds / sim.dt)):
        command = expert.act(sim.pose, sim.dt)
        obs = sim.step(command)
    return Pushing(seconds, (command.v, command.w), obs.odometry.distance, sim.truth.distance)


def recover(sim: Sim, route_name: str, start: Pose2D, after_s: float = 20.0) -> Recovery:
    """The expert with the watch: until it fires, then backing out, then ``after_s`` of driving on."""
    sim.reset(0, start)
    expert, watch = Expert(sim.world.route(route_name)), ProgressWatch(sim.dt, sim.config.limits.track)
    expert.reset(sim.pose)
    reason, steps = None, 0
    while reason is None and steps < 600:
        command = expert.act(sim.pose, sim.dt)
        obs = sim.step(command)
        steps += 1
        reason = watch.update(command, obs.odometry, sim.pose)
    noticed = steps * sim.dt
    expert.back_out(sim.pose)
    backing = 0
    while (command := expert.act(sim.pose, sim.dt)) and expert.recovering:
        sim.step(command)
        backing += 1
    expert.reset(sim.pose)
    watch.clear()
    fired = collisions = 0
    for _ in range(round(after_s / sim.dt)):
        command = expert.act(sim.pose, sim.dt)
        obs = sim.step(command)
        fired += watch.update(command, obs.odometry, sim.pose) is not None
        collisions += sim.collision
    return Recovery(noticed, reason or "never noticed", backing * sim.dt, expert.progress, after_s, fired, collisions)


def lap(sim: Sim, route_name: str, seed: int) -> Lap:
    """One lap of ``route_name`` by the expert with a person's deviations, watched."""
    route = sim.world.route(route_name)
    obs = sim.reset(seed, route_name)
    expert, watch = Expert(route, noise=HumanNoise(), seed=seed), ProgressWatch(sim.dt, sim.config.limits.track)
    expert.reset(sim.pose)
    fired, limit = 0, int(4 * expert.line.length / route.speed / sim.dt)
    for _ in range(limit):
        if expert.progress >= expert.line.length:
            break
        command = expert.act(sim.pose, sim.dt)
        obs = sim.step(command)
        fired += watch.update(command, obs.odometry, sim.pose) is not None
    return Lap(sim.world.name, route_name, expert.line.length, obs.odometry.distance, fired)


def run(worlds: Sequence[str] | None = None, seed: int = 0, push_s: float = 30.0) -> tuple[Pushing, Recovery, list[Lap]]:
    office = load_world("office")
    with Sim(office, SimConfig(render=False)) as sim:
        start = nose_on_bench(office, "T1")
        pushing, recovery = push(sim, "T1", start, push_s), recover(sim, "T1", start)
    laps = []
    for name in worlds or bundled_worlds():
        world = load_world(name)
        with Sim(world, SimConfig(render=False)) as sim:
            laps += [lap(sim, r.name, seed) for r in world.routes]
    return pushing, recovery, laps


def format_report(pushing: Pushing, recovery: Recovery, laps: Sequence[Lap], seconds: float) -> str:
    v, w = pushing.commanded
    out = [
        f"nose on the bench beside office T1 ({BESIDE_LANE_M} m off the lane):",
        f"  without the watch: {pushing.seconds:.0f} s commanding ({v:.2f} m/s, {w:.2f} rad/s): "
        f"wheel odometry {pushing.wheel_m:.1f} m, the robot moved {pushing.moved_m:.2f} m",
        f"  with it: noticed after {recovery.noticed_s:.1f} s (window {STUCK_WINDOW_S:.1f} s): {recovery.reason}",
        f"  backed out and turned in {recovery.back_out_s:.1f} s, then {recovery.driven_m:.1f} m along the route in "
        f"{recovery.after_s:.0f} s ({recovery.fired_after} more firings, {recovery.collisions_after} steps touching)",
        f"expert laps with a person's deviations ({len(laps)} routes):",
        f"  {'world':8} {'route':6} {'route m':>8} {'wheel m':>8} {'ratio':>6} {'fired':>5}",
    ]
    out += [f"  {x.world:8} {x.route:6} {x.route_m:8.1f} {x.wheel_m:8.1f} {x.wheel_m / x.route_m:6.3f} {x.fired:5d}" for x in laps]
    ratios = [x.wheel_m / x.route_m for x in laps]
    out.append(f"  wheel odometry / route length: {min(ratios):.3f} to {max(ratios):.3f}; watch fired {sum(x.fired for x in laps)} times")
    out.append(f"({seconds:.0f} s)")
    return "\n".join(out)


def main(worlds: Sequence[str] | None = None, seed: int = 0) -> str:
    started = time.perf_counter()
    pushing, recovery, laps = run(worlds, seed)
    return format_report(pushing, recovery, laps, time.perf_counter() - started)
