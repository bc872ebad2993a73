"""Simulator-only augmentation: recorded frames seen again from laterally offset and rotated camera
poses, labelled by the expert (the paper's input/output shifting done with the renderer instead of
an image shift, §3.2.2). A recorded frame's ground-truth pose (kept for metrics, never a model
input) is moved sideways by up to ``LATERAL_M`` and turned by up to ``YAW_DEG``; the simulator
renders what the camera would see there and the scripted expert says what it would command there,
which is a correction back to the route. These are the off-route states a learner visits and a
human demonstrator rarely records — DAgger's data without running the learner.

Cache files: ``<project>/cache/features/<encoder id>/pass-<id>.views.npz`` beside the pass's
feature file, rebuilt when the pass changes. Trajectories taught outside the simulator (no route,
no ground truth) simply have none.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from sim.expert import Expert
from sim.sim import Sim, SimConfig
from sim.variations import apply_variation
from sim.world import Pose2D, load_world
from tng_studio.learning.features import CacheStats, PooledEncoder, _signature, cache_dir
from tng_studio.store import Pass, ProjectStore

LATERAL_M = 0.35  # largest sideways offset of the camera (m)
YAW_DEG = 12.0  # largest rotation (degrees)
EVERY = 1  # one view per this many recorded frames
MIN_CLEARANCE_M = 0.05  # a view inside furniture is skipped
VERSION = "views-2"


@dataclass(frozen=True)
class PassViews:
    pass_id: int
    frame_ids: np.ndarray
    pooled: np.ndarray  # (N, D)
    v: np.ndarray  # expert labels at the offset poses
    w: np.ndarray


def cache_views(
    store: ProjectStore,
    encoder: PooledEncoder,
    passes: Sequence[Pass],
    seed: int = 0,
    progress: Callable[[float], None] | None = None,
) -> CacheStats:
    """Render, label and encode offset views of every simulator pass without an up-to-date file."""
    started, images, cached = time.perf_counter(), 0, 0
    folder = cache_dir(store, encoder.id)
    folder.mkdir(parents=True, exist_ok=True)
    todo = []
    for p in passes:
        t = store.trajectory(p.trajectory_id)
        frames = store.frames(p.id)
        if p.status != "complete" or not t.route or not frames or frames[0].gt_x is None:
            continue
        path = folder / f"pass-{p.id}.views.npz"
        sig = f"{VERSION}:{_signature(frames)}"
        if path.exists():
            with np.load(path) as old:
                if str(old["signature"]) == sig:
                    continue
        todo.append((p, t.route, frames, path, sig))
    if not todo:
        return CacheStats(len(passes), 0, 0, time.perf_counter() - started)
    base = load_world(store.world)
    sims: dict[tuple[str, int], Sim] = {}
    try:
        for k, (p, route_name, frames, path, sig) in enumerate(todo):
            key = (p.variation, p.seed or 0)
            if key not in sims:
                sims[key] = Sim(apply_variation(base, p.variation, p.seed or 0), SimConfig())
                sims[key].reset(p.seed or 0, route_name)  # places the walkers (clearance needs them)
            sim = sims[key]
            route = sim.world.route(route_name)
            rng = np.random.default_rng([seed, p.id])
            ids, imgs, vs, ws = [], [], [], []
            chosen = frames[::EVERY]
            for n, f in enumerate(chosen):
                if progress and n % 10 == 0:
                    progress((k + n / len(chosen)) / len(todo))
                assert f.gt_x is not None and f.gt_y is not None and f.gt_theta is not None
                true = Pose2D(f.gt_x, f.gt_y, f.gt_theta)
                pose = None
                for scale in (1.0, 0.5, 0.25):
                    lateral = scale * rng.uniform(-LATERAL_M, LATERAL_M)
                    yaw = math.radians(scale * rng.uniform(-YAW_DEG, YAW_DEG))
                    cand = Pose2D(true.x - lateral * math.sin(true.theta), true.y + lateral * math.cos(true.theta), true.theta + yaw)
                    if sim.clearance(cand) >= MIN_CLEARANCE_M:
                        pose = cand
                        break
                if pose is None:
                    continue
                expert = Expert(route)
                expert.reset(true)
                label = expert.act(pose, sim.dt)
                ids.append(f.id)
                imgs.append(sim.render(pose))
                vs.append(label.v)
                ws.append(label.w)
            pooled = encoder.encode_pooled(np.stack(imgs)) if imgs else np.zeros((0, 1280), np.float32)
            images += len(imgs)
            tmp = path.with_name(path.stem + ".tmp.npz")
            np.savez(
                tmp, signature=np.array(sig), frame_ids=np.array(ids), pooled=pooled.astype(np.float32), v=np.array(vs), w=np.array(ws)
            )
            tmp.replace(path)
            cached += 1
            if progress:
                progress((k + 1) / len(todo))
    finally:
        for s in sims.values():
            s.close()
    return CacheStats(len(passes), cached, images, time.perf_counter() - started)


def load_views(store: ProjectStore, encoder_id: str, pass_id: int) -> PassViews | None:
    """The pass's offset views, or None when it has none (not a simulator pass, or not cached)."""
    path = cache_dir(store, encoder_id) / f"pass-{pass_id}.views.npz"
    if not path.exists():
        return None
    with np.load(path) as d:
        return PassViews(pass_id, d["frame_ids"], d["pooled"], d["v"], d["w"])
