"""Simulator-only augmentation: recorded frames seen again from laterally offset and rotated camera
poses, labelled by the expert (the paper's input/output shifting done with the renderer instead of
an image shift, §3.2.2). A recorded frame's ground-truth pose (kept for metrics, never a model
input) is moved sideways by up to ``LATERAL_M`` and turned by up to ``YAW_DEG`` for one view, by
up to ``WIDE_LATERAL_M`` and ``WIDE_YAW_DEG`` for a second; the simulator renders what the camera
would see there and the scripted expert says what it would command there, which is a correction
back to the route. Each view keeps the pooled features (the classifier's) and the column features
(the regression controllers'). These are the off-route states a learner visits and a
human demonstrator rarely records — DAgger's data without running the learner.

A pass the scripted expert drove follows its world route; a pass an operator drove in the studio
has no route, and its expert follows the path the operator drove (the frames' ground-truth poses):
the correction a view is labelled with leads back to the operator's own lane, at the operator's
speed. Cache files: ``<project>/cache/features/<encoder id>/pass-<id>.views.npz`` beside the pass's
feature file, rebuilt when the pass changes. Trajectories taught outside the simulator (no ground
truth) simply have none.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Generic, TypeVar

import numpy as np

from sim.expert import Expert
from sim.sim import Sim, SimConfig
from sim.variations import apply_variation
from sim.world import Pose2D, Route, load_world
from tng_studio.learning.features import (
    CacheStats,
    PooledEncoder,
    cache_dir,
    cache_is_current,
    frames_signature,
    pass_seed,
    pooled_and_columns,
    save_atomically,
    views_path,
)
from tng_studio.store import Frame, Pass, ProjectStore

LATERAL_M = 0.35  # largest sideways offset of the camera (m)...
YAW_DEG = 12.0  # ...and rotation (degrees) of the view every frame gets
# A second view of every frame, up to this far off and this much turned: the states navigation hands
# a controller (a turn at a crossing that ends beside the lane, a hand-back at the safety driver's
# limits of 0.5 m and 45°) lie beyond what a small slip shows, and a controller that never saw them
# drives on the way it faces.
WIDE_LATERAL_M = 0.9
WIDE_YAW_DEG = 30.0
MIN_CLEARANCE_M = 0.05  # a view inside furniture is skipped
VERSION = f"views-4:{LATERAL_M}:{YAW_DEG}:{WIDE_LATERAL_M}:{WIDE_YAW_DEG}:pooled+columns"

T = TypeVar("T")


@dataclass(frozen=True)
class ViewTask:
    """One simulator pass whose offset views are missing or stale, and the cache file they go to."""

    pass_: Pass
    route: str  # the world route the pass followed; "" for an operator's pass (see driven_route)
    frames: list[Frame]
    path: Path
    signature: str


@dataclass
class RenderedViews(Generic[T]):
    """A pass's offset views: for each view the frame it was made from, the expert's command at the
    offset pose, and the caller's encoding of the rendered images, one entry per batch."""

    frame_ids: list[int] = field(default_factory=list)
    v: list[float] = field(default_factory=list)
    w: list[float] = field(default_factory=list)
    encoded: list[T] = field(default_factory=list)


def stale_views(store: ProjectStore, passes: Sequence[Pass], path_of: Callable[[Pass], Path], salt: str) -> list[ViewTask]:
    """The complete simulator passes (a route and ground-truth poses) whose view file at ``path_of(pass)``
    was not made for their frames with ``salt``; passes taught outside the simulator have no views."""
    todo = []
    for p in passes:
        t = store.trajectory(p.trajectory_id)
        frames = store.frames(p.id)
        if p.status != "complete" or not frames or frames[0].gt_x is None:
            continue
        if not t.route and driven_route(frames) is None:
            continue
        path = path_of(p)
        sig = f"{salt}:{frames_signature(frames)}"
        if not cache_is_current(path, sig):
            todo.append(ViewTask(p, t.route or "", frames, path, sig))
    return todo


DRIVEN_STEP_M = 0.1  # the driven path keeps a point every this many metres (turns on the spot add none)
MIN_DRIVEN_M = 1.0  # a pass that drove less than this has no path to label views against


def driven_route(frames: Sequence[Frame]) -> Route | None:
    """The path an operator drove (the frames' ground-truth positions) as an open route at their
    usual speed, for the expert to label offset views against; None when the pass hardly moved."""
    points: list[tuple[float, float]] = []
    for f in frames:
        if f.gt_x is None or f.gt_y is None:
            continue
        if not points or math.dist(points[-1], (f.gt_x, f.gt_y)) >= DRIVEN_STEP_M:
            points.append((f.gt_x, f.gt_y))
    length = sum(math.dist(a, b) for a, b in itertools.pairwise(points))
    if len(points) < 2 or length < MIN_DRIVEN_M:
        return None
    moving = [f.v for f in frames if f.v > 0.05]
    speed = float(np.median(moving)) if moving else 0.5
    return Route("driven", False, speed, tuple(points), (0.5, 0.5, 0.5), "the path the operator drove")


def offset_pose(sim: Sim, true: Pose2D, most_m: float, most_deg: float, rng: np.random.Generator) -> Pose2D | None:
    """A camera pose up to ``most_m`` sideways of ``true`` and ``most_deg`` turned, drawn from ``rng``;
    inside furniture it is tried at half and a quarter of its offset, then given up (None)."""
    for scale in (1.0, 0.5, 0.25):
        lateral = scale * rng.uniform(-most_m, most_m)
        yaw = math.radians(scale * rng.uniform(-most_deg, most_deg))
        cand = Pose2D(true.x - lateral * math.sin(true.theta), true.y + lateral * math.cos(true.theta), true.theta + yaw)
        if sim.clearance(cand) >= MIN_CLEARANCE_M:
            return cand
    return None


def render_views(
    store: ProjectStore,
    todo: Sequence[ViewTask],
    encode: Callable[[np.ndarray], T],
    seed: int = 0,
    batch: int = 32,
    progress: Callable[[float], None] | None = None,
    levels: Sequence[tuple[float, float]] = ((LATERAL_M, YAW_DEG),),
) -> Iterator[tuple[ViewTask, RenderedViews[T]]]:
    """Render, label and ``encode`` (in batches of ``batch`` images) offset views of every frame of
    each task, one per ``levels`` entry (largest sideways metres, largest degrees turned); yields each
    pass when it is done. A pose inside furniture is tried at half and a quarter of its offset, then
    skipped. The same seed gives the same views."""
    if not todo:
        return
    base = load_world(store.world)
    sims: dict[tuple[str, int], Sim] = {}
    try:
        for k, task in enumerate(todo):
            p = task.pass_
            key = (p.variation, p.seed or 0)
            if key not in sims:
                sims[key] = Sim(apply_variation(base, p.variation, p.seed or 0), SimConfig())
                sims[key].reset(p.seed or 0, task.route or None)  # places the walkers (clearance needs them)
            sim = sims[key]
            route = sim.world.route(task.route) if task.route else driven_route(task.frames)
            assert route is not None  # stale_views keeps only passes that have one
            rng = np.random.default_rng([seed, *pass_seed(p)])
            out: RenderedViews[T] = RenderedViews()
            pending: list[np.ndarray] = []
            for n, f in enumerate(task.frames):
                if progress and n % 10 == 0:
                    progress((k + n / len(task.frames)) / len(todo))
                assert f.gt_x is not None and f.gt_y is not None and f.gt_theta is not None
                true = Pose2D(f.gt_x, f.gt_y, f.gt_theta)
                for most_m, most_deg in levels:
                    pose = offset_pose(sim, true, most_m, most_deg, rng)
                    if pose is None:
                        continue
                    expert = Expert(route)
                    expert.reset(true)
                    label = expert.act(pose, sim.dt)
                    out.frame_ids.append(f.id)
                    out.v.append(label.v)
                    out.w.append(label.w)
                    pending.append(sim.render(pose))
                    if len(pending) == batch:
                        out.encoded.append(encode(np.stack(pending)))
                        pending.clear()
            if pending:
                out.encoded.append(encode(np.stack(pending)))
            if progress:
                progress((k + 1) / len(todo))
            yield task, out
    finally:
        for s in sims.values():
            s.close()


def cache_views(
    store: ProjectStore,
    encoder: PooledEncoder,
    passes: Sequence[Pass],
    seed: int = 0,
    progress: Callable[[float], None] | None = None,
) -> CacheStats:
    """Render, label and encode (pooled features) offset views of every simulator pass without an
    up-to-date file."""
    started, images, cached = time.perf_counter(), 0, 0
    cache_dir(store, encoder.id).mkdir(parents=True, exist_ok=True)
    todo = stale_views(store, passes, lambda p: views_path(store, encoder.id, p.id), VERSION)
    levels = ((LATERAL_M, YAW_DEG), (WIDE_LATERAL_M, WIDE_YAW_DEG))
    for task, views in render_views(
        store, todo, lambda im: pooled_and_columns(encoder, im), seed, batch=64, progress=progress, levels=levels
    ):
        pooled = np.concatenate([e[0] for e in views.encoded]) if views.encoded else np.zeros((0, 1280), np.float32)
        columns = np.concatenate([e[1] for e in views.encoded]) if views.encoded else np.zeros((0, 0), np.float32)
        images += len(views.frame_ids)
        save_atomically(
            task.path,
            {
                "signature": np.array(task.signature),
                "frame_ids": np.array(views.frame_ids, np.int64),
                "pooled": pooled.astype(np.float32),
                "columns": columns.astype(np.float32),
                "v": np.array(views.v),
                "w": np.array(views.w),
            },
        )
        cached += 1
    return CacheStats(len(passes), cached, images, time.perf_counter() - started)
