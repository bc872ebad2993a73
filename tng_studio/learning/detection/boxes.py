"""Boxes: a command's label box, the anchors of each map level, and box encoding, decoding and overlap."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from tng_studio.learning.detection.config import BOX_WEIGHTS, LEVELS, MAX_LOG_SCALE, DetectionConfig
from tng_studio.learning.encoder import MAP_STRIDES, feature_shapes

# ---- labels ---------------------------------------------------------------------------------------


def label_boxes(w: np.ndarray | Sequence[float], input_size: tuple[int, int], config: DetectionConfig) -> np.ndarray:
    """The label box of each turn rate ``w`` (rad/s, left positive): (N, 4) float32 ``x0, y0, x1, y1``
    in pixels of an (H, W) image, vertically centred, shifted left for a left turn (module docstring)."""
    h, width = input_size
    turn = np.clip(np.asarray(w, np.float64) / config.full_shift_w, -1.0, 1.0)
    cx = width / 2.0 - turn * config.max_shift * width
    bw, bh = config.box_width * width, config.box_height * h
    cy = np.full_like(cx, h / 2.0)
    return np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], axis=-1).astype(np.float32)


def turn_rate_of_box(cx: np.ndarray | float, width: int, config: DetectionConfig) -> np.ndarray:
    """The turn rate (rad/s) whose label box is centred at ``cx`` pixels: the inverse of :func:`label_boxes`
    (clipped to ±``full_shift_w``)."""
    e = (np.asarray(cx, np.float64) - width / 2.0) / width
    return np.asarray(np.clip(-e / config.max_shift, -1.0, 1.0) * config.full_shift_w)


# ---- anchors and boxes ----------------------------------------------------------------------------


def make_anchors(input_size: tuple[int, int], config: DetectionConfig) -> np.ndarray:
    """Anchors (K, 4) ``x0, y0, x1, y1`` in pixels, in the order of :class:`Detector`'s outputs: level
    c3, c4, c5; within a level row by row, column by column, then each (scale, aspect). Centres sit at
    ``(j + 0.5) · stride``."""
    h, width = input_size
    shapes = feature_shapes(input_size)
    bw, bh = config.box_width * width, config.box_height * h
    sizes = [(bw * s / math.sqrt(a), bh * s * math.sqrt(a)) for s in config.anchor_scales for a in config.anchor_aspects]
    out = []
    for name in LEVELS:
        _, rows, cols = shapes[name]
        stride = MAP_STRIDES[name]
        ys, xs = np.meshgrid((np.arange(rows) + 0.5) * stride, (np.arange(cols) + 0.5) * stride, indexing="ij")
        centres = np.stack([xs.ravel(), ys.ravel()], axis=-1)[:, None, :]  # (rows*cols, 1, 2)
        half = np.array(sizes, np.float64)[None, :, :] / 2.0  # (1, A, 2)
        out.append(np.concatenate([centres - half, centres + half], axis=-1).reshape(-1, 4))
    return np.concatenate(out).astype(np.float32)


def box_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """IoU of boxes (N, 4) with boxes (K, 4), ``x0, y0, x1, y1``: (N, K)."""
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    lt = torch.maximum(a[:, None, :2], b[None, :, :2])
    rb = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(dim=-1)
    return inter / (area_a[:, None] + area_b[None, :] - inter)


def encode_boxes(boxes: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """Weighted deltas (…, 4) of ``boxes`` relative to ``anchors`` (same leading shape)."""
    aw, ah = anchors[..., 2] - anchors[..., 0], anchors[..., 3] - anchors[..., 1]
    ax, ay = anchors[..., 0] + aw / 2, anchors[..., 1] + ah / 2
    bw, bh = boxes[..., 2] - boxes[..., 0], boxes[..., 3] - boxes[..., 1]
    bx, by = boxes[..., 0] + bw / 2, boxes[..., 1] + bh / 2
    wx, wy, ww, wh = BOX_WEIGHTS
    return torch.stack([wx * (bx - ax) / aw, wy * (by - ay) / ah, ww * torch.log(bw / aw), wh * torch.log(bh / ah)], dim=-1)


def decode_boxes(deltas: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """Boxes (…, 4) from weighted deltas relative to ``anchors``: the inverse of :func:`encode_boxes`,
    in numpy (float32): the control loop decodes one box per frame, where torch's per-call cost on
    small tensors exceeds the arithmetic."""
    aw, ah = anchors[..., 2] - anchors[..., 0], anchors[..., 3] - anchors[..., 1]
    ax, ay = anchors[..., 0] + aw / 2, anchors[..., 1] + ah / 2
    wx, wy, ww, wh = BOX_WEIGHTS
    cx, cy = ax + deltas[..., 0] / wx * aw, ay + deltas[..., 1] / wy * ah
    bw = aw * np.exp(np.minimum(deltas[..., 2] / ww, MAX_LOG_SCALE))
    bh = ah * np.exp(np.minimum(deltas[..., 3] / wh, MAX_LOG_SCALE))
    return np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], axis=-1).astype(np.float32)
