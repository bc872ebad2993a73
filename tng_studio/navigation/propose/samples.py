"""The proposer's samples: recorded frames of each trajectory taken every :data:`SAMPLE_M` metres of
odometry and wherever it turned by :data:`SAMPLE_TURN` (corners are where routes meet), with their
pooled encoder features (the training cache when it is current, else encoded now) centred on the
project's mean and normalised, and the views kept on the drive between passes."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.geometry import wrap_angle
from tng_studio.learning.features import FEATURES_VERSION, cache_dir, cache_is_current, frames_signature
from tng_studio.learning.recogniser import Features
from tng_studio.store import Frame, ProjectStore

SAMPLE_M = 0.6  # metres of odometry between samples
SAMPLE_TURN = math.radians(12)  # or this much turning since the last sample


@dataclass
class Samples:
    """The sampled frames of one trajectory, over all its complete passes."""

    name: str
    frames: list[Frame]
    pass_ids: np.ndarray
    s: np.ndarray  # odometry distance along the pass
    pooled: np.ndarray  # (N, D)
    features: list[Features | None]


def _sample(frames: Sequence[Frame]) -> list[int]:
    keep, last = [], None
    for k, f in enumerate(frames):
        if (
            last is None
            or f.odom_distance - last.odom_distance >= SAMPLE_M
            or abs(wrap_angle(f.odom_theta - last.odom_theta)) >= SAMPLE_TURN
        ):
            keep.append(k)
            last = f
    return keep


def normalised(pooled: np.ndarray, mean: np.ndarray) -> np.ndarray:
    """Pooled features centred on the project's mean and of unit length (cosine similarity)."""
    x = pooled - mean
    return np.asarray(x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-9), np.float32)


def _pooled(
    store: ProjectStore,
    frames: Sequence[Frame],
    picked: Sequence[int],
    pass_id: int,
    encode: Callable[[np.ndarray], np.ndarray],
    encoder_id: str,
) -> np.ndarray:
    """Pooled features of the picked frames: from the training cache when it is current, else encoded now."""
    path = cache_dir(store, encoder_id) / f"pass-{pass_id}.npz"
    if cache_is_current(path, frames_signature(frames, FEATURES_VERSION)):
        with np.load(path) as d:
            return np.asarray(d["pooled"][list(picked)], np.float32)
    out = []
    for i in range(0, len(picked), 64):
        chunk = picked[i : i + 64]
        out.append(encode(np.stack([store.load_image(frames[k].image) for k in chunk])))
    return np.concatenate(out).astype(np.float32)


def collect(store: ProjectStore, encode: Callable[[np.ndarray], np.ndarray], encoder_id: str, only: set[int] | None) -> list[Samples]:
    out = []
    for t in store.trajectories():
        frames_all: list[Frame] = []
        pass_ids, s, pooled = [], [], []
        for p in store.passes(t.id):
            if p.status != "complete" or (only is not None and p.id not in only):
                continue
            frames = store.frames(p.id)
            picked = _sample(frames)
            if not picked:
                continue
            pooled.append(_pooled(store, frames, picked, p.id, encode, encoder_id))
            for k in picked:
                frames_all.append(frames[k])
                pass_ids.append(p.id)
                s.append(frames[k].odom_distance)
        if frames_all:
            out.append(Samples(t.name, frames_all, np.array(pass_ids), np.array(s), np.concatenate(pooled), [None] * len(frames_all)))
    return out


DRIVE = "(the drive between passes)"  # the views kept while no pass was recording, as one more set of samples


def drive_samples(
    store: ProjectStore, frames: Sequence[str], within: set[int] | dict[int, Any], encode: Callable[[np.ndarray], np.ndarray]
) -> Samples | None:
    """The views kept on the odometry track of each shared odometry frame (the drive from one pass
    to the next; those ``within`` the map, by minus their track id), as samples: they tie together
    the passes whose lines the drive follows."""
    got: list[Frame] = []
    pids: list[int] = []
    for k, name in enumerate(frames):
        for t in store.track(name):
            if t.image and -t.id in within:
                gt = t.gt or (None, None, None)
                view = Frame(-t.id, -(k + 1), len(got), 0.0, t.image, 0.0, 0.0, t.x, t.y, t.theta, t.distance, "operator", *gt)
                got.append(view)
                pids.append(-(k + 1))
    if not got:
        return None
    pooled = np.concatenate([encode(np.stack([store.load_image(f.image) for f in got[i : i + 64]])) for i in range(0, len(got), 64)])
    return Samples(DRIVE, got, np.array(pids), np.array([f.odom_distance for f in got]), pooled.astype(np.float32), [None] * len(got))


def subset(smp: Samples, passes: set[int]) -> Samples | None:
    """The samples of ``smp`` on the given passes (None if there are none)."""
    keep = np.flatnonzero(np.isin(smp.pass_ids, list(passes)))
    if not len(keep):
        return None
    return Samples(
        smp.name, [smp.frames[k] for k in keep], smp.pass_ids[keep], smp.s[keep], smp.pooled[keep], [smp.features[k] for k in keep]
    )
