"""A closed-loop lap of one learned controller in the simulator, scored against its route (ground
truth, for metrics only): how far it got, how far it strayed, whether it collided. The training
jobs and ``tng-studio drive`` measure a controller by it; the navigator never runs it."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.expert import Expert
from sim.geometry import wrap_angle
from sim.sim import Sim
from sim.world import Route
from tng_studio.learning.controllers import Controller, FrameEncoder


@dataclass(frozen=True)
class LapResult:
    """A closed-loop run of a learned controller, scored against the route (ground truth, metrics
    only): how far it got, how far it strayed, whether it collided."""

    steps: int
    progress_m: float
    route_length_m: float
    max_offset_m: float
    mean_offset_m: float
    max_heading_error_deg: float
    collisions: int

    @property
    def completed(self) -> bool:
        return self.progress_m >= self.route_length_m


def drive_lap(
    sim: Sim, encoder: FrameEncoder, controller: Controller, route: Route, seed: int = 0, max_steps: int | None = None
) -> LapResult:
    """Drive one lap of ``route`` with ``controller`` from the route's start, no intervention."""
    judge = Expert(route)  # only to measure progress along the route and distance from it
    obs = sim.reset(seed, route.name)
    judge.reset(sim.pose)
    limit = max_steps or int(3 * judge.line.length / max(route.speed, 0.1) * sim.config.control_hz)
    offsets, heading_err, collisions, steps = [], 0.0, 0, 0
    while judge.progress < judge.line.length and steps < limit:
        command = controller.act(encoder.encode(obs.image[None]))
        obs = sim.step(command)
        steps += 1
        judge.act(sim.pose, sim.dt)  # updates progress; its command is ignored
        truth = sim.truth
        offsets.append(judge.distance_to_route(truth.pose))
        heading_err = max(heading_err, abs(wrap_angle(truth.pose.theta - judge.line.heading_at(judge.s))))
        collisions += truth.collision
        if offsets[-1] > 1.5:  # lost: a safety driver would take over here
            break
    return LapResult(
        steps,
        judge.progress,
        judge.line.length,
        max(offsets, default=0.0),
        float(np.mean(offsets)) if offsets else 0.0,
        math.degrees(heading_err),
        collisions,
    )
