"""DAgger for the vertex controllers (the paper's §2.1; for the detection controller its future work):
run the learner in the simulator, let the scripted expert label every state it visits, aggregate those
frames into the project (as passes driven by ``dagger``, each frame's command being the expert's label),
retrain, repeat. The learner is a regression or a detection controller (:func:`learner_controller`).

A simulated safety net keeps the episodes useful: when the learner strays more than
``takeover_m`` from the route the expert drives until it is back within 0.15 m, and it drives
whenever the learner says it is unsure (a detection controller below its confidence threshold stops);
those frames are labelled too. The number of iterations is a setting.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from sim.expert import Expert
from sim.sim import Sim
from sim.world import load_world
from tng_studio.jobs import JobContext
from tng_studio.learning.controllers import Controller, RegressionController
from tng_studio.learning.heads import CommandScale, TrainingError
from tng_studio.learning.models import load_regression
from tng_studio.store import ModelRecord, ProjectStore
from tng_studio.teach import TeachingService


@dataclass(frozen=True)
class DaggerSettings:
    iterations: int = 2
    laps_per_iteration: float = 1.0
    beta: float = 0.3  # probability that the expert's command is executed in the first iteration (halved each time)
    takeover_m: float = 0.5


def learner_controller(store: ProjectStore, record: ModelRecord, encoder_id: str, input_size: tuple[int, int]) -> Controller:
    """The controller of a published regression or detection model (checked against the project and encoder)."""
    if record.kind == "regression":
        return RegressionController(load_regression(store, record, encoder_id, input_size), CommandScale(**record.meta.get("scale", {})))
    if record.kind == "detection":
        from tng_studio.learning.controllers import load_detection_controller

        return load_detection_controller(store, record, encoder_id, input_size)
    raise TrainingError(f"DAgger: model {record.id} is a {record.kind} model; the learner must be a regression or detection controller")


def collect(ctx: JobContext, trajectory: str, model_id: int, settings: DaggerSettings, iteration: int) -> tuple[int, int]:
    """One DAgger episode; returns (frames recorded, expert take-over steps)."""
    import numpy as np

    from tng_studio.learning.encoder import load_encoder

    store = ctx.store
    t = store.trajectory(trajectory)
    world = load_world(t.world)
    route = world.route(t.route or t.name)
    encoder = load_encoder()
    controller = learner_controller(store, store.model(model_id), encoder.id, (int(encoder.input_size[0]), int(encoder.input_size[1])))
    # Seeded by how many DAgger passes the trajectory has, so a second DAgger job does not replay the first's.
    seed = 100 + sum(p.driver == "dagger" for p in store.passes(t.name, include_discarded=True))
    rng = np.random.default_rng(900 + seed)
    beta = settings.beta / (2**iteration)
    with Sim(world) as sim:
        service = TeachingService(store, sim)
        service.last_observation = obs = sim.reset(seed, route.name)
        expert = Expert(route)
        expert.reset(sim.pose)
        service.start_pass(t.name, driver="dagger", route=route.name, seed=seed)
        goal = expert.line.length * settings.laps_per_iteration
        takeover, steps, limit = False, 0, int(4 * goal / route.speed * sim.config.control_hz)
        takeovers = 0
        while expert.progress < goal and steps < limit:
            label = expert.act(sim.pose, sim.dt)
            offset = expert.distance_to_route(sim.pose)
            if offset > settings.takeover_m:
                takeover = True
            elif takeover and offset < 0.15:
                takeover = False
            learner = controller.act(encoder.encode(obs.image[None]))
            # A detection controller that is unsure has stopped: the safety driver (the expert) drives on.
            expert_drives = takeover or bool(getattr(controller, "unsure", False))
            executed = label if expert_drives or rng.random() < beta else learner
            takeovers += expert_drives
            # The frame's command is the expert's label; what was executed does not matter.
            obs = service.step(executed, driver="dagger", label=label)
            steps += 1
            if steps % 20 == 0:
                ctx.progress(min(expert.progress / goal, 1.0), message="")
        done = service.stop_pass()
    return done.frame_count, takeovers  # a step where the robot stood still records no frame (teach.KEEP_MOVE_M)


def run_dagger(ctx: JobContext, kind: str, train: Callable[[JobContext], int | None]) -> int | None:
    """The DAgger job of one trajectory's ``kind`` controller (``params.trajectory``; ``params.settings``
    a dict of :class:`DaggerSettings`): start from its newest model (``train`` one when there is none),
    then per iteration collect one episode and retrain with ``train``. Returns the last model's id."""
    store = ctx.store
    name = ctx.params.get("trajectory")
    if not name or not isinstance(name, str):
        raise TrainingError(f"{kind} DAgger job: give the trajectory to train (params.trajectory, a name such as 'T1'), got {name!r}")
    t = store.trajectory(name)
    raw: Any = ctx.params.get("settings") or {}
    try:
        settings = DaggerSettings(**raw)
    except TypeError as e:
        raise TrainingError(f"{kind} DAgger job: params.settings: {e}; settings: iterations, laps_per_iteration, beta, takeover_m") from e
    current = [m for m in store.models(kind) if m.trajectory_id == t.id]
    model_id = current[-1].id if current else None
    for it in range(settings.iterations):
        if model_id is None:
            model_id = train(ctx)
        assert model_id is not None
        frames, takeovers = collect(ctx, t.name, model_id, settings, it)
        ctx.log(f"{kind} DAgger iteration {it + 1}: {frames} frames relabelled, the expert drove {takeovers} of them")
        ctx.progress((it + 0.5) / settings.iterations, message=f"iteration {it + 1}: {takeovers} take-over steps of {frames}")
        model_id = train(ctx)
    return model_id
