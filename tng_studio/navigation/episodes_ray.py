"""Navigation episodes of an experiment in parallel on a Ray cluster (``experiment navigation --ray``).

The episodes' specs are drawn first, from the seed, on the head (:mod:`~tng_studio.navigation.experiments`);
each episode then resets the simulator from its own spec, so it drives the same wherever and in
whatever order it runs. :class:`RayEpisodes` starts one :class:`EpisodeWorker` actor per CPU of the
cluster (at most one per episode): each loads the models once, from a read-only copy of the
project's database and the project's files, and builds its own simulator; the head hands each
free actor the next episode, the longest planned paths first, and collects the results in the
specs' order. Only the head writes (the run folder and its ``results.json``).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from typing import Any, cast

import ray

from sim.geometry import Polyline
from sim.sim import Sim, SimConfig
from sim.world import World
from tng_studio.errors import TngError
from tng_studio.learning.encoder import set_session_threads
from tng_studio.navigation.bundle import NavigationModels
from tng_studio.navigation.episode import EpisodeResult, EpisodeSettings, EpisodeSpec, run_episode
from tng_studio.navigation.planner import GraphEdge, PlanError
from tng_studio.navigation.safety import SafetySettings, plan_truth
from tng_studio.ray_cluster import cluster
from tng_studio.store import ProjectStore

# An episode computes on one thread (episode.one_thread, the same numbers with any thread count);
# an actor holds one CPU, so its numeric libraries' thread pools get one thread too and no idle
# pool thread spins on the CPU of the actor beside it.
EPISODE_ENV = {"env_vars": {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}}


def longest_first(store: ProjectStore, world: World, specs: Sequence[EpisodeSpec]) -> list[int]:
    """The specs' indices, the longest planned path (on the taught graph, as the episode plans it)
    first. An episode's time grows with its path, so handing the long ones out first leaves only
    short ones for the end, when the other actors have nothing left to do; a pair the graph cannot
    plan fails at once and goes last."""
    names = {t.id: t.name for t in store.trajectories()}
    edges = [GraphEdge.of(e, names) for e in store.edges() if e.at_m is not None and e.src in names and e.dst in names]

    def planned_m(spec: EpisodeSpec) -> float:
        start, goal = world.route(spec.start_route), world.route(spec.goal_route)
        try:
            return plan_truth(
                world,
                edges,
                Polyline.of(start.waypoints, start.closed).pose_at(spec.start_m),
                Polyline.of(goal.waypoints, goal.closed).pose_at(spec.goal_m),
                spec.start_route,
                spec.goal_route,
            ).distance_m
        except PlanError:
            return 0.0

    lengths = [planned_m(spec) for spec in specs]
    return sorted(range(len(specs)), key=lambda k: (-lengths[k], k))


@ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0)
class EpisodeWorker:
    """One simulator and one set of the project's navigation models, driving episodes one at a time."""

    def __init__(self, root: str, db_copy: str, world: World, controller: str) -> None:
        set_session_threads(1)  # the actor holds one CPU
        self._store = ProjectStore.open_copy(root, db_copy)
        self._models = NavigationModels.load(self._store, controller=controller)  # type: ignore[arg-type]
        self._sim = Sim(world, SimConfig())

    def run(self, spec: EpisodeSpec, settings: EpisodeSettings, safety: SafetySettings) -> EpisodeResult:
        return run_episode(self._sim, self._models, spec, settings, safety)


class RayEpisodes:
    """An :class:`~tng_studio.navigation.episode.EpisodeRunner` on the Ray cluster this program
    joined: ``workers`` actors (default: one per CPU of the cluster)."""

    def __init__(self, workers: int | None = None) -> None:
        self.workers = workers
        self.seconds = 0.0  # wall time of the last call: starting the actors, loading the models, the episodes

    def __call__(
        self,
        store: ProjectStore,
        world: World,
        controller: str,
        specs: Sequence[EpisodeSpec],
        settings: EpisodeSettings,
        safety: SafetySettings,
        report: Callable[[int, EpisodeResult], None],
    ) -> list[EpisodeResult]:
        if not specs:
            return []
        started = time.perf_counter()
        db_copy = store.copy_database(store.root.resolve() / "cache" / "ray" / f"experiment-{os.getpid()}.db")
        n = min(len(specs), self.workers or max(cluster().cpus, 1))
        actor = cast(Any, EpisodeWorker).options(runtime_env=EPISODE_ENV)
        workers = [actor.remote(str(store.root.resolve()), str(db_copy), world, controller) for _ in range(n)]
        results: list[EpisodeResult | None] = [None] * len(specs)
        todo = [(k, specs[k]) for k in longest_first(store, world, specs)]
        running: dict[Any, tuple[int, Any]] = {}  # result reference -> (episode index, actor)

        def hand(worker: Any) -> None:
            if todo:
                k, spec = todo.pop(0)
                running[worker.run.remote(spec, settings, safety)] = (k, worker)

        try:
            for worker in workers:
                hand(worker)
            while running:
                ready, _ = ray.wait(list(running), num_returns=1)
                k, worker = running.pop(ready[0])
                try:
                    result: EpisodeResult = ray.get(ready[0])
                except ray.exceptions.RayError as exc:
                    spec = specs[k]
                    raise TngError(
                        f"episode {k + 1} ({spec.start_route}->{spec.goal_route}) failed on the Ray cluster: {type(exc).__name__}: {exc}"
                    ) from exc
                results[k] = result
                report(k, result)
                hand(worker)
        finally:
            for worker in workers:
                ray.kill(worker)
            db_copy.unlink(missing_ok=True)
            self.seconds = time.perf_counter() - started
        return [r for r in results if r is not None]
