"""The map cache: the encoder's c3–c5 maps of recorded frames (and of rendered offset views) as
``.npz`` files under ``<project>/cache/maps/``, and the training data built from them."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from tng_studio.learning.detection.config import LEVELS, MAPS_VERSION
from tng_studio.learning.detection.training import MapData
from tng_studio.learning.encoder import EncoderOutput, feature_shapes
from tng_studio.learning.features import (
    SHIFT_PX,
    CacheStats,
    cache_folder,
    cache_is_current,
    frames_signature,
    pass_seed,
    photometric,
    save_atomically,
    shift_image,
    shift_label,
)
from tng_studio.learning.heads import TrainingError
from tng_studio.learning.sim_views import render_views, stale_views
from tng_studio.store import Frame, Pass, ProjectStore

# ---- the map cache --------------------------------------------------------------------------------


class MapEncoder(Protocol):
    """What the map cache needs from an encoder: an id naming its features, its (H, W) input size and one
    pass giving the maps."""

    @property
    def id(self) -> str: ...

    input_size: tuple[int, int]

    def encode(self, images: np.ndarray) -> EncoderOutput: ...


@dataclass(frozen=True)
class PassMaps:
    """One pass's cached maps: ``c3``… have a leading copy axis (original, shifted, lighting + dropout; only
    the original for a pass cached without augmentation), then (N, C, h, w) float16; ``shift_dx`` (N,)
    pixels of the shifted copy on an ``image_width`` image."""

    pass_id: int
    frame_ids: np.ndarray
    c3: np.ndarray
    c4: np.ndarray
    c5: np.ndarray
    shift_dx: np.ndarray
    image_width: int


MapCacheStats = CacheStats  # what the map caches report (same fields as the feature cache's)


def maps_dir(store: ProjectStore, encoder_id: str) -> Path:
    return cache_folder(store, "maps", encoder_id)


def _signature(frames: Sequence[Frame]) -> str:
    """Changes when the pass's frames (ids, images) or what is cached for them changes."""
    return frames_signature(frames, salt=f"maps v{MAPS_VERSION} shift {SHIFT_PX};")


def cache_maps(
    store: ProjectStore,
    encoder: MapEncoder,
    passes: Sequence[Pass],
    augment: bool = True,
    batch: int = 32,
    progress: Callable[[float, str], None] | None = None,
) -> MapCacheStats:
    """Encode every complete pass of ``passes`` whose cache file is missing or stale: each frame and, with
    ``augment``, a copy shifted sideways by a random nonzero ``dx`` in [−SHIFT_PX, SHIFT_PX] pixels and a
    lighting + regional dropout copy (seeded by the pass id, so a rebuild gives the same copies). Without
    ``augment`` (a held-out pass: evaluation only) a third of the work; a file with the copies is current
    for both."""
    todo = [p for p in passes if p.status == "complete"]
    folder = maps_dir(store, encoder.id)
    folder.mkdir(parents=True, exist_ok=True)
    started, images, cached = time.perf_counter(), 0, 0
    for k, p in enumerate(todo):
        frames = store.frames(p.id)
        path = folder / f"pass-{p.id}.npz"
        sig = _signature(frames)
        copies = 3 if augment else 1
        if cache_is_current(path, sig, copies):
            continue
        rng = np.random.default_rng([10_000, *pass_seed(p)])
        parts: dict[str, list[np.ndarray]] = {name: [] for name in LEVELS}
        dxs, width = [], 0
        for i in range(0, len(frames), batch):
            chunk = frames[i : i + batch]
            imgs = np.stack([store.load_image(f.image) for f in chunk])
            width = imgs.shape[2]
            n = len(chunk)
            if augment:
                dx = rng.integers(-SHIFT_PX, SHIFT_PX + 1, size=n)
                dx[dx == 0] = 1
                shifted = np.stack([shift_image(im, int(d)) for im, d in zip(imgs, dx, strict=True)])
                photo = np.stack([photometric(im, rng) for im in imgs])
                out = encoder.encode(np.concatenate([imgs, shifted, photo]))
            else:
                dx = np.zeros(n, np.int64)
                out = encoder.encode(imgs)
            for name in LEVELS:
                parts[name].append(getattr(out, name).astype(np.float16).reshape(copies, n, *getattr(out, name).shape[1:]))
            dxs.append(dx)
            images += copies * n
            if progress:
                progress((k + (i + n) / max(len(frames), 1)) / len(todo), f"maps: pass {p.id}")
        if not frames:
            continue
        arrays: dict[str, Any] = {name: np.concatenate(parts[name], axis=1) for name in LEVELS}
        arrays.update(
            signature=np.array(sig),
            copies=np.array(copies),
            frame_ids=np.array([f.id for f in frames]),
            shift_dx=np.concatenate(dxs),
            image_width=np.array(width),
        )
        save_atomically(path, arrays)
        cached += 1
    return MapCacheStats(len(todo), cached, images, time.perf_counter() - started)


def load_pass_maps(store: ProjectStore, encoder_id: str, pass_id: int) -> PassMaps:
    path = maps_dir(store, encoder_id) / f"pass-{pass_id}.npz"
    if not path.exists():
        raise TrainingError(f"{path}: no cached maps for pass {pass_id}; run cache_maps first (the detection job does)")
    try:
        with np.load(path) as d:
            return PassMaps(pass_id, d["frame_ids"], d["c3"], d["c4"], d["c5"], d["shift_dx"], int(d["image_width"]))
    except Exception as e:
        raise TrainingError(f"{path}: unreadable map cache ({type(e).__name__}: {e}); delete it and train again") from e


@dataclass(frozen=True)
class PassViewMaps:
    """One pass's offset views: c3–c5 maps (N, C, h, w) float16 of frames rendered from offset camera
    poses, and the expert's turn rate ``w`` (rad/s) at each of those poses."""

    pass_id: int
    frame_ids: np.ndarray
    c3: np.ndarray
    c4: np.ndarray
    c5: np.ndarray
    w: np.ndarray


def _views_path(store: ProjectStore, encoder_id: str, pass_id: int) -> Path:
    return maps_dir(store, encoder_id) / f"pass-{pass_id}.views.npz"


def cache_map_views(
    store: ProjectStore,
    encoder: MapEncoder,
    passes: Sequence[Pass],
    seed: int = 0,
    batch: int = 32,
    progress: Callable[[float, str], None] | None = None,
) -> MapCacheStats:
    """Simulator-only augmentation, as :mod:`~tng_studio.learning.sim_views` does for the pooled features:
    every recorded frame is rendered again from its ground-truth pose moved sideways by up to ``LATERAL_M``
    and turned by up to ``YAW_DEG`` (halved, then quartered, when that pose is inside furniture; skipped
    if still inside), labelled with the expert's command there — a correction back to the route — and
    its maps cached in ``pass-<id>.views.npz``. These are the off-route states a learner visits and a
    human demonstrator rarely records. Passes without a simulator route or ground truth are skipped."""
    started, images, cached = time.perf_counter(), 0, 0
    maps_dir(store, encoder.id).mkdir(parents=True, exist_ok=True)
    todo = stale_views(store, passes, lambda p: _views_path(store, encoder.id, p.id), f"views seed {seed} by pass_seed")
    shapes = feature_shapes(encoder.input_size)

    def encode(images: np.ndarray) -> dict[str, np.ndarray]:
        out = encoder.encode(images)
        return {name: getattr(out, name).astype(np.float16) for name in LEVELS}

    flat = (lambda f: progress(f, "offset views")) if progress else None
    for task, views in render_views(store, todo, encode, seed, batch, flat):
        arrays: dict[str, Any] = {
            name: np.concatenate([b[name] for b in views.encoded]) if views.encoded else np.zeros((0, *shapes[name]), np.float16)
            for name in LEVELS
        }
        arrays.update(signature=np.array(task.signature), frame_ids=np.array(views.frame_ids, np.int64), w=np.array(views.w, np.float32))
        save_atomically(task.path, arrays)
        images += len(views.frame_ids)
        cached += 1
    return MapCacheStats(len(passes), cached, images, time.perf_counter() - started)


def load_pass_views(store: ProjectStore, encoder_id: str, pass_id: int) -> PassViewMaps | None:
    """The pass's cached offset views, or None when it has none (not a simulator pass, or not cached)."""
    path = _views_path(store, encoder_id, pass_id)
    if not path.exists():
        return None
    try:
        with np.load(path) as d:
            return PassViewMaps(pass_id, d["frame_ids"], d["c3"], d["c4"], d["c5"], d["w"])
    except Exception as e:
        raise TrainingError(f"{path}: unreadable offset-view cache ({type(e).__name__}: {e}); delete it and train again") from e


def map_data(store: ProjectStore, encoder_id: str, passes: Sequence[Pass], augment: bool = True) -> MapData:
    """Training samples of the given passes: every frame labelled with its recorded turn rate and, with
    ``augment``, its shifted copy labelled with the corrected turn rate (``features.shift_label``), its
    lighting + dropout copy with the recorded one, and its offset view (when cached, :func:`cache_map_views`)
    with the expert's."""
    parts: dict[str, list[np.ndarray]] = {"c3": [], "c4": [], "c5": [], "w": []}
    for p in passes:
        maps = load_pass_maps(store, encoder_id, p.id)
        by_id = {f.id: f for f in store.frames(p.id)}
        missing = [int(i) for i in maps.frame_ids if int(i) not in by_id]
        if missing:
            raise TrainingError(f"pass {p.id}: cached maps name frames {missing[:3]} that are gone; delete the map cache and retrain")
        w = np.array([by_id[int(i)].w for i in maps.frame_ids], np.float64)
        if augment and len(maps.c3) < 3:
            raise TrainingError(
                f"pass {p.id}: its maps were cached without the augmented copies (as a held-out pass); "
                "run cache_maps(..., augment=True) for it (the detection job does)"
            )
        copies = [0, 1, 2] if augment else [0]
        labels = {
            0: w,
            1: np.array([shift_label(wi, int(dx), maps.image_width) for wi, dx in zip(w, maps.shift_dx, strict=True)]),
            2: w,
        }
        for c in copies:
            for name in LEVELS:
                parts[name].append(getattr(maps, name)[c])
            parts["w"].append(labels[c])
        views = load_pass_views(store, encoder_id, p.id) if augment else None
        if views is not None and len(views.w):
            for name in LEVELS:
                parts[name].append(getattr(views, name))
            parts["w"].append(views.w.astype(np.float64))
    if not parts["w"]:
        raise TrainingError("detection data: no passes given")
    c3, c4, c5 = (np.concatenate(parts[name]) for name in LEVELS)
    return MapData(c3, c4, c5, np.concatenate(parts["w"]).astype(np.float32))


def straight_speed(frames: Sequence[Frame], straight_w: float = 0.1) -> float:
    """The demonstrations' median forward speed (m/s) on frames driven nearly straight (|ω| < ``straight_w``)."""
    v = np.array([f.v for f in frames if abs(f.w) < straight_w and f.v > 0.05])
    if len(v) == 0:
        raise TrainingError("detection: no frame of the demonstrations drives forward straight; cannot set the controller's speed")
    return float(np.median(v))
