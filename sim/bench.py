"""Simulator benchmark: render cost per resolution, physics rate, and the real-time factor of an
expert lap beside the render-only floor measured in the same run.

    python -m sim.bench [--world office] [--route T1] [--json] [--quick]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from sim.bullet import BulletScene
from sim.expert import Expert
from sim.geometry import Polyline
from sim.robot import CameraSpec
from sim.sim import Sim, SimConfig
from sim.world import Pose2D, World, load_world

RESOLUTIONS = ((160, 120), (320, 240), (640, 480))


@dataclass(frozen=True)
class SimBenchmark:
    world: str
    route: str
    render_ms: dict[str, float]  # "WxH" -> mean milliseconds per frame
    physics_steps_per_s: float  # 240 Hz steps of the driving Husky in the world
    lap_sim_s: float  # simulated seconds of the expert lap
    lap_wall_s: float  # wall seconds of the full loop (physics, render, expert)
    render_only_wall_s: float  # wall seconds to render the lap's frames alone
    real_time_factor: float  # lap_sim_s / lap_wall_s
    render_floor_rtf: float  # lap_sim_s / render_only_wall_s
    loop_over_floor: float  # lap_wall_s / render_only_wall_s (target <= 1.3)
    control_hz: int
    camera: str


def _poses_along(world: World, route: str, n: int) -> list[Pose2D]:
    r = world.route(route)
    line = Polyline.of(r.waypoints, r.closed)
    return [line.pose_at(float(s)) for s in np.linspace(0, line.length, n, endpoint=False)]


def bench_render(world: World, route: str, resolutions: Sequence[tuple[int, int]], frames: int) -> dict[str, float]:
    poses = _poses_along(world, route, frames)
    out = {}
    for w, h in resolutions:
        scene = BulletScene(world, CameraSpec(width=w, height=h), tile=2.0)
        try:
            scene.render(poses[0])
            t = time.perf_counter()
            for pose in poses:
                scene.render(pose)
            out[f"{w}x{h}"] = (time.perf_counter() - t) / len(poses) * 1000
        finally:
            scene.close()
    return out


def bench_physics(sim: Sim, route: str, steps: int) -> float:
    sim.reset(0, route)
    sim.scene.set_wheel_speeds(3.0, 3.5)
    t = time.perf_counter()
    sim.scene.step_physics(steps)
    return steps / (time.perf_counter() - t)


def bench_lap(sim: Sim, route: str, max_steps: int) -> tuple[float, float, float]:
    """Drive one expert lap (or ``max_steps``); then render the same poses alone.
    Returns (sim seconds, loop wall seconds, render-only wall seconds)."""
    expert = Expert(sim.world.route(route))
    sim.reset(0, route)
    expert.reset(sim.truth.pose)
    poses, steps = [], 0
    t = time.perf_counter()
    while expert.progress < expert.line.length and steps < max_steps:
        sim.step(expert.act(sim.pose, sim.dt))
        poses.append(sim.pose)
        steps += 1
    loop_wall = time.perf_counter() - t
    t = time.perf_counter()
    for pose in poses:
        sim.render(pose)
    render_wall = time.perf_counter() - t
    return steps * sim.dt, loop_wall, render_wall


def run(world_name: str = "office", route: str | None = None, quick: bool = False) -> SimBenchmark:
    world = load_world(world_name)
    route = route or world.routes[0].name
    world.route(route)  # fail early with the list of routes
    render = bench_render(world, route, RESOLUTIONS[:2] if quick else RESOLUTIONS, 20 if quick else 60)
    config = SimConfig()
    with Sim(world, config) as sim:
        physics = bench_physics(sim, route, 480 if quick else 2400)
        lap_sim, lap_wall, render_wall = bench_lap(sim, route, 150 if quick else 100_000)
    return SimBenchmark(
        world=world_name,
        route=route,
        render_ms={k: round(v, 2) for k, v in render.items()},
        physics_steps_per_s=round(physics),
        lap_sim_s=round(lap_sim, 1),
        lap_wall_s=round(lap_wall, 2),
        render_only_wall_s=round(render_wall, 2),
        real_time_factor=round(lap_sim / lap_wall, 2),
        render_floor_rtf=round(lap_sim / render_wall, 2),
        loop_over_floor=round(lap_wall / render_wall, 3),
        control_hz=config.control_hz,
        camera=f"{config.camera.width}x{config.camera.height}",
    )


def format_report(b: SimBenchmark) -> str:
    lines = [f"sim benchmark: world {b.world}, route {b.route}, control {b.control_hz} Hz, camera {b.camera}"]
    for res, ms in b.render_ms.items():
        lines.append(f"  render {res:>8}: {ms:7.2f} ms/frame")
    lines += [
        f"  physics (240 Hz steps, Husky driving): {b.physics_steps_per_s:,.0f} steps/s",
        f"  expert lap: {b.lap_sim_s:.1f} s simulated in {b.lap_wall_s:.2f} s -> real-time factor {b.real_time_factor:.2f}",
        f"  render-only floor: {b.render_only_wall_s:.2f} s -> {b.render_floor_rtf:.2f}x real time",
        f"  loop / render-only: {b.loop_over_floor:.3f} (target <= 1.3); real-time factor target >= 8",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--world", default="office")
    parser.add_argument("--route", default=None, help="route for the lap (default: the world's first)")
    parser.add_argument("--quick", action="store_true", help="fewer frames and a partial lap (a smoke run)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args(argv)
    result = run(args.world, args.route, args.quick)
    print(json.dumps(asdict(result), indent=2) if args.json else format_report(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
