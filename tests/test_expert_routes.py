"""The scripted expert drives every route of every bundled world without touching anything."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from sim.expert import Expert, HumanNoise
from sim.sim import Sim, SimConfig
from sim.world import bundled_worlds, load_world

ROUTES = [(w, r.name) for w in bundled_worlds() for r in load_world(w).routes]


@pytest.fixture(scope="module")
def world_sim() -> Iterator[dict[str, Sim]]:
    """One Sim per world, reused by its routes (building one costs about a second; the routes are
    parametrised world by world, so only one is open at a time)."""
    open_sims: dict[str, Sim] = {}
    yield open_sims
    for sim in open_sims.values():
        sim.close()


@pytest.mark.slow
@pytest.mark.parametrize(("world_name", "route_name"), ROUTES)
def test_expert_drives_a_full_lap_with_no_collision_and_clearance(world_name: str, route_name: str, world_sim: dict[str, Sim]) -> None:
    if world_name not in world_sim:
        for other in world_sim.values():
            other.close()
        world_sim.clear()
        world_sim[world_name] = Sim(load_world(world_name), SimConfig(render=False))
    sim = world_sim[world_name]
    route = sim.world.route(route_name)
    sim.reset(0, route.name)
    expert = Expert(route)
    expert.reset(sim.pose)
    min_clearance, collisions, steps = float("inf"), 0, 0
    while expert.progress < expert.line.length and steps < 5000:
        sim.step(expert.act(sim.pose, sim.dt))
        collisions += sim.collision
        if steps % 2 == 0:  # every 0.2 s (0.14 m at 0.7 m/s): half the cost of the clearance, the same minimum within 0.02 m
            min_clearance = min(min_clearance, sim.clearance(sim.pose))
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
