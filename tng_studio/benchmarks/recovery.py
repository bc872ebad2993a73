"""How far off its lane a trajectory's controller still finds its way back (``tng-studio bench recovery``).

Navigation hands a vertex controller states its expert passes rarely show: after a turn in place
at a crossing the robot stands beside the target's lane and turned from it; after a person hands
back, wherever they left it. Each trial starts the controller at a place on a straight stretch of
its route, shifted sideways by one of :data:`LEVELS`' offsets and turned by its yaw (sides and
signs alternate, so half the turns face toward the lane and half away), clear of furniture, and
drives with nothing else steering for :data:`DRIVE_M` of route progress. The controller
**recovers** when it then is within :data:`BACK_M` and :data:`BACK_DEG` of the lane, having never
been more than :data:`LOST_M` off it nor pushed against anything for :data:`STUCK_S`.

The starts come from the seed, so two controllers (two trainings of a project, or two projects of
one world) are compared on the same trials.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from sim.expert import Expert
from sim.geometry import Polyline, wrap_angle
from sim.sim import Sim, SimConfig
from sim.world import Pose2D, Route, load_world

if TYPE_CHECKING:
    from tng_studio.learning.controllers import Controller

# (sideways metres, degrees turned): what a small slip, a turn at a crossing that ends off the
# lane, and a hand-back at the safety driver's limit (0.5 m, 45°) leave a controller with.
LEVELS = ((0.3, 10.0), (0.6, 20.0), (0.9, 30.0))
DRIVE_M = 10.0  # route progress each trial drives for
BACK_M = 0.2  # at the end, this close to the lane...
BACK_DEG = 10.0  # ...and this well aligned with it: recovered
LOST_M = 1.5  # further than this from the lane: lost (a safety driver would take over)
STUCK_S = 5.0  # this long without 0.2 m of progress: stuck against something
TIME_FACTOR = 3.0  # a trial ends after this many times DRIVE_M at the route's speed (plus 10 s)


@dataclass(frozen=True)
class Trial:
    trajectory: str
    lateral_m: float  # signed: + is to the left of the route
    yaw_deg: float  # signed: + is counter-clockwise
    start_m: float
    recovered: bool
    outcome: str  # recovered, off (ended off the lane), lost, stuck, time
    end_offset_m: float
    end_heading_deg: float
    max_offset_m: float
    back_within_m: float | None  # route metres until first within BACK_M of the lane (None: never)
    contact_steps: int


def _start(sim: Sim, line: Polyline, rng: np.random.Generator, lateral: float, yaw: float) -> tuple[float, Pose2D] | None:
    from tng_studio.navigation.episode import LAP_START_CLEARANCE_M, on_straight  # as a Table 1 lap starts

    for _ in range(80):
        s = float(rng.uniform(0.0, line.length - (0.0 if line.closed else DRIVE_M + 1.0)))
        if not on_straight(line, s) or not on_straight(line, s + 1.0):
            continue
        on = line.pose_at(s)
        pose = Pose2D(on.x - lateral * math.sin(on.theta), on.y + lateral * math.cos(on.theta), on.theta + math.radians(yaw))
        if sim.clearance(pose) >= LAP_START_CLEARANCE_M:
            return s, pose
    return None


def run_trial(
    sim: Sim,
    encode: Any,
    controller: Controller,
    route: Route,
    name: str,
    start_m: float,
    pose: Pose2D,
    lateral: float,
    yaw: float,
    seed: int,
) -> Trial:
    """One trial from ``pose`` (``start_m`` along ``route``, offset ``lateral`` m and ``yaw`` degrees)."""
    judge = Expert(route)  # measures progress along the route and the distance from it; its command is ignored
    obs = sim.reset(seed, pose)
    judge.reset(Polyline.of(route.waypoints, route.closed).pose_at(start_m))
    reset = getattr(controller, "reset", None)
    if callable(reset):
        reset()
    limit_s = TIME_FACTOR * DRIVE_M / max(route.speed, 0.1) + 10.0
    max_off, back_within, contact = 0.0, None, 0
    best, best_t = judge.progress, 0.0
    outcome = "time"
    while obs.t < limit_s:
        obs = sim.step(controller.act(encode(obs.image[None])))
        truth = sim.truth
        judge.act(truth.pose, sim.dt)
        off = judge.distance_to_route(truth.pose)
        max_off = max(max_off, off)
        contact += int(truth.collision)
        if back_within is None and off <= BACK_M:
            back_within = judge.progress
        if judge.progress > best + 0.2:
            best, best_t = judge.progress, obs.t
        if off > LOST_M:
            outcome = "lost"
            break
        if obs.t - best_t > STUCK_S:
            outcome = "stuck"
            break
        if judge.progress >= DRIVE_M:
            outcome = "end"
            break
    truth = sim.truth
    off = judge.distance_to_route(truth.pose)
    heading = abs(math.degrees(wrap_angle(truth.pose.theta - judge.line.heading_at(judge.s))))
    recovered = outcome == "end" and off <= BACK_M and heading <= BACK_DEG
    if outcome == "end":
        outcome = "recovered" if recovered else "off"
    return Trial(
        name,
        lateral,
        yaw,
        round(start_m, 2),
        recovered,
        outcome,
        round(off, 3),
        round(heading, 1),
        round(max_off, 3),
        None if back_within is None else round(back_within, 2),
        contact,
    )


def run_recovery(store: Any, trajectories: list[str] | None, starts: int, seed: int, controller_kind: str = "regression") -> list[Trial]:
    """``starts`` trials per level of :data:`LEVELS` for each trajectory's newest ``controller_kind``
    controller (every trajectory with one when ``trajectories`` is None), in the project's world."""
    from tng_studio.errors import TngError

    world = load_world(store.world)
    chosen = [t for t in store.trajectories() if trajectories is None or t.name in trajectories]
    if trajectories is not None and len(chosen) != len(set(trajectories)):
        known = ", ".join(t.name for t in store.trajectories())
        raise TngError(f"--trajectory {', '.join(trajectories)}: not all are trajectories of {store.name!r} (known: {known})")
    newest = {t.id: m for t in chosen if (m := store.current_model(controller_kind, t.id)) is not None}
    trained = [t for t in chosen if t.route and t.id in newest]
    if not trained:
        raise TngError(
            f"{store.name!r}: no trajectory{' of those named' if trajectories else ''} has a {controller_kind} controller and a "
            f"simulator route to start it on; tng-studio train --project {store.name} --kind {controller_kind}"
        )
    from tng_studio.learning.controllers import load_controller  # torch: only once there is something to measure
    from tng_studio.learning.encoder import load_encoder

    encoder = load_encoder()
    size = (int(encoder.input_size[0]), int(encoder.input_size[1]))
    trials: list[Trial] = []
    with Sim(world, SimConfig()) as sim:
        sim.reset(seed)
        for t in trained:
            controller = load_controller(store, newest[t.id], encoder.id, size)
            route = world.route(t.route)
            line = Polyline.of(route.waypoints, route.closed)
            rng = np.random.default_rng([seed, t.id])
            for lateral, yaw in LEVELS:
                for k in range(starts):
                    side = 1.0 if k % 2 == 0 else -1.0
                    turn = 1.0 if (k // 2) % 2 == 0 else -1.0
                    placed = _start(sim, line, rng, side * lateral, turn * yaw)
                    if placed is None:
                        continue
                    s, pose = placed
                    trials.append(run_trial(sim, encoder.encode, controller, route, t.name, s, pose, side * lateral, turn * yaw, seed + k))
    return trials


def summarise(trials: list[Trial]) -> dict[str, Any]:
    rows: dict[str, Any] = {}
    for t in trials:
        level = f"{abs(t.lateral_m):.1f} m, {abs(t.yaw_deg):.0f} deg"
        row = rows.setdefault(t.trajectory, {}).setdefault(level, {"trials": 0, "recovered": 0, "outcomes": {}})
        row["trials"] += 1
        row["recovered"] += int(t.recovered)
        row["outcomes"][t.outcome] = row["outcomes"].get(t.outcome, 0) + 1
    total = len(trials)
    return {"recovered": sum(t.recovered for t in trials), "trials": total, "by_trajectory": rows}


def main(args: Any) -> int:
    from tng_studio.projects import open_project

    started = time.perf_counter()
    with open_project(args.project) as store:
        trials = run_recovery(store, args.trajectory, args.starts, args.seed, args.controller)
    summary = summarise(trials)
    summary["seconds"] = round(time.perf_counter() - started, 1)
    if args.json:
        print(json.dumps({**summary, "trials_detail": [asdict(t) for t in trials]}))
        return 0
    levels = [f"{lat:.1f} m, {yaw:.0f} deg" for lat, yaw in LEVELS]
    print(
        f"recovery of {args.controller} controllers in {args.project}: {DRIVE_M:.0f} m from a start off the lane; "
        f"recovered = within {BACK_M} m and {BACK_DEG:.0f} deg at the end"
    )
    print(f"{'trajectory':<12}" + "".join(f"{lv:>18}" for lv in levels))
    for name, row in summary["by_trajectory"].items():
        cells = []
        for lv in levels:
            c = row.get(lv)
            cells.append(f"{c['recovered']}/{c['trials']}" if c else "-")
        print(f"{name:<12}" + "".join(f"{c:>18}" for c in cells))
    failed: dict[str, int] = {}
    for t in trials:
        if not t.recovered:
            failed[t.outcome] = failed.get(t.outcome, 0) + 1
    print(
        f"all: {summary['recovered']}/{summary['trials']} recovered; not recovered: "
        f"{', '.join(f'{n} {k}' for k, n in sorted(failed.items())) or 'none'}; {summary['seconds']:.0f} s"
    )
    return 0
