"""Recording with the scripted expert: passes of a world's routes driven by the noisy expert and
recorded through the teaching service (``tng-studio record``, the studio's demo, the ``record``
job), marking intersections and goals where the routes meet; one lap at a time from a fresh start,
or all in one session whose odometry is never reset (``record --continuous``)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from sim.expert import Expert, HumanNoise
from sim.geometry import Polyline
from sim.sim import Sim
from sim.world import Route
from tng_studio.jobs import JobContext
from tng_studio.store import ProjectStore
from tng_studio.teach.meetings import Meeting, route_meetings
from tng_studio.teach.progress import STUCK_ATTEMPTS, ProgressWatch, back_out, stuck_message
from tng_studio.teach.service import TeachError, TeachingService

LEAD_IN_M = 40.0  # record --continuous: the drive to a route's start follows the route for its last metres
AUTO_MARKED = "auto (simulator route geometry)"


@dataclass(frozen=True)
class PassSummary:
    trajectory: str
    number: int
    frames: int
    distance: float
    seconds: float
    marks: int
    collisions: int
    discarded: tuple[str, ...] = ()  # why passes of this lap were discarded before it (:data:`STUCK_ATTEMPTS`)


def record_expert_pass(
    service: TeachingService,
    route: Route,
    seed: int,
    meetings: Sequence[Meeting] = (),
    goal_at: float | None = None,
    variation: str = "none",
    noise: HumanNoise | None = None,
    progress: Callable[[float], None] | None = None,
) -> PassSummary:
    """Drive one lap of ``route`` with the noisy expert and record it as a pass of the trajectory of
    the same name; at each meeting mark an intersection, at ``goal_at`` (arc length) a goal. A pass
    that stops making progress is discarded and driven again (:func:`drive_expert_lap`)."""
    sim = service.sim
    started = time.perf_counter()
    service.last_observation = sim.reset(seed, route.name)
    expert = Expert(route, noise=noise or HumanNoise(), seed=seed)
    expert.reset(sim.pose)
    return drive_expert_lap(service, expert, route, started, meetings, goal_at, variation, seed, progress)


def drive_expert_lap(
    service: TeachingService,
    expert: Expert,
    route: Route,
    started: float,
    meetings: Sequence[Meeting] = (),
    goal_at: float | None = None,
    variation: str = "none",
    seed: int | None = None,
    progress: Callable[[float], None] | None = None,
) -> PassSummary:
    """Record one lap of ``route`` driven by ``expert`` (located on it) from where the robot is, marking as
    :func:`record_expert_pass` says. A pass that stops making progress (:class:`ProgressWatch`) is
    discarded, the expert backs out and a new lap starts there (:data:`STUCK_ATTEMPTS`; why each
    was discarded is in the summary); TeachError when no attempt got round."""
    sim = service.sim
    watch = ProgressWatch(sim.dt, sim.config.limits.track)
    length = expert.line.length
    discarded: list[str] = []
    for attempt in range(STUCK_ATTEMPTS):
        watch.clear()
        lap0 = expert.progress
        # The first lap starts where the route does (marks are placed by arc length); a lap driven
        # again after a discarded one starts where that one was given up.
        marks = _LapMarks(service, route.name, meetings, goal_at, start=expert.s if attempt else 0.0, length=length)
        p = service.start_pass(route.name, driver="expert", route=route.name, seed=seed, variation=variation)
        collisions, why = 0, None
        while why is None and expert.progress - lap0 < length and not expert.done:
            command = expert.act(sim.pose, sim.dt)
            obs = service.step(command, driver="expert")
            collisions += sim.collision
            marks.reached(expert.progress - lap0)
            if progress:
                progress(min(expert.progress - lap0, length))
            why = watch.update(command, obs.odometry, sim.pose)
        if why is None:
            done = service.stop_pass()
            seconds = time.perf_counter() - started
            return PassSummary(route.name, done.number, done.frame_count, done.distance, seconds, marks.made, collisions, tuple(discarded))
        service.discard_pass()
        discarded.append(stuck_message(p, route.name, expert.progress - lap0, length, why))
        # On an open route a lap from here would not cover the route: give up.
        if not route.closed or not back_out(service, expert):
            break
    raise TeachError(f"could not record a pass of {route.name}: " + "; ".join(discarded))


class _LapMarks:
    """The marks a scripted lap makes as it goes: an intersection at each meeting, a goal at
    ``goal_at`` (arc length along the route). A lap starting at arc length ``start`` of a closed
    route of ``length`` reaches them in order round from there."""

    def __init__(
        self,
        service: TeachingService,
        route: str,
        meetings: Sequence[Meeting],
        goal_at: float | None,
        start: float = 0.0,
        length: float = math.inf,
    ) -> None:
        self.service, self.route = service, route
        self.ahead = (lambda at: (at - start) % length) if start else (lambda at: at)
        self.pending = sorted(meetings, key=lambda m: self.ahead(m.at))
        self.goal_at = None if goal_at is None else self.ahead(goal_at)
        self.made = 0

    def reached(self, s: float) -> None:
        """The lap has come ``s`` metres since it started."""
        while self.pending and s >= self.ahead(self.pending[0].at):
            m = self.pending.pop(0)
            self.service.mark_intersection(m.dst, turn=m.turn, entry_m=m.entry, marked_by=AUTO_MARKED)
            self.made += 1
        if self.goal_at is not None and s >= self.goal_at:
            self.service.mark_goal(label=f"{self.route} goal", marked_by=AUTO_MARKED)
            self.goal_at = None
            self.made += 1


def _record_continuous(
    service: TeachingService,
    routes: Sequence[Route],
    passes: int,
    seed: int = 0,
    variation: str = "none",
    meetings: Sequence[Meeting] = (),
    on_start: Callable[[Route, int], None] | None = None,
    progress: Callable[[Route, int, float], None] | None = None,
    on_pass: Callable[[PassSummary], None] | None = None,
) -> list[PassSummary]:
    """:func:`record_routes` as one person teaching in one session would record: the
    robot is placed once, drives ``passes`` laps of each route one after another, and is driven
    (unrecorded, along the routes: :func:`sim.lanes.lane_path`) from each route's start to the
    next's. Odometry is never reset, so every pass shares one frame of reference with the drive
    between them kept as the odometry track: what ``graph propose`` maps the passes with."""
    from sim.lanes import lane_graph, lane_path

    sim = service.sim
    world = sim.world
    noise = HumanNoise()
    service.last_observation = sim.reset(seed * 1000 + 17, routes[0].name)
    lanes = lane_graph(world)
    summaries = []
    for r, route in enumerate(routes):
        if r > 0:
            path = lane_path(world, sim.pose, route, lanes, lead_in=LEAD_IN_M)
            _drive_to_start(service, route, path, noise, seed * 1000 + 900 + r)
        expert = Expert(route, noise=noise, seed=seed * 1000 + 17 * (r + 1))
        expert.reset(sim.pose)
        length = expert.line.length
        mine = [m for m in meetings if m.src == route.name]
        for k in range(passes):
            started = time.perf_counter()
            if on_start:
                on_start(route, k)
            goal_at = length * 0.5 if meetings and k == 0 else None
            lap = (lambda s, route=route, k=k, length=length: progress(route, k, s / length)) if progress else None
            marks = mine if k < passes - 1 or passes == 1 else []
            summary = drive_expert_lap(service, expert, route, started, marks, goal_at, variation, seed, lap)
            summaries.append(summary)
            if on_pass:
                on_pass(summary)
    return summaries


def _drive_to_start(service: TeachingService, route: Route, path: Sequence[tuple[float, float]], noise: HumanNoise, seed: int) -> None:
    """Drive (not recording) along ``path`` to the start of ``route``."""
    sim = service.sim
    transit = Route(f"to {route.name}", False, route.speed, tuple(path), route.color, f"the drive to the start of {route.name}")
    expert = Expert(transit, noise=noise, seed=seed)
    expert.reset(sim.pose)
    limit = int(3 * expert.line.length / (route.speed * sim.dt)) + 200
    for _ in range(limit):
        if expert.done:
            return
        service.step(expert.act(sim.pose, sim.dt), driver="expert")
    raise TeachError(f"the drive to the start of {route.name} did not get there in {limit} steps (stuck at {sim.pose})")


def _hex(color: tuple[float, float, float]) -> str:
    return "#" + "".join(f"{round(c * 255):02x}" for c in color)


def record_routes(
    store: ProjectStore,
    sim: Sim,
    routes: Sequence[Route],
    passes: int,
    seed: int = 0,
    variation: str = "none",
    meetings: Sequence[Meeting] = (),
    on_start: Callable[[Route, int], None] | None = None,
    progress: Callable[[Route, int, float], None] | None = None,
    on_pass: Callable[[PassSummary], None] | None = None,
    continuous: bool = False,
) -> list[PassSummary]:
    """``passes`` expert-driven passes of each route into trajectories of the same names (created when
    missing, in the route's colour), each from a fresh start; or, ``continuous``, all in one session
    without resetting odometry (:func:`_record_continuous`). ``meetings`` (from :func:`route_meetings`) are marked as
    intersections on every pass but the last, which stays clean for held-out evaluation (on the only
    pass when there is one), and a goal is marked half-way round on the first pass when meetings are
    given. ``progress(route, pass index, fraction of the lap)``."""
    service = TeachingService(store, sim)
    existing = {t.name for t in store.trajectories()}
    for route in routes:  # every vertex exists before intersections toward it are marked
        if route.name not in existing:
            store.add_trajectory(route.name, world=store.world, route=route.name, color=_hex(route.color))
    if continuous:
        return _record_continuous(service, routes, passes, seed, variation, meetings, on_start, progress, on_pass)
    summaries = []
    for r, route in enumerate(routes):
        mine = [m for m in meetings if m.src == route.name]
        length = max(1e-6, Polyline.of(route.waypoints, route.closed).length)
        for k in range(passes):
            marks = mine if k < passes - 1 or passes == 1 else []
            goal_at = length * 0.5 if meetings and k == 0 else None
            if on_start:
                on_start(route, k)
            lap = (lambda s, route=route, k=k, length=length: progress(route, k, s / length)) if progress else None
            summary = record_expert_pass(service, route, seed * 1000 + k + 17 * (r + 1), marks, goal_at, variation, progress=lap)
            summaries.append(summary)
            if on_pass:
                on_pass(summary)
    return summaries


def job_record(ctx: JobContext) -> int | None:
    """A job that records expert-driven passes of the project world's routes (simulator worlds):
    ``params.routes`` (names; default all), ``params.passes`` (default 3), ``params.mark`` (default
    true: intersections and goals where the routes meet, as ``record --all`` does)."""
    from sim.world import load_world
    from tng_studio.pass_length import pass_length_problem, route_length

    store = ctx.store
    world = load_world(store.world)
    names = ctx.params.get("routes") or [r.name for r in world.routes]
    passes = int(ctx.params.get("passes", 3))
    if passes < 1:
        raise TeachError(f"record job: params.passes={passes}; record at least one pass")
    routes = [world.route(n) for n in names]
    meetings = route_meetings(world) if ctx.params.get("mark", True) else []
    total = len(routes) * passes
    done = 0

    def progress(route: Route, k: int, fraction: float) -> None:
        ctx.progress((done + min(fraction, 1.0)) / total, message="")

    def on_start(route: Route, k: int) -> None:
        ctx.progress(done / total, message=f"recording {route.name} pass {k + 1} of {passes}", force=True)

    def on_pass(summary: PassSummary) -> None:
        nonlocal done
        done += 1
        for reason in summary.discarded:
            ctx.log(reason)
        ctx.log(f"{summary.trajectory} pass {summary.number}: {summary.frames} frames, {summary.distance:.1f} m, {summary.marks} marks")
        expected = route_length(store, store.trajectory(summary.trajectory))
        if (problem := pass_length_problem(summary.distance, expected)) and expected:
            ctx.log(f"{summary.trajectory} pass {summary.number}: {problem} ({expected[1]}); `tng-studio project check` lists it")

    with Sim(world) as sim:
        record_routes(store, sim, routes, passes, meetings=meetings, on_start=on_start, progress=progress, on_pass=on_pass)
    return None
