"""The scripted expert drives every route of both bundled worlds without touching anything."""

from __future__ import annotations

import pytest

from sim.expert import Expert, HumanNoise
from sim.sim import Sim, SimConfig
from sim.world import bundled_worlds, load_world

ROUTES = [(w, r.name) for w in ("office", "loops") if w in bundled_worlds() for r in load_world(w).routes]


@pytest.mark.slow
@pytest.mark.parametrize(("world_name", "route_name"), ROUTES)
def test_expert_drives_a_full_lap_with_no_collision_and_clearance(world_name: str, route_name: str) -> None:
    world = load_world(world_name)
    route = world.route(route_name)
    with Sim(world, SimConfig(render=False)) as sim:
        sim.reset(0, route.name)
        expert = Expert(route)
        expert.reset(sim.pose)
        min_clearance, collisions, steps = float("inf"), 0, 0
        while expert.progress < expert.line.length and steps < 5000:
            sim.step(expert.act(sim.pose, sim.dt))
            truth = sim.truth
            min_clearance = min(min_clearance, truth.clearance)
            collisions += truth.collision
            steps += 1
        assert expert.progress >= expert.line.length, f"lap not finished in {steps} steps"
        assert collisions == 0
        assert min_clearance >= 0.25, min_clearance


def test_noisy_expert_deviates_but_stays_safe(office) -> None:  # type: ignore[no-untyped-def]
    route = office.route("T1")
    with Sim(office, SimConfig(render=False)) as sim:
        sim.reset(0, route.name)
        expert = Expert(route, noise=HumanNoise(), seed=5)
        offsets, collisions = [], 0
        for _ in range(400):
            sim.step(expert.act(sim.pose, sim.dt))
            offsets.append(expert.distance_to_route(sim.pose))
            collisions += sim.truth.collision
        assert collisions == 0
        assert 0.03 < max(offsets) < 0.5


def test_expert_rejoins_from_off_the_route(office) -> None:  # type: ignore[no-untyped-def]
    from sim.world import Pose2D

    route = office.route("T5")
    with Sim(office, SimConfig(render=False)) as sim:
        sim.reset(0, Pose2D(12.0, 2.6, 3.0))  # 0.65 m off the lane, facing backwards
        expert = Expert(route)
        for _ in range(100):
            sim.step(expert.act(sim.pose, sim.dt))
        assert expert.distance_to_route(sim.pose) < 0.15
        assert abs(((sim.pose.theta - route_heading(expert)) + 3.14159) % 6.28318 - 3.14159) < 0.3


def route_heading(expert: Expert) -> float:
    return expert.line.heading_at(expert.s)
