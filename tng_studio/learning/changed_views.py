"""Training for the changes a building goes through: the recorded poses seen again in changed copies
of the building, labelled by the expert (simulator only, as :mod:`~tng_studio.learning.sim_views`).

A controller taught in one afternoon is driven weeks later: the sun is elsewhere, furniture has
moved, posters are new, people walk by. Each of those changes the image and none changes where the
lane is, so a controller that has seen the lane under them keeps it. For every pass, a few changed
copies of the building are drawn (:func:`training_change`, from the pass's own seed, so the same
pass gets the same copies anywhere); every frame is rendered once more, slightly offset (as the
small offset view), in one of them, with the people of that copy standing at random places along
their walks. The changes are drawn from ranges, not taken from the named variations
(:data:`sim.variations.PRESETS`): an evaluation under "four weeks later" sees a building that
training never saw.

Which changes are drawn is a training setting (``changes``: any of :data:`CHANGE_KINDS`; empty for
none). Cache files: ``<project>/cache/features/<encoder id>/pass-<id>.changed.npz``, rebuilt when
the pass or the changes differ.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

import numpy as np

from sim.expert import Expert
from sim.geometry import Polyline
from sim.sim import Sim, SimConfig
from sim.variations import Variation, apply_variation
from sim.world import Pose2D, load_world
from tng_studio.errors import UsageError
from tng_studio.learning.features import (
    CacheStats,
    PassViews,
    PooledEncoder,
    cache_dir,
    changed_views_path,
    pass_seed,
    pooled_and_columns,
    save_atomically,
)
from tng_studio.learning.sim_views import LATERAL_M, YAW_DEG, ViewTask, driven_route, offset_pose, stale_views
from tng_studio.store import Pass, ProjectStore

CHANGE_KINDS = ("light", "furniture", "posters", "people")
DEFAULT_CHANGES: tuple[str, ...] = ()
COPIES_PER_PASS = 2  # changed buildings per pass: each is a whole simulator to build, so a few, each seen often
PEOPLE_PER_COPY = 4  # people walking each copy's routes (placed afresh for every view)
PERSON_CLEARANCE_M = 0.6  # a person placed nearer the camera than this is left out of that view
VERSION = f"changed-1:{COPIES_PER_PASS}:{PEOPLE_PER_COPY}:{LATERAL_M}:{YAW_DEG}:pooled+columns"


def check_changes(changes: Sequence[str]) -> tuple[str, ...]:
    """The changes as a tuple, or a UsageError naming the unknown one and the known ones."""
    unknown = [c for c in changes if c not in CHANGE_KINDS]
    if unknown:
        raise UsageError(f"changes: {unknown[0]!r} is not a change; choose from {', '.join(CHANGE_KINDS)} (or none)")
    return tuple(c for c in CHANGE_KINDS if c in changes)  # one order, whatever the caller's


def training_change(changes: Sequence[str], rng: np.random.Generator, name: str) -> Variation:
    """One changed building: for each kind asked, its settings drawn from ranges (light) or set to
    a thorough change (furniture, posters, people), placed by the variation's own seed."""
    kw: dict[str, object] = {}
    if "light" in changes:
        azimuth, elevation = rng.uniform(0.0, 2 * math.pi), rng.uniform(0.35, 1.2)
        kw["light_direction"] = (math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth), math.sin(elevation))
        warm = rng.uniform(-1.0, 1.0)  # below zero a cool light, above a warm one
        kw["light_color"] = (1.0, 1.0 - 0.2 * abs(warm), 1.0 - 0.45 * warm) if warm > 0 else (1.0 + 0.1 * warm, 1.0, 1.0)
        kw["ambient_scale"] = rng.uniform(0.6, 1.15)
        kw["diffuse_scale"] = rng.uniform(0.75, 1.35)
    if "furniture" in changes:
        kw.update(prop_shift=0.6, prop_turn_deg=35.0, remove_props=0.2, add_props=5)
    if "posters" in changes:
        kw["replace_posters"] = 0.5
    if "people" in changes:
        kw["pedestrians"] = PEOPLE_PER_COPY
    return Variation(name, "a change drawn for training", **kw)  # type: ignore[arg-type]


def cache_changed_views(
    store: ProjectStore,
    encoder: PooledEncoder,
    passes: Sequence[Pass],
    changes: Sequence[str],
    seed: int = 0,
    progress: Callable[[float], None] | None = None,
) -> CacheStats:
    """Render, label and encode each simulator pass's frames in changed copies of its building, for
    every pass without an up-to-date file for these changes."""
    changes = check_changes(changes)
    started, images, cached = time.perf_counter(), 0, 0
    if not changes:
        return CacheStats(len(passes), 0, 0, 0.0)
    cache_dir(store, encoder.id).mkdir(parents=True, exist_ok=True)
    todo = stale_views(store, passes, lambda p: changed_views_path(store, encoder.id, p.id), f"{VERSION}:{','.join(changes)}")
    base = load_world(store.world)
    for k, task in enumerate(todo):
        p = task.pass_
        rng = np.random.default_rng([seed, *pass_seed(p), 7])
        own = apply_variation(base, p.variation, p.seed or 0)
        sims = []
        try:
            for j in range(COPIES_PER_PASS):
                copy_seed = int(rng.integers(2**31))
                sim = Sim(apply_variation(own, training_change(changes, rng, f"training-{j}"), copy_seed), SimConfig())
                sim.reset(copy_seed, task.route or None)
                sims.append(sim)

            def tick(fraction: float, k: int = k) -> None:
                if progress:
                    progress((k + fraction) / len(todo))

            arrays = _render(task, sims, encoder, rng, tick)
        finally:
            for s in sims:
                s.close()
        images += len(arrays["frame_ids"])
        save_atomically(task.path, {"signature": np.array(task.signature), **arrays})
        cached += 1
    if progress:
        progress(1.0)
    return CacheStats(len(passes), cached, images, time.perf_counter() - started)


BATCH = 64  # images per encoder call


def _render(
    task: ViewTask, sims: Sequence[Sim], encoder: PooledEncoder, rng: np.random.Generator, tick: Callable[[float], None]
) -> dict[str, np.ndarray]:
    """One pass's frames, each slightly offset and rendered in one of the changed buildings ``sims``
    with their people placed afresh, labelled by the expert at the offset pose and encoded."""
    route = sims[0].world.route(task.route) if task.route else driven_route(task.frames)
    assert route is not None  # stale_views keeps only passes that have one
    frame_ids: list[int] = []
    vs: list[float] = []
    ws: list[float] = []
    encoded: list[tuple[np.ndarray, np.ndarray]] = []
    pending: list[np.ndarray] = []
    for n, f in enumerate(task.frames):
        if n % 10 == 0:
            tick(n / len(task.frames))
        assert f.gt_x is not None and f.gt_y is not None and f.gt_theta is not None
        true = Pose2D(f.gt_x, f.gt_y, f.gt_theta)
        sim = sims[int(rng.integers(len(sims)))]
        pose = offset_pose(sim, true, LATERAL_M, YAW_DEG, rng)
        if pose is None:
            continue  # inside moved furniture even close to the lane
        expert = Expert(route)
        expert.reset(true)
        label = expert.act(pose, sim.dt)
        frame_ids.append(f.id)
        vs.append(label.v)
        ws.append(label.w)
        pending.append(sim.render_people(pose, _people(sim, pose, rng)))
        if len(pending) == BATCH:
            encoded.append(pooled_and_columns(encoder, np.stack(pending)))
            pending = []
    if pending:
        encoded.append(pooled_and_columns(encoder, np.stack(pending)))
    return {
        "frame_ids": np.array(frame_ids, np.int64),
        "pooled": np.concatenate([e[0] for e in encoded]).astype(np.float32) if encoded else np.zeros((0, 1280), np.float32),
        "columns": np.concatenate([e[1] for e in encoded]).astype(np.float32) if encoded else np.zeros((0, 0), np.float32),
        "v": np.array(vs),
        "w": np.array(ws),
    }


def _people(sim: Sim, camera: Pose2D, rng: np.random.Generator) -> list[tuple[int, Pose2D]]:
    """Each of the building's people somewhere along their walk, facing the way they walk; none
    within PERSON_CLEARANCE_M of the camera (the robot would be standing in them)."""
    out = []
    for i, person in enumerate(sim.world.pedestrians):
        line = Polyline.of(person.path, person.closed)
        at = line.pose_at(float(rng.uniform(0.0, line.length)))
        if math.dist(at.xy, camera.xy) >= PERSON_CLEARANCE_M:
            out.append((i, at))
    return out


def load_changed_views(store: ProjectStore, encoder_id: str, pass_id: int, changes: Sequence[str]) -> PassViews | None:
    """The pass's changed views for these changes, or None when they are not cached for them."""
    changes = check_changes(changes)
    path = changed_views_path(store, encoder_id, pass_id)
    if not changes or not path.exists():
        return None
    with np.load(path) as d:
        if not str(d["signature"]).startswith(f"{VERSION}:{','.join(changes)}:"):
            return None
        return PassViews(pass_id, d["frame_ids"], d["pooled"], d["columns"], d["v"], d["w"])
