"""DAgger for the vertex controllers (the paper's §2.1; for the detection controller its future work):
run the learner in the simulator, let the scripted expert label every state it visits, aggregate those
frames into the project (as passes driven by ``dagger``, each frame's command being the expert's label),
retrain, repeat. The learner is a regression or a detection controller (:func:`~tng_studio.learning.controllers.load_controller`).

A simulated safety net keeps the episodes useful: when the learner strays more than
``takeover_m`` from the route the expert drives until it is back within 0.15 m, and it drives
whenever the learner says it is unsure (a detection controller below its confidence threshold stops);
those frames are labelled too. The number of iterations is a setting.

A pass that stops making progress (:class:`~tng_studio.teach.ProgressWatch`: the wheels blocked,
or slipping against an obstacle) is discarded with its reason in the job log, the expert backs out
and a new pass is driven from there; none is stored unless it drove the laps asked for.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from sim.expert import Expert
from sim.robot import Command
from sim.sim import Sim
from sim.world import Route, load_world
from tng_studio.jobs import JobContext
from tng_studio.learning.controllers import load_controller
from tng_studio.learning.heads import TrainingError
from tng_studio.pass_length import pass_length_problem, route_length
from tng_studio.teach import STUCK_ATTEMPTS, ProgressWatch, TeachingService, back_out, stuck_message

if TYPE_CHECKING:
    import numpy as np


@dataclass(frozen=True)
class DaggerSettings:
    iterations: int = 2
    laps_per_iteration: float = 1.0
    beta: float = 0.3  # probability that the expert's command is executed in the first iteration (halved each time)
    takeover_m: float = 0.5


@dataclass(frozen=True)
class Episode:
    """What one DAgger episode recorded: the pass stored (None when every attempt was discarded),
    its frames, the expert's take-over steps in it, and why passes were discarded on the way."""

    pass_id: int | None
    frames: int
    takeovers: int
    discarded: tuple[str, ...]


def collect(ctx: JobContext, trajectory: str, model_id: int, settings: DaggerSettings, iteration: int) -> tuple[int, int]:
    """One DAgger episode; returns (frames recorded, expert take-over steps). Discarded passes and a
    stored pass whose odometry is far from its route's length are logged."""
    import numpy as np

    from tng_studio.learning.encoder import load_encoder

    store = ctx.store
    t = store.trajectory(trajectory)
    world = load_world(t.world)
    route = world.route(t.route or t.name)
    encoder = load_encoder()
    controller = load_controller(store, store.model(model_id), encoder.id, (int(encoder.input_size[0]), int(encoder.input_size[1])))
    # Seeded by how many DAgger passes the trajectory has, so a second DAgger job does not replay the first's.
    seed = 100 + sum(p.driver == "dagger" for p in store.passes(t.name, include_discarded=True))
    rng = np.random.default_rng(900 + seed)
    # The pass is recorded where the job may record (elsewhere than the project on another machine).
    with Sim(world) as sim, ctx.recorder() as recorder:
        service = TeachingService(recorder, sim)
        service.last_observation = sim.reset(seed, route.name)
        episode = dagger_episode(
            service,
            t.name,
            route,
            lambda image: controller.act(encoder.encode(image[None])),
            lambda: bool(getattr(controller, "unsure", False)),
            settings,
            iteration,
            seed,
            rng.random,
            lambda fraction: ctx.progress(fraction, message=""),
        )
    for reason in episode.discarded:
        ctx.log(reason)
    if episode.pass_id is not None:
        stored, expected = store.get_pass(ctx.kept_pass(episode.pass_id)), route_length(store, t)
        problem = pass_length_problem(stored.distance, expected)
        if problem and expected:
            ctx.log(f"{t.name} pass {stored.number} (pass {stored.id}): {problem} ({expected[1]}); `tng-studio project check` lists it")
    return episode.frames, episode.takeovers  # a step where the robot stood still records no frame (teach.KEEP_MOVE_M)


def dagger_episode(
    service: TeachingService,
    trajectory: str,
    route: Route,
    learner: Callable[[np.ndarray], Command],
    unsure: Callable[[], bool],
    settings: DaggerSettings,
    iteration: int,
    seed: int,
    draw: Callable[[], float],
    progress: Callable[[float], None] | None = None,
    expert: Expert | None = None,
) -> Episode:
    """Drive ``settings.laps_per_iteration`` laps of ``route`` from where the simulator is with the
    ``learner`` (the camera image -> its command), the expert labelling every frame and driving when
    the robot strays or the learner is ``unsure``, and record them as a DAgger pass of
    ``trajectory``. ``draw()`` in [0, 1) below beta executes the expert's command instead.

    A pass that stops making progress (:class:`~tng_studio.teach.ProgressWatch`) is discarded, the
    expert backs out and a new pass starts there (:data:`~tng_studio.teach.STUCK_ATTEMPTS`), as is a
    pass that did not get round within the step limit: a DAgger pass is stored only once it has
    driven the laps asked for. ``expert`` drives and labels (default: :class:`Expert` of ``route``)."""
    sim = service.sim
    expert = expert or Expert(route)
    watch = ProgressWatch(sim.dt, sim.config.limits.track)
    beta = settings.beta / (2**iteration)
    goal = expert.line.length * settings.laps_per_iteration
    steps, limit = 0, int(4 * goal / route.speed * sim.config.control_hz)
    discarded: list[str] = []
    expert.reset(sim.pose)
    for _ in range(STUCK_ATTEMPTS):
        watch.clear()
        lap0 = expert.progress
        p = service.start_pass(trajectory, driver="dagger", route=route.name, seed=seed)
        takeover, takeovers, why = False, 0, None
        while why is None and expert.progress - lap0 < goal and steps < limit:
            obs = service.last_observation
            assert obs is not None
            label = expert.act(sim.pose, sim.dt)
            offset = expert.distance_to_route(sim.pose)
            if offset > settings.takeover_m:
                takeover = True
            elif takeover and offset < 0.15:
                takeover = False
            command = learner(obs.image)
            # A detection controller that is unsure has stopped: the safety driver (the expert) drives on.
            expert_drives = takeover or unsure()
            executed = label if expert_drives or draw() < beta else command
            takeovers += expert_drives
            # The frame's command is the expert's label; what was executed does not matter.
            obs = service.step(executed, driver="dagger", label=label)
            steps += 1
            why = watch.update(executed, obs.odometry, sim.pose)
            if progress and steps % 20 == 0:
                progress(min((expert.progress - lap0) / goal, 1.0))
        if why is None and expert.progress - lap0 >= goal:
            done = service.stop_pass()
            return Episode(done.id, done.frame_count, takeovers, tuple(discarded))
        service.discard_pass()
        if why is None:
            driven = f"{expert.progress - lap0:.1f} m of {goal:.1f} m"
            discarded.append(f"pass {p.number} of {trajectory} discarded: {driven} driven by the step limit ({limit} steps)")
            break
        discarded.append(stuck_message(p, trajectory, expert.progress - lap0, goal, why))
        if not back_out(service, expert):
            break
    return Episode(None, 0, 0, tuple(discarded))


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
    current = store.current_model(kind, t.id)
    model_id = current.id if current else None
    for it in range(settings.iterations):
        if model_id is None:
            model_id = train(ctx)
        assert model_id is not None
        frames, takeovers = collect(ctx, t.name, model_id, settings, it)
        if not frames:
            ctx.log(f"{kind} DAgger iteration {it + 1}: no pass recorded (every attempt was discarded); the model is not retrained")
            continue
        ctx.log(f"{kind} DAgger iteration {it + 1}: {frames} frames relabelled, the expert drove {takeovers} of them")
        ctx.progress((it + 0.5) / settings.iterations, message=f"iteration {it + 1}: {takeovers} take-over steps of {frames}")
        model_id = train(ctx)
    return model_id
