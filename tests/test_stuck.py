"""DAgger that notices: a simulated pass that stops making progress (the robot pushed nose-on into a
bench beside its lane, the wheels slipping) is discarded with its reason, the expert backs out and
a new pass is driven, so no stuck pass is ever stored as complete; and ``project check`` flags a
pass whose odometry length is far from its route's, naming the command that discards it."""

from __future__ import annotations

import itertools
import math
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from sim.expert import Expert, ExpertConfig, HumanNoise
from sim.robot import CameraSpec, Command
from sim.sim import Sim, SimConfig
from sim.world import World
from tng_studio.benchmarks.progress import nose_on_bench
from tng_studio.learning.dagger import DaggerSettings, dagger_episode
from tng_studio.project_check import PASS_LENGTH_TOLERANCE, check_project
from tng_studio.store import ProjectStore
from tng_studio.teach import STUCK_ATTEMPTS, STUCK_WINDOW_S, ProgressWatch, TeachingService, drive_expert_lap


@pytest.fixture(scope="module")
def sim(office: World) -> Iterator[Sim]:
    """One simulator of the office for the module (building one costs seconds; every test resets
    it), with a small camera: these tests record a lap of frames, and look at none."""
    with Sim(office, SimConfig(camera=CameraSpec(width=40, height=30))) as s:
        yield s


def test_nose_on_a_bench_the_expert_pushes_on_until_told_to_back_out_then_drives_clear(office: World, sim: Sim) -> None:
    route = office.route("T1")
    sim.reset(0, nose_on_bench(office, "T1"))
    expert, watch = Expert(route), ProgressWatch(sim.dt, sim.config.limits.track)
    expert.reset(sim.pose)
    start, why = sim.pose, None
    for _ in range(40):
        command = expert.act(sim.pose, sim.dt)
        assert command.v > 0 and command.w > 0  # forward-left, toward the lane, into the bench
        obs = sim.step(command)
        why = why or watch.update(command, obs.odometry, sim.pose)
    assert sim.collision and math.dist(sim.pose.xy, start.xy) < 0.1 and obs.odometry.distance > 2.0  # the wheels slip
    assert why is not None and "slipped" in why
    expert.back_out(sim.pose)
    steps = 0
    while (command := expert.act(sim.pose, sim.dt)) and expert.recovering:
        assert command.v <= 0  # backs straight out, then turns on the spot
        sim.step(command)
        steps += 1
    assert steps < 100 and not sim.collision
    expert.reset(sim.pose)
    watch.clear()
    for _ in range(150):
        command = expert.act(sim.pose, sim.dt)
        obs = sim.step(command)
        assert watch.update(command, obs.odometry, sim.pose) is None
        assert not sim.collision
    assert expert.progress > 8.0 and expert.distance_to_route(sim.pose) < 0.15


def test_the_watch_is_silent_over_a_lap_driven_with_a_persons_deviations_corners_and_standstills(office: World, sim: Sim) -> None:
    route = office.route("T1")
    sim.reset(3, "T1")
    expert, watch = Expert(route, noise=HumanNoise(), seed=3), ProgressWatch(sim.dt, sim.config.limits.track)
    expert.reset(sim.pose)
    step = 0
    while expert.progress < expert.line.length:
        # Standing still by command, as a driver waiting, is no failure.
        command = Command(0.0, 0.0) if 100 <= step < 160 else expert.act(sim.pose, sim.dt)
        step += 1
        obs = sim.step(command)
        assert watch.update(command, obs.odometry, sim.pose) is None, (step, sim.pose)


def test_an_expert_pass_pushed_into_a_bench_is_discarded_with_its_reason_and_driven_again(office: World, sim: Sim, tmp_path: Path) -> None:
    route = office.route("T1")
    with ProjectStore.create(tmp_path / "stuck", "office") as store:
        service = TeachingService(store, sim)
        service.last_observation = sim.reset(0, nose_on_bench(office, "T1"))
        summary = drive_expert_lap(service, Expert(route), route, started=0.0)
        (reason,) = summary.discarded
        assert reason.startswith("pass 1 of T1 discarded 0.0 m of 63.6 m round the route: the robot stopped making progress")
        assert "slipped" in reason
        passes = store.passes("T1", include_discarded=True)
        assert [(p.number, p.status) for p in passes] == [(1, "discarded"), (2, "complete")]
        assert passes[0].frame_count == 0 and not list((store.root / "images" / f"{passes[0].id:06d}").glob("*.jpg"))
        lap = passes[1]
        assert summary.number == 2 and abs(lap.distance - 63.6) < PASS_LENGTH_TOLERANCE * 63.6 / 5
        assert check_project(store).lengths == ()


def scripted_learner(command: Command):  # type: ignore[no-untyped-def]
    """A learner that ignores the image and drives ``command`` (here: on toward the bench)."""
    return lambda image: command


def test_a_dagger_pass_pushed_into_a_bench_is_discarded_and_a_full_pass_is_stored(office: World, sim: Sim, tmp_path: Path) -> None:
    route = office.route("T1")
    settings = DaggerSettings(laps_per_iteration=0.1)
    with ProjectStore.create(tmp_path / "dagger", "office") as store:
        service = TeachingService(store, sim)
        service.last_observation = sim.reset(0, nose_on_bench(office, "T1"))
        rng = np.random.default_rng(0)
        episode = dagger_episode(service, "T1", route, scripted_learner(Command(0.5, 0.0)), lambda: False, settings, 0, 100, rng.random)
        (reason,) = episode.discarded
        assert reason.startswith("pass 1 of T1 discarded 0.0 m of 6.4 m round the route: the robot stopped making progress")
        passes = store.passes("T1", include_discarded=True)
        assert [(p.number, p.status, p.driver) for p in passes] == [(1, "discarded", "dagger"), (2, "complete", "dagger")]
        stored = passes[1]
        assert episode.pass_id == stored.id and episode.frames == stored.frame_count > 60
        # Its odometry is the drive it made, not wheels spinning against the bench.
        frames = store.frames(stored.id)
        true_path = sum(math.dist((a.gt_x, a.gt_y), (b.gt_x, b.gt_y)) for a, b in itertools.pairwise(frames))  # type: ignore[arg-type]
        assert stored.distance == pytest.approx(true_path, rel=0.1) and stored.distance < 6.4 * 1.2


def test_a_dagger_pass_whose_expert_cannot_get_clear_is_never_stored(office: World, sim: Sim, tmp_path: Path) -> None:
    """An expert that does not back out (no distance to back, no turn) pushes into the bench again
    every time: every attempt is discarded with its reason and nothing is stored complete."""
    route = office.route("T1")
    with ProjectStore.create(tmp_path / "dagger", "office") as store:
        service = TeachingService(store, sim)
        service.last_observation = sim.reset(0, nose_on_bench(office, "T1"))
        stubborn = Expert(route, ExpertConfig(back_out_m=0.0, realign=math.pi))
        learner = scripted_learner(Command(0.5, 0.0))
        episode = dagger_episode(service, "T1", route, learner, lambda: False, DaggerSettings(), 0, 100, lambda: 1.0, expert=stubborn)
        assert episode.pass_id is None and episode.frames == 0 and len(episode.discarded) == STUCK_ATTEMPTS
        assert all("stopped making progress" in r for r in episode.discarded)
        assert [p.status for p in store.passes("T1", include_discarded=True)] == ["discarded"] * STUCK_ATTEMPTS
        assert sim.truth.t < STUCK_ATTEMPTS * (STUCK_WINDOW_S + 10)


def record_pass(store: ProjectStore, trajectory: str, metres: float, frames: int = 20, driver: str = "dagger") -> int:
    """A complete pass of ``trajectory`` through the store's API, its odometry ``metres`` long."""
    p = store.start_pass(trajectory, driver)  # type: ignore[arg-type]
    image = np.full((48, 64, 3), 128, np.uint8)
    for k in range(frames):
        d = metres * k / (frames - 1)
        store.add_frame(p.id, image, 0.1 * k, 0.6, 0.0, (d, 0.0, 0.0, d), driver)  # type: ignore[arg-type]
    store.finish_pass(p.id)
    return p.id


def test_check_flags_a_pass_whose_odometry_is_far_from_its_route_and_discard_clears_it(tmp_path: Path) -> None:
    with ProjectStore.create(tmp_path / "proj", "office") as store:
        store.add_trajectory("T1", world="office", route="T1")  # a 63.6 m loop
        good = record_pass(store, "T1", 64.5, driver="expert")
        bad = record_pass(store, "T1", 248.0)
        short = record_pass(store, "T1", 20.0)
        report = check_project(store)
        assert [(lp.pass_.id, lp.trajectory) for lp in report.lengths] == [(bad, "T1"), (short, "T1")] and not report.ok
        assert good not in [lp.pass_.id for lp in report.lengths]
        lines = report.lines()
        assert (
            f"pass {bad} (T1 pass 2, driven by dagger): 248.0 m of wheel odometry for a lap of 63.6 m, 184.4 m more "
            f"(3.9 times its length) (route T1 of world office); its frames and edge weights are wrong: "
            f"discard it with `tng-studio project discard proj {bad}`"
        ) in lines
        (flagged,) = [line for line in lines if line.startswith(f"pass {short} (T1 pass 3, driven by dagger): 20.0 m")]
        assert "43.6 m less (31% of its length)" in flagged
        # A trajectory taught without a simulator route is measured against the median of its passes.
        store.add_trajectory("hall")
        for metres in (30.0, 31.0, 29.5):
            record_pass(store, "hall", metres, driver="operator")
        odd = record_pass(store, "hall", 90.0, driver="operator")
        assert [lp.pass_.id for lp in check_project(store).lengths] == [bad, short, odd]
    env = {**os.environ, "TNG_PROJECTS": str(tmp_path)}
    show = subprocess.run([sys.executable, "-m", "tng_studio", "project", "show", "proj"], env=env, capture_output=True, text=True)
    assert show.returncode == 0, show.stderr
    far = "3 (T1 pass 2: 248.0 m of 63.6 m, T1 pass 3: 20.0 m of 63.6 m, hall pass 4: 90.0 m of 31.0 m)"
    assert f"passes far from their route's length: {far}" in show.stdout
    for pid in (bad, short, odd):
        command = [sys.executable, "-m", "tng_studio", "project", "discard", "proj", str(pid)]
        out = subprocess.run(command, env=env, capture_output=True, text=True)
        assert out.returncode == 0 and f"discarded pass {pid} (" in out.stdout, out.stderr
    with ProjectStore.open(tmp_path / "proj") as store:
        assert check_project(store).ok
