"""Feature caching and training data: the frozen encoder runs once per recorded frame (and per
augmented copy), and its pooled features (the classifier's) and column features (the regression
controllers', :func:`~tng_studio.learning.encoder.column_features`) are kept in the project for the
heads to train on.

Augmentations from the paper, applied to images before encoding:
- **input/output shifting**: the image is shifted sideways by ``dx`` pixels, as if the camera were
  turned by ``dx · hfov / width``; the turn label is corrected to steer back
  (``ω' = ω − K · angle``, a camera turned left must turn right);
- **random lighting**: gain, gamma and colour cast;
- **regional dropout**: a random rectangle is blanked.

Cache files: ``<project>/cache/features/<encoder id>/pass-<id>.npz``, rebuilt when the pass changes.
"""

from __future__ import annotations

import hashlib
import math
import os
import re
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

from tng_studio.learning.encoder import column_features
from tng_studio.learning.heads import CommandScale, TrainingError
from tng_studio.store import Frame, Pass, ProjectStore

HFOV = math.radians(70.58)
PAUSE_EPS = 1e-3  # |v| (m/s) and |w| (rad/s) at most this: the operator paused; not a driving example
SHIFT_PX = 12  # largest augmentation shift at 160 px width (5.3 degrees)
SHIFT_GAIN = 1.5  # rad/s of corrective turn per radian of heading error


class PooledEncoder(Protocol):
    """What the caches need from an encoder: an id, pooled features (N, D) for (N, H, W, 3) uint8,
    and the whole pass (:class:`~tng_studio.learning.encoder.EncoderOutput`, whose c5 maps give the
    regression heads' column features)."""

    @property
    def id(self) -> str: ...

    def encode_pooled(self, images: np.ndarray) -> np.ndarray: ...

    def encode(self, images: np.ndarray) -> Any: ...


# What a cache file holds besides the pooled features: it is part of every file's signature, so a
# cache made before is rebuilt rather than read without them.
FEATURES_VERSION = "pooled+columns, drawn by pass_seed"


def pooled_and_columns(encoder: PooledEncoder, images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One encoder pass: (pooled features, column features) of (N, H, W, 3) uint8 images."""
    out = encoder.encode(images)
    return np.asarray(out.pooled, np.float32), column_features(out.c5)


def shift_image(image: np.ndarray, dx: int) -> np.ndarray:
    """Shift sideways by ``dx`` pixels (positive: content moves right), edges replicated."""
    h, w = image.shape[:2]
    m = np.array([[1, 0, dx], [0, 1, 0]], dtype=np.float32)
    return np.asarray(cv2.warpAffine(image, m, (w, h), borderMode=cv2.BORDER_REPLICATE))


def shift_label(w: float, dx: int, width: int) -> float:
    """The corrected turn rate for an image shifted by ``dx`` pixels."""
    angle = dx * HFOV / width  # the camera looks this much to the left of the expert's heading
    return w - SHIFT_GAIN * angle


_LEVELS = np.arange(256, dtype=np.float32)[:, None] / np.float32(255.0)  # (256, 1): every uint8 value


def photometric(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Random lighting (gamma, gain, colour cast) and regional dropout of an (H, W, 3) uint8 image.

    The lighting is a function of each pixel's value per channel, so it is computed once for the
    256 levels (float32, the same arithmetic as per pixel) and applied as a lookup table: an order of
    magnitude faster than per pixel, the same bytes."""
    gamma = rng.uniform(0.7, 1.4)
    gain = rng.uniform(0.6, 1.3)
    cast = rng.uniform(0.85, 1.15, size=3)
    table = np.clip(_LEVELS**gamma * gain * cast * 255.0, 0, 255).astype(np.uint8)  # (256, 3)
    out = np.asarray(cv2.LUT(np.ascontiguousarray(image), table.reshape(1, 256, 3)))
    h, w = image.shape[:2]
    bw, bh = int(rng.integers(w // 8, w // 3)), int(rng.integers(h // 8, h // 3))
    x0, y0 = int(rng.integers(0, w - bw)), int(rng.integers(0, h - bh))
    out[y0 : y0 + bh, x0 : x0 + bw] = np.clip(np.float32(rng.uniform(0, 1)) * np.float32(255.0), 0, 255).astype(np.uint8)
    return out


@dataclass(frozen=True)
class PassFeatures:
    pass_id: int
    frame_ids: np.ndarray  # (N,)
    pooled: np.ndarray  # (N, D) original frames
    shifted: np.ndarray  # (N, D) frames shifted by shift_dx
    shift_dx: np.ndarray  # (N,) pixels
    photo: np.ndarray  # (N, D) lighting + dropout
    columns: np.ndarray  # (N, C) column features (encoder.column_features) of the original frames,
    shifted_columns: np.ndarray  # of the shifted ones
    photo_columns: np.ndarray  # and of the lighting + dropout ones


@dataclass(frozen=True)
class CacheStats:
    passes: int
    cached: int  # passes (re)computed now
    images: int  # images encoded now (frames x 3 with augmentation)
    seconds: float

    @property
    def images_per_s(self) -> float:
        return self.images / self.seconds if self.seconds > 0 else 0.0


def cache_folder(store: ProjectStore, what: str, encoder_id: str) -> Path:
    """``<project>/cache/<what>/<encoder id>``: caches of one encoder's outputs."""
    return store.root / "cache" / what / re.sub(r"[^A-Za-z0-9_.@-]", "_", encoder_id)


def cache_dir(store: ProjectStore, encoder_id: str) -> Path:
    return cache_folder(store, "features", encoder_id)


def pass_seed(p: Pass) -> list[int]:
    """The seed of a pass's random draws (augmentations, offset views): which pass of which
    trajectory it is, never its database id. A pass recorded elsewhere and handed over (a DAgger
    task on a Ray node) is stored under whatever id is free when it arrives, and the same pass must
    give the same training data wherever and in whatever order it was recorded."""
    return [p.trajectory_id, p.number]


def frames_signature(frames: Sequence[Frame], salt: str = "") -> str:
    """Changes when a pass's frames (ids, images) change — or ``salt``, what is cached for them."""
    h = hashlib.sha256(salt.encode())
    for f in frames:
        h.update(f"{f.id}:{f.image};".encode())
    return h.hexdigest()[:16]


def cache_is_current(path: Path, signature: str, copies: int = 1) -> bool:
    """A cache file exists, was made for ``signature`` and holds at least ``copies`` copies of each
    frame (files that do not say how many hold one). A damaged file is not current: it is rebuilt."""
    if not path.exists():
        return False
    try:
        with np.load(path) as old:
            return str(old["signature"]) == signature and int(old.get("copies", 1)) >= copies
    except Exception:  # e.g. cut short by a full disk
        return False


def save_atomically(path: Path, arrays: dict[str, Any]) -> None:
    """Write a cache file beside ``path`` and rename it into place, so a reader never sees half a file.
    The temporary name is the writer's own (its machine and process): two jobs caching the same pass
    at once, on one machine or on two sharing the project folder, never write into one file."""
    tmp = path.with_name(f"{path.stem}.{socket.gethostname()}-{os.getpid()}.tmp.npz")
    try:
        np.savez(tmp, **arrays)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


def cache_features(
    store: ProjectStore,
    encoder: PooledEncoder,
    passes: Sequence[Pass] | None = None,
    batch: int = 64,
    progress: Callable[[float, str], None] | None = None,
    folder: Path | None = None,
) -> CacheStats:
    """Encode every complete pass that has no up-to-date cache file (in ``folder``, by default the
    project's cache of this encoder; a benchmark passes a scratch folder)."""
    todo = [p for p in (passes if passes is not None else store.passes()) if p.status == "complete"]
    folder = folder if folder is not None else cache_dir(store, encoder.id)
    folder.mkdir(parents=True, exist_ok=True)
    started, images, cached = time.perf_counter(), 0, 0
    for k, p in enumerate(todo):
        frames = store.frames(p.id)
        path = folder / f"pass-{p.id}.npz"
        sig = frames_signature(frames, FEATURES_VERSION)
        if cache_is_current(path, sig):
            continue
        rng = np.random.default_rng(pass_seed(p))
        pooled, shifted, photo, dxs, columns = [], [], [], [], []
        for i in range(0, len(frames), batch):
            chunk = frames[i : i + batch]
            imgs = np.stack([store.load_image(f.image) for f in chunk])
            dx = rng.integers(-SHIFT_PX, SHIFT_PX + 1, size=len(chunk))
            dx[dx == 0] = 1
            shifted_imgs = np.stack([shift_image(im, int(d)) for im, d in zip(imgs, dx, strict=True)])
            photo_imgs = np.stack([photometric(im, rng) for im in imgs])
            out, cols = pooled_and_columns(encoder, np.concatenate([imgs, shifted_imgs, photo_imgs]))
            n = len(chunk)
            pooled.append(out[:n])
            shifted.append(out[n : 2 * n])
            photo.append(out[2 * n :])
            columns.append(cols.reshape(3, n, -1))
            dxs.append(dx)
            images += 3 * n
            if progress:
                progress((k + (i + n) / max(len(frames), 1)) / max(len(todo), 1), f"features: pass {p.id}")
        save_atomically(
            path,
            {
                "signature": np.array(sig),
                "frame_ids": np.array([f.id for f in frames]),
                "pooled": np.concatenate(pooled).astype(np.float32),
                "shifted": np.concatenate(shifted).astype(np.float32),
                "shift_dx": np.concatenate(dxs),
                "photo": np.concatenate(photo).astype(np.float32),
                **dict(zip(("columns", "shifted_columns", "photo_columns"), np.concatenate(columns, axis=1), strict=True)),
            },
        )
        cached += 1
    return CacheStats(len(todo), cached, images, time.perf_counter() - started)


def load_pass_features(store: ProjectStore, encoder_id: str, pass_id: int) -> PassFeatures:
    path = cache_dir(store, encoder_id) / f"pass-{pass_id}.npz"
    if not path.exists():
        raise TrainingError(f"{path}: no cached features for pass {pass_id}; run feature caching (it is part of `tng-studio train`)")
    with np.load(path) as d:
        if "columns" not in d:
            raise TrainingError(f"{path}: cached before column features; run feature caching again (it is part of `tng-studio train`)")
        return PassFeatures(
            pass_id,
            d["frame_ids"],
            d["pooled"],
            d["shifted"],
            d["shift_dx"],
            d["photo"],
            d["columns"],
            d["shifted_columns"],
            d["photo_columns"],
        )


# ---- the simulator's offset views (written by sim_views, read by the training sets) ----------


@dataclass(frozen=True)
class PassViews:
    pass_id: int
    frame_ids: np.ndarray
    pooled: np.ndarray  # (N, D)
    columns: np.ndarray  # (N, C) column features (encoder.column_features)
    v: np.ndarray  # expert labels at the offset poses
    w: np.ndarray


def views_path(store: ProjectStore, encoder_id: str, pass_id: int) -> Path:
    """Where a pass's simulator views (:mod:`~tng_studio.learning.sim_views` renders them) are cached."""
    return cache_dir(store, encoder_id) / f"pass-{pass_id}.views.npz"


def changed_views_path(store: ProjectStore, encoder_id: str, pass_id: int) -> Path:
    """Where a pass's views in changed copies of its building (:mod:`~tng_studio.learning.changed_views`) are cached."""
    return cache_dir(store, encoder_id) / f"pass-{pass_id}.changed.npz"


def load_views(store: ProjectStore, encoder_id: str, pass_id: int) -> PassViews | None:
    """The pass's offset views, or None when it has none (not a simulator pass, or not cached)."""
    path = views_path(store, encoder_id, pass_id)
    if not path.exists():
        return None
    with np.load(path) as d:
        if "columns" not in d:
            return None  # made before column features: rebuilt by the next training
        return PassViews(pass_id, d["frame_ids"], d["pooled"], d["columns"], d["v"], d["w"])


# ---- training sets --------------------------------------------------------------------------


@dataclass(frozen=True)
class Split:
    """Which complete passes train and which one is held out, per trajectory."""

    train: dict[int, list[Pass]]  # trajectory id -> passes
    held_out: dict[int, Pass | None]


def split_passes(store: ProjectStore) -> Split:
    """The last complete taught pass of each trajectory is held out (when it has two or more);
    DAgger passes always train."""
    train: dict[int, list[Pass]] = {}
    held: dict[int, Pass | None] = {}
    for t in store.trajectories():
        complete = [p for p in store.passes(t.id) if p.status == "complete"]
        taught = [p for p in complete if p.driver != "dagger"]
        relabelled = [p for p in complete if p.driver == "dagger"]
        if len(taught) >= 2:
            train[t.id], held[t.id] = taught[:-1] + relabelled, taught[-1]
        else:
            train[t.id], held[t.id] = taught + relabelled, None
    return Split(train, held)


def regression_data(
    store: ProjectStore,
    encoder_id: str,
    passes: Sequence[Pass],
    scale: CommandScale,
    augment: bool = True,
    more_views: Callable[[Pass], PassViews | None] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(column features, targets in [-1.5, 1.5]) for the given passes, with augmented copies (and,
    with ``augment``, the simulator's offset views of :mod:`~tng_studio.learning.sim_views` when
    cached, and each pass's ``more_views``). Frames where the operator's command was zero
    (``PAUSE_EPS``) are left out: pauses, not driving."""
    xs, ys = [], []
    for p in passes:
        feats = load_pass_features(store, encoder_id, p.id)
        frames = {f.id: f for f in store.frames(p.id)}
        v = np.array([frames[int(i)].v for i in feats.frame_ids])
        w = np.array([frames[int(i)].w for i in feats.frame_ids])
        # Frames where the operator's command was zero are pauses (to mark a place, to look), not
        # driving: learned, they teach the controller to stop where the operator stopped.
        moving = (np.abs(v) > PAUSE_EPS) | (np.abs(w) > PAUSE_EPS)
        v, w = v[moving], w[moving]
        xs.append(feats.columns[moving])
        ys.append(scale.to_output(v, w))
        if augment:
            w_shift = np.array([shift_label(wi, int(dx), 160) for wi, dx in zip(w, feats.shift_dx[moving], strict=True)])
            xs += [feats.shifted_columns[moving], feats.photo_columns[moving]]
            ys += [scale.to_output(v, w_shift), scale.to_output(v, w)]
            for views in (load_views(store, encoder_id, p.id), more_views(p) if more_views else None):
                if views is not None and len(views.frame_ids):
                    xs.append(views.columns)
                    ys.append(scale.to_output(views.v, views.w))
    return np.concatenate(xs), np.concatenate(ys)


def classifier_data(
    store: ProjectStore, encoder_id: str, passes_by_class: Sequence[Sequence[Pass]], augment: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    xs, ys = [], []
    for label, passes in enumerate(passes_by_class):
        for p in passes:
            feats = load_pass_features(store, encoder_id, p.id)
            parts = [feats.pooled, feats.shifted, feats.photo] if augment else [feats.pooled]
            views = load_views(store, encoder_id, p.id) if augment else None
            if views is not None and len(views.frame_ids):
                parts.append(views.pooled)
            for part in parts:
                xs.append(part)
                ys.append(np.full(len(part), label, dtype=np.int64))
    return np.concatenate(xs), np.concatenate(ys)


def data_hash(store: ProjectStore, passes: Sequence[Pass], extra: str = "") -> str:
    """A hash of the training data: the frames (ids and images) of the passes, plus settings."""
    h = hashlib.sha256(extra.encode())
    for p in sorted(passes, key=lambda q: q.id):
        h.update(frames_signature(store.frames(p.id)).encode())
    return h.hexdigest()[:16]
