"""The object-detection controller (the paper's §2.2, §3.2.2): a RetinaNet-style detector of one class,
"the direction of movement", on the frozen shared encoder's c3–c5 maps, steered by a PID on the box.

**Labels** come from the recorded commands, one box per frame (:func:`label_boxes`). The paper's box is
896×360 px; taken on a 1280×720 camera image that is 0.7 of the width and 0.5 of the height, so the box
here is ``box_width``·W × ``box_height``·H of the encoder input (112×60 px at 160×120), vertically
centred. Horizontally it is **centred** when the robot drives straight and **shifted toward the turn in
proportion to ω**: a left turn (ω > 0) moves it left in the image. The gain: the shift reaches its
largest value, ``(1 − box_width) / 2`` of the width (24 px at 160 px: the box touches the image edge),
at ``|ω| = full_shift_w`` (1.5 rad/s, the controller range of :class:`~tng_studio.learning.heads.CommandScale`
and the expert's largest turn rate); beyond it the box stays at the edge. So the box centre is

    x_box = W/2 − clip(ω / full_shift_w, −1, 1) · (1 − box_width)/2 · W   pixels,

and :func:`turn_rate_of_box` inverts it. The shifted-image augmentation (``features.shift_image``) gets
the label of its corrected turn rate (``features.shift_label``).

**Model** (:class:`Detector`): a feature pyramid P3–P5 (lateral 1×1 convs on c3, c4, c5 to ``channels``
channels, nearest-neighbour top-down additions, a 3×3 conv on each level), a classification subnet and a
box subnet shared by all levels (``subnet_layers`` 3×3 conv + ReLU, then a 3×3 conv to A scores or 4A
box deltas), over anchors at every position of every level. The object has a single size, so every level
gets anchors of the label box's size and aspect, at ``anchor_scales`` (0.8, 1, 1.25): the stride-8 P3
grid localises finely, P5 sees the widest context. Loss: focal loss (α = 0.25, γ = 2) over anchors —
positive at IoU ≥ 0.5 with the label box (and the best anchor always), negative below 0.4, ignored
between — plus smooth-L1 on the positives' box deltas (weights 10, 10, 5, 5 as in Faster R-CNN), both
divided by the number of positives. Every FPN and subnet parameter is trained with SGD with momentum
(linear warm-up, cosine decay); the backbone stays frozen and shared, so the control loop runs the CNN
once per frame. Not built: RetinaNet's P6–P7 (the label box is 0.7 of the image wide, P5 covers it) and
non-maximum suppression (one box per frame).

Two departures from RetinaNet, because this "object" is not a local pattern but a property of the
whole view (the held-out effect of each is in docs/results/design-choices.md):

- **The view's gist** — c5's image-wide mean, projected on its first ``context_components`` (16)
  principal axes of the training frames and whitened — and **each position's coordinates** (CoordConv,
  in box-delta units) are appended to the input of every subnet conv. Each position of a conv sees a
  local patch only, so without them the box centre barely moves with the view. The whitening is what
  lets SGD learn from the gist: the raw channels are strongly correlated (an ill-conditioned
  covariance), on which SGD oscillates; whitened, it converges to the ridge solution's error.
- The encoder maps are standardised per channel with the training set's statistics (model buffers).

The defaults are small — 32 channels, one hidden layer per subnet (RetinaNet has 256 and four) —
because one class of one size needs little capacity: a wider, deeper head trains several times longer
for no better held-out error and a wider closed-loop lap.

**Decoding**: the highest-scoring anchor gives the box and its confidence (sigmoid of its score).

**Control** (:class:`DetectionController`): a PID on ``e = (x_box − x_centre) / W`` gives
``ω = −(kp·e + ki·∫e dt + kd·de/dt)``, clipped to ±``max_w``. The default ``kp`` is the inverse of the
labelling, ``full_shift_w / ((1 − box_width) / 2)`` = 10 rad/s per image width, so a correct box
reproduces the expert's turn rate; ``ki`` and ``kd`` default to 0 (the labels already are a closed-loop
command). ``v`` is the set speed (the demonstrations' median speed when driving straight) lowered in sharp
turns, linearly to ``min_speed_factor`` of it at ``|ω| = max_w``. Below ``min_confidence`` the
controller is *unsure*: it stops and says why (``controller.unsure``, ``controller.reason``,
``controller.last``). The confidence is lower on views unlike the training data, as the paper says,
but a similar-looking other building scores as high as the route itself: the threshold stops the robot
on views far outside the training data (tune it with the metrics' ``unsure_fraction`` and
``confidence_*``), not in a building it was not taught.

**Training data**: the c3–c5 maps of recorded frames, of a shifted copy and of a lighting + dropout copy
of each are cached as float16 in ``<project>/cache/maps/<encoder id>/pass-<id>.npz``, rebuilt when the
pass's frames change (:func:`cache_maps`); in the simulator also an offset view of each frame, rendered
off the route and labelled by the expert (:func:`cache_map_views`, as ``sim_views`` does for the pooled
features). Turning samples are drawn ``turn_weight`` times as often, as for the regression head. Both
matter in closed loop: demonstrations never leave the route, so without offset views a detector that
drifts has never seen where it is, and with few turning samples it learns to drive straight.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from sim.sim import STOP, Command
from tng_studio.learning.encoder import MAP_CHANNELS, MAP_STRIDES, EncoderOutput, feature_shapes
from tng_studio.learning.features import (
    SHIFT_PX,
    CacheStats,
    cache_folder,
    cache_is_current,
    frames_signature,
    photometric,
    save_atomically,
    shift_image,
    shift_label,
)
from tng_studio.learning.heads import CommandScale, History, Progress, ProgressCallback, TrainingError
from tng_studio.learning.int8_check import Agreement
from tng_studio.learning.models import ModelError, check_compatible
from tng_studio.learning.onnx_detector import NAMES, OnnxDetector, compile_detector, graph_tensor, tensor_graph
from tng_studio.learning.sim_views import render_views, stale_views
from tng_studio.store import Frame, ModelRecord, Pass, ProjectStore

KIND = "detection"
FORMAT_VERSION = 1  # of the published model file
MAPS_VERSION = 1  # of the map cache files: bump when what is cached changes
LEVELS = ("c3", "c4", "c5")
BOX_WEIGHTS = (10.0, 10.0, 5.0, 5.0)  # delta scaling (x, y, log w, log h), as in Faster R-CNN / RetinaNet
_MAX_LOG_SCALE = math.log(1000.0 / 16)  # clamp of decoded log size deltas (torchvision's)


# ---- configuration --------------------------------------------------------------------------------


def _config_from(cls: Any, values: Mapping[str, Any] | None, what: str) -> Any:
    """Build a config dataclass from a (JSON) dict, naming any unknown key and the valid ones."""
    values = dict(values or {})
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise TrainingError(f"{what}: unknown setting(s) {', '.join(unknown)}; valid settings: {', '.join(sorted(known))}")
    try:
        return cls(**values)
    except TypeError as e:
        raise TrainingError(f"{what}: {e}") from e


@dataclass(frozen=True)
class DetectionConfig:
    """Label geometry, anchors, network, loss and optimiser of the detection controller.

    Geometry is in fractions of the encoder input (see the module docstring); ``full_shift_w`` in rad/s.
    """

    # label geometry
    box_width: float = 0.7  # of the image width: the paper's 896 px of 1280
    box_height: float = 0.5  # of the image height: the paper's 360 px of 720
    full_shift_w: float = 1.5  # rad/s at which the box reaches the image edge
    # anchors: the label box's size times each scale, its aspect times each aspect factor
    anchor_scales: tuple[float, ...] = (0.8, 1.0, 1.25)
    anchor_aspects: tuple[float, ...] = (1.0,)
    # network
    channels: int = 32
    subnet_layers: int = 1
    coord_channels: bool = True  # append each position's image x, y to the subnets' input (CoordConv)
    context_components: int = 16  # global context: whitened principal components of c5's image-wide mean (0: none)
    # loss
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    prior: float = 0.01  # initial foreground probability of every anchor (RetinaNet's π)
    positive_iou: float = 0.5
    negative_iou: float = 0.4
    box_beta: float = 0.1  # smooth-L1 transition, in weighted delta units
    # optimiser: SGD with momentum, linear warm-up then cosine decay
    lr: float = 0.01
    momentum: float = 0.9
    weight_decay: float = 1e-4
    warmup_steps: int = 50
    epochs: int = 6
    batch: int = 64
    samples_per_epoch: int = 3000  # a random subset each epoch: 10 Hz frames are highly redundant
    turn_weight: float = 4.0  # samples turning harder than turn_above are drawn this many times as often...
    turn_above: float = 0.3  # ...(rad/s): turns are rare, and missing one leaves the route (as the regression head)
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("anchor_scales", "anchor_aspects"):  # JSON gives lists
            object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))
        if not (0.1 <= self.box_width < 1.0 and 0.1 <= self.box_height <= 1.0):
            raise TrainingError(
                f"box_width={self.box_width}, box_height={self.box_height}: expected fractions of the image, "
                "0.1 <= box_width < 1 (room to shift) and 0.1 <= box_height <= 1"
            )
        if not self.full_shift_w > 0:
            raise TrainingError(f"full_shift_w={self.full_shift_w}: expected a positive turn rate in rad/s (e.g. 1.5)")
        if not self.anchor_scales or not self.anchor_aspects or min(self.anchor_scales + self.anchor_aspects) <= 0:
            raise TrainingError(
                f"anchor_scales={self.anchor_scales}, anchor_aspects={self.anchor_aspects}: expected non-empty positive factors"
            )
        if self.channels < 4 or self.subnet_layers < 0 or not 0 <= self.context_components <= MAP_CHANNELS["c5"]:
            raise TrainingError(
                f"channels={self.channels}, subnet_layers={self.subnet_layers}, context_components={self.context_components}: "
                f"expected channels >= 4, subnet_layers >= 0, 0 <= context_components <= {MAP_CHANNELS['c5']}"
            )
        if not (0 < self.negative_iou <= self.positive_iou <= 1):
            raise TrainingError(
                f"negative_iou={self.negative_iou}, positive_iou={self.positive_iou}: expected 0 < negative <= positive <= 1"
            )
        if not (0 < self.focal_alpha < 1 and self.focal_gamma >= 0 and 0 < self.prior < 1 and self.box_beta >= 0):
            raise TrainingError(
                f"focal_alpha={self.focal_alpha}, focal_gamma={self.focal_gamma}, prior={self.prior}, box_beta={self.box_beta}: "
                "expected 0 < alpha < 1, gamma >= 0, 0 < prior < 1, beta >= 0"
            )
        if self.epochs < 1 or self.batch < 1 or self.samples_per_epoch < 1 or self.warmup_steps < 0:
            raise TrainingError(
                f"epochs={self.epochs}, batch={self.batch}, samples_per_epoch={self.samples_per_epoch}, "
                f"warmup_steps={self.warmup_steps}: expected at least 1 (warm-up at least 0)"
            )
        if self.turn_weight < 1 or self.turn_above < 0:
            raise TrainingError(
                f"turn_weight={self.turn_weight}, turn_above={self.turn_above}: expected a weight of at least 1 (1: every sample "
                "drawn equally) and a turn rate >= 0 rad/s"
            )
        if not (self.lr > 0 and 0 <= self.momentum < 1 and self.weight_decay >= 0):
            raise TrainingError(
                f"lr={self.lr}, momentum={self.momentum}, weight_decay={self.weight_decay}: expected lr > 0, 0 <= momentum < 1, decay >= 0"
            )

    @classmethod
    def from_dict(cls, values: Mapping[str, Any] | None) -> DetectionConfig:
        """From a job's ``config`` parameter (or a model file); unknown keys are an error naming them."""
        config: DetectionConfig = _config_from(cls, values, "detection config")
        return config

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["anchor_scales"], d["anchor_aspects"] = list(self.anchor_scales), list(self.anchor_aspects)
        return d

    @property
    def max_shift(self) -> float:
        """The largest horizontal shift of the box centre, as a fraction of the image width."""
        return (1.0 - self.box_width) / 2.0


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
    bw = aw * np.exp(np.minimum(deltas[..., 2] / ww, _MAX_LOG_SCALE))
    bh = ah * np.exp(np.minimum(deltas[..., 3] / wh, _MAX_LOG_SCALE))
    return np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], axis=-1).astype(np.float32)


def focal_loss(logits: torch.Tensor, targets: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0) -> torch.Tensor:
    """Element-wise sigmoid focal loss (Lin et al. 2017): ``−α_t (1 − p_t)^γ log p_t`` for targets in {0, 1};
    an easy example (p_t near 1) contributes almost nothing, so the many background anchors do not
    drown the few positives."""
    p = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    p_t = p * targets + (1 - p) * (1 - targets)
    alpha_t = alpha * targets + (1 - alpha) * (1 - targets)
    return alpha_t * (1 - p_t) ** gamma * ce


# ---- the network ----------------------------------------------------------------------------------


def _conv3(c_in: int, c_out: int) -> nn.Conv2d:
    return nn.Conv2d(c_in, c_out, 3, padding=1)


class Subnet(nn.Module):
    """RetinaNet's classification or box subnet: ``layers`` 3×3 convs + ReLU, then a 3×3 conv to ``out``
    channels; ``extra`` channels (each position's coordinates and the view's gist) are appended to the
    input of every conv."""

    def __init__(self, channels: int, extra: int, out: int, layers: int) -> None:
        super().__init__()
        self.hidden = nn.ModuleList(_conv3(channels + extra, channels) for _ in range(layers))
        self.last = _conv3(channels + extra, out)

    def forward(self, x: torch.Tensor, extra: torch.Tensor | None) -> torch.Tensor:
        for conv in self.hidden:
            x = F.relu(conv(x if extra is None else torch.cat([x, extra], dim=1)))
        return self.last(x if extra is None else torch.cat([x, extra], dim=1))


class Detector(nn.Module):
    """c3–c5 encoder maps → per-anchor foreground logits (N, K) and box deltas (N, K, 4), K anchors of
    :func:`make_anchors` for ``input_size`` (H, W) pixels. :meth:`detect` decodes the best anchor."""

    anchors: torch.Tensor  # (K, 4) pixels, a buffer rebuilt from the config (not saved)
    context_mean: torch.Tensor  # (320,) mean of c5's image-wide mean over the training frames
    context_projection: torch.Tensor  # (320, k): its first k principal axes, each divided by its std (whitening)

    def __init__(self, config: DetectionConfig, input_size: tuple[int, int]) -> None:
        super().__init__()
        self.config = config
        self.runtime: OnnxDetector | None = None  # onnxruntime graph (onnx_detector): set by the job or on loading
        self.input_size = (int(input_size[0]), int(input_size[1]))
        self.map_shapes = {name: feature_shapes(self.input_size)[name] for name in LEVELS}
        c = config.channels
        a = len(config.anchor_scales) * len(config.anchor_aspects)
        self.anchors_per_position = a
        self.lateral = nn.ModuleList(nn.Conv2d(MAP_CHANNELS[name], c, 1) for name in LEVELS)
        k = config.context_components
        self.output = nn.ModuleList(_conv3(c, c) for _ in LEVELS)

        extra = (2 if config.coord_channels else 0) + k
        self.cls_subnet = Subnet(c, extra, a, config.subnet_layers)
        self.box_subnet = Subnet(c, extra, 4 * a, config.subnet_layers)
        for m in self.modules():
            if isinstance(m, nn.Conv2d) and m.bias is not None:
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
                nn.init.zeros_(m.bias)
        for last in (self.cls_subnet.last, self.box_subnet.last):
            nn.init.normal_(last.weight, std=0.01)
        assert self.cls_subnet.last.bias is not None
        nn.init.constant_(self.cls_subnet.last.bias, -math.log((1 - config.prior) / config.prior))
        # Per-channel standardisation of the frozen maps (set by train_detection from the training set).
        for name in LEVELS:
            self.register_buffer(f"{name}_mean", torch.zeros(1, MAP_CHANNELS[name], 1, 1))
            self.register_buffer(f"{name}_std", torch.ones(1, MAP_CHANNELS[name], 1, 1))
        self.register_buffer("context_mean", torch.zeros(MAP_CHANNELS["c5"]))
        self.register_buffer("context_projection", torch.zeros(MAP_CHANNELS["c5"], k))
        self.register_buffer("anchors", torch.from_numpy(make_anchors(self.input_size, config)), persistent=False)
        # Coordinates of each position relative to the image centre, in the units of the box deltas (a tenth
        # of the label box's width and height, BOX_WEIGHTS): the subnets then need weights near 1, not 10,
        # to turn "where am I" into "how far is the box centre from my anchor", which SGD learns quickly.
        h, w = self.input_size
        unit_x, unit_y = config.box_width * w / BOX_WEIGHTS[0], config.box_height * h / BOX_WEIGHTS[1]
        for name in LEVELS:
            _, rows, cols = self.map_shapes[name]
            stride = MAP_STRIDES[name]
            ys, xs = torch.meshgrid((torch.arange(rows) + 0.5) * stride - h / 2, (torch.arange(cols) + 0.5) * stride - w / 2, indexing="ij")
            self.register_buffer(f"{name}_coords", torch.stack([xs / unit_x, ys / unit_y])[None].float(), persistent=False)

    @property
    def num_anchors(self) -> int:
        return int(self.anchors.shape[0])

    def set_normalisation(self, maps: Mapping[str, np.ndarray], sample: int = 1000, seed: int = 0) -> None:
        """Fix the input statistics from training maps (``c3``, ``c4``, ``c5``: (N, C, h, w), a random
        ``sample`` of frames): each map's per-channel mean and std, and the whitening of c5's image-wide
        mean onto its first ``context_components`` principal axes."""
        rng = np.random.default_rng(seed)
        n = len(maps["c5"])
        idx = np.sort(rng.choice(n, size=min(sample, n), replace=False))
        for name in LEVELS:
            x = maps[name][idx].astype(np.float32)
            getattr(self, f"{name}_mean").copy_(torch.from_numpy(x.mean(axis=(0, 2, 3))).view(1, -1, 1, 1))
            getattr(self, f"{name}_std").copy_(torch.from_numpy(np.maximum(x.std(axis=(0, 2, 3)), 1e-3)).view(1, -1, 1, 1))
        k = self.config.context_components
        if k:
            pooled = maps["c5"][idx].astype(np.float64).mean(axis=(2, 3))
            if len(pooled) <= k:
                raise TrainingError(f"detection training: {len(pooled)} frames cannot fix {k} context components; record more or lower it")
            mean = pooled.mean(axis=0)
            eigval, eigvec = np.linalg.eigh(np.cov((pooled - mean).T))
            top = np.argsort(eigval)[::-1][:k]
            projection = eigvec[:, top] / np.sqrt(np.maximum(eigval[top], 1e-6))
            self.context_mean.copy_(torch.from_numpy(mean.astype(np.float32)))
            self.context_projection.copy_(torch.from_numpy(projection.astype(np.float32)))

    def forward(self, c3: torch.Tensor, c4: torch.Tensor, c5: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        maps = [(x - getattr(self, f"{n}_mean")) / getattr(self, f"{n}_std") for n, x in zip(LEVELS, (c3, c4, c5), strict=True)]
        lat3, lat4, lat5 = (conv(x) for conv, x in zip(self.lateral, maps, strict=True))
        p5 = lat5
        p4 = lat4 + F.interpolate(p5, size=lat4.shape[-2:], mode="nearest")
        p3 = lat3 + F.interpolate(p4, size=lat3.shape[-2:], mode="nearest")
        logits, deltas = [], []
        n = c3.shape[0]
        # The view's gist (whitened principal components of c5's image-wide mean), given to every position:
        # the direction of movement is a property of the whole view, not of a place in it.
        gist = (c5.mean(dim=(2, 3)) - self.context_mean) @ self.context_projection
        for name, conv, p in zip(LEVELS, self.output, (p3, p4, p5), strict=True):
            p = conv(p)
            extra = []
            if self.config.coord_channels:
                extra.append(getattr(self, f"{name}_coords").expand(n, -1, -1, -1))
            if self.config.context_components:
                extra.append(gist[:, :, None, None].expand(-1, -1, *p.shape[-2:]))
            appended = torch.cat(extra, dim=1) if extra else None
            # (N, A, H, W) -> (N, H, W, A): the order of make_anchors.
            logits.append(self.cls_subnet(p, appended).permute(0, 2, 3, 1).reshape(n, -1))
            deltas.append(self.box_subnet(p, appended).permute(0, 2, 3, 1).reshape(n, -1, 4))
        return torch.cat(logits, dim=1), torch.cat(deltas, dim=1)

    def check_maps(self, encoded: EncoderOutput) -> None:
        """Raise ModelError unless ``encoded`` holds maps of this detector's input size."""
        for name in LEVELS:
            got = tuple(getattr(encoded, name).shape[1:])
            if got != self.map_shapes[name]:
                raise ModelError(
                    f"{name} maps of shape {got}: this detector was built for {self.map_shapes[name]} "
                    f"(input {self.input_size[0]}x{self.input_size[1]}); encode at that size or retrain"
                )

    def detect(self, c3: np.ndarray, c4: np.ndarray, c5: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The best box (N, 4) in pixels and its confidence (N,) in [0, 1] for N frames' maps (on
        :attr:`runtime` when a loaded detector has one, else in torch)."""
        if self.runtime is not None:
            logits, deltas = self.runtime.run(c3, c4, c5)
        else:
            logits, deltas = self._forward_numpy(c3, c4, c5)
        top = logits.argmax(axis=1)
        picked = np.arange(len(top))
        boxes = decode_boxes(deltas[picked, top], self.anchors.numpy()[top])
        return boxes, (1.0 / (1.0 + np.exp(-logits[picked, top]))).astype(np.float32)

    @torch.no_grad()
    def _forward_numpy(self, c3: np.ndarray, c4: np.ndarray, c5: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.eval()
        logits, deltas = self.forward(*(torch.from_numpy(np.asarray(x, np.float32)) for x in (c3, c4, c5)))
        return logits.numpy(), deltas.numpy()


# ---- training -------------------------------------------------------------------------------------


@dataclass
class DetectionHistory(History):
    """Per-epoch mean losses: ``loss`` (total), ``cls_loss`` (focal), ``box_loss`` (smooth-L1)."""

    cls_loss: list[float] = field(default_factory=list)
    box_loss: list[float] = field(default_factory=list)


def detection_loss(
    detector: Detector, logits: torch.Tensor, deltas: torch.Tensor, boxes: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(total, focal, box) losses of a batch against one label box (N, 4) per frame, each divided by the
    number of positive anchors (at least 1)."""
    cfg = detector.config
    anchors = detector.anchors
    iou = box_iou(boxes, anchors)  # (N, K)
    positive = iou >= cfg.positive_iou
    positive[torch.arange(len(boxes)), iou.argmax(dim=1)] = True  # every label has at least one anchor
    valid = positive | (iou < cfg.negative_iou)
    targets = positive.to(logits.dtype)
    n_pos = positive.sum().clamp(min=1).to(logits.dtype)
    cls = (focal_loss(logits, targets, cfg.focal_alpha, cfg.focal_gamma) * valid).sum() / n_pos
    img, k = positive.nonzero(as_tuple=True)
    target_deltas = encode_boxes(boxes[img], anchors[k])
    box = F.smooth_l1_loss(deltas[img, k], target_deltas, beta=cfg.box_beta, reduction="sum") / n_pos
    return cls + box, cls, box


@dataclass(frozen=True)
class MapData:
    """Training or evaluation samples: c3–c5 maps (N, C, h, w) as stored (float16) and the turn rate (N,)
    in rad/s each sample is labelled with."""

    c3: np.ndarray
    c4: np.ndarray
    c5: np.ndarray
    w: np.ndarray

    def __len__(self) -> int:
        return len(self.w)

    def check(self, input_size: tuple[int, int], what: str) -> None:
        n = len(self.w)
        if n == 0:
            raise TrainingError(f"{what}: no frames; record a pass of the trajectory first")
        shapes = feature_shapes(input_size)
        for name in LEVELS:
            x = getattr(self, name)
            if x.shape != (n, *shapes[name]):
                raise TrainingError(f"{what}: {name} maps have shape {x.shape}, expected {(n, *shapes[name])} for input {input_size}")
        if not np.isfinite(self.w).all():
            raise TrainingError(f"{what}: turn-rate labels contain NaN or infinity")


def train_detection(
    data: MapData, config: DetectionConfig, input_size: tuple[int, int], progress: ProgressCallback | None = None
) -> tuple[Detector, DetectionHistory]:
    """Train the detector's FPN and subnets on cached maps and turn-rate labels (SGD with momentum).

    ``progress`` is called after every batch (a job's callback raises to cancel)."""
    data.check(input_size, "detection training")
    for name in LEVELS:
        # Checked on a sample: a full pass over 6000 frames' maps costs a second.
        if not np.isfinite(getattr(data, name)[:: max(1, len(data) // 200)].astype(np.float32)).all():
            raise TrainingError(f"detection training: {name} maps contain NaN or infinity; delete the map cache and retrain")
    torch.set_flush_denormal(True)  # dead ReLUs make denormals, which are slow on a CPU: flush them to zero
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    detector = Detector(config, input_size)
    detector.set_normalisation({name: getattr(data, name) for name in LEVELS}, seed=config.seed)
    opt = torch.optim.SGD(detector.parameters(), lr=config.lr, momentum=config.momentum, weight_decay=config.weight_decay)
    per_epoch = min(len(data), config.samples_per_epoch)
    steps_per_epoch = math.ceil(per_epoch / config.batch)
    total_steps = steps_per_epoch * config.epochs
    warmup = min(config.warmup_steps, total_steps // 2)

    def lr_factor(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        return 0.5 * (1 + math.cos(math.pi * (step - warmup) / max(1, total_steps - warmup)))

    sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_factor)
    boxes_all = torch.from_numpy(label_boxes(data.w, input_size, config))
    history, started, step = DetectionHistory(), time.perf_counter(), 0
    detector.train()
    weights = np.where(np.abs(data.w) > config.turn_above, config.turn_weight, 1.0)
    for epoch in range(config.epochs):
        order = rng.choice(len(data), size=per_epoch, replace=False, p=weights / weights.sum())
        sums = np.zeros(3)
        seen = 0
        for i in range(0, per_epoch, config.batch):
            idx = np.sort(order[i : i + config.batch])  # sorted: faster gathers from the big arrays
            maps = [torch.from_numpy(getattr(data, name)[idx].astype(np.float32)) for name in LEVELS]
            logits, deltas = detector(*maps)
            loss, cls, box = detection_loss(detector, logits, deltas, boxes_all[torch.from_numpy(idx)])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            step += 1
            sums += np.array([float(loss.detach()), float(cls.detach()), float(box.detach())]) * len(idx)
            seen += len(idx)
            if not math.isfinite(float(loss.detach())):
                raise TrainingError(f"detection training diverged at epoch {epoch + 1} (loss {float(loss)}); lower lr (now {config.lr})")
            if progress:
                progress(Progress(step / total_steps, epoch + 1, sums[0] / seen))
        history.loss.append(float(sums[0] / seen))
        history.cls_loss.append(float(sums[1] / seen))
        history.box_loss.append(float(sums[2] / seen))
    history.seconds = time.perf_counter() - started
    detector.eval()
    return detector, history


def predict(detector: Detector, data: MapData, batch: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Best boxes (N, 4) and confidences (N,) for every sample of ``data``."""
    boxes, conf = [], []
    for i in range(0, len(data), batch):
        b, c = detector.detect(data.c3[i : i + batch], data.c4[i : i + batch], data.c5[i : i + batch])
        boxes.append(b)
        conf.append(c)
    return np.concatenate(boxes), np.concatenate(conf)


def detection_metrics(detector: Detector, data: MapData, min_confidence: float) -> dict[str, float]:
    """Offline metrics on (held-out) frames: box IoU with the label box (mean, fraction ≥ 0.5 and ≥ 0.75),
    box-centre error in pixels, the turn-rate error implied by the box centre (rad/s; with the error of
    always driving straight for scale), and the confidence distribution (fraction below
    ``min_confidence``: frames on which the robot would have stopped as unsure)."""
    data.check(detector.input_size, "detection metrics")
    cfg = detector.config
    width = detector.input_size[1]
    pred, conf = predict(detector, data)
    truth = label_boxes(data.w, detector.input_size, cfg)
    iou = box_iou(torch.from_numpy(pred), torch.from_numpy(truth)).diagonal().numpy()
    cx_pred, cx_true = (pred[:, 0] + pred[:, 2]) / 2, (truth[:, 0] + truth[:, 2]) / 2
    w_pred = turn_rate_of_box(cx_pred, width, cfg)
    w_true = data.w  # as recorded: a turn sharper than full_shift_w counts as the error it makes
    q = np.percentile(conf, [1, 5, 50, 95])
    return {
        "frames": float(len(data)),
        "iou_mean": float(iou.mean()),
        "iou_at_least_0_5": float((iou >= 0.5).mean()),
        "iou_at_least_0_75": float((iou >= 0.75).mean()),
        "centre_mae_px": float(np.abs(cx_pred - cx_true).mean()),
        "w_mae_rad_s": float(np.abs(w_pred - w_true).mean()),
        "w_rmse_rad_s": float(math.sqrt(((w_pred - w_true) ** 2).mean())),
        "w_mae_straight_rad_s": float(np.abs(w_true).mean()),
        "confidence_mean": float(conf.mean()),
        "confidence_min": float(conf.min()),
        "confidence_p1": float(q[0]),
        "confidence_p5": float(q[1]),
        "confidence_median": float(q[2]),
        "confidence_p95": float(q[3]),
        "unsure_fraction": float((conf < min_confidence).mean()),
    }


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
        rng = np.random.default_rng(10_000 + p.id)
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
    todo = stale_views(store, passes, lambda p: _views_path(store, encoder.id, p.id), f"views seed {seed}")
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


# ---- the controller -------------------------------------------------------------------------------


@dataclass(frozen=True)
class ControlConfig:
    """PID and speed settings of :class:`DetectionController` (rad/s, m/s, seconds).

    ``kp`` None: the inverse of the labelling (see the module docstring), ``full_shift_w / max_shift``."""

    speed: float = 0.6  # m/s when driving straight; the job sets the demonstrations' median
    min_speed_factor: float = 0.5  # of ``speed``, reached at |ω| = max_w
    max_w: float = CommandScale().max_w  # rad/s: the robot's turn-command range
    kp: float | None = None
    ki: float = 0.0
    kd: float = 0.0
    dt: float = 0.1  # s between control steps (the simulator's 10 Hz)
    integral_limit: float = 0.2  # |∫e dt| bound in image-widths × seconds (anti-windup)
    min_confidence: float = 0.3

    def __post_init__(self) -> None:
        if not (0 <= self.speed <= CommandScale().max_v and 0 < self.min_speed_factor <= 1):
            raise ModelError(
                f"speed={self.speed}, min_speed_factor={self.min_speed_factor}: expected 0 <= speed <= {CommandScale().max_v} m/s "
                "and a factor in (0, 1]"
            )
        if not (self.max_w > 0 and self.dt > 0 and self.integral_limit >= 0):
            raise ModelError(f"max_w={self.max_w}, dt={self.dt}, integral_limit={self.integral_limit}: expected positive values")
        if (self.kp is not None and self.kp < 0) or self.ki < 0 or self.kd < 0:
            raise ModelError(f"kp={self.kp}, ki={self.ki}, kd={self.kd}: PID gains must not be negative (the sign is built in)")
        if not 0 <= self.min_confidence < 1:
            raise ModelError(f"min_confidence={self.min_confidence}: expected a probability in [0, 1)")

    @classmethod
    def from_dict(cls, values: Mapping[str, Any] | None) -> ControlConfig:
        try:
            config: ControlConfig = _config_from(cls, values, "detection control settings")
        except TrainingError as e:
            raise ModelError(str(e)) from e
        return config

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Detection:
    """What the detection controller saw on its last frame, for the UI to draw and the navigator to log.

    ``box`` is ``x0, y0, x1, y1`` in pixels of the encoder input (H, W) = ``input_size``; ``error`` is
    ``(x_box − x_centre) / W``; ``command`` is what :meth:`DetectionController.act` returned."""

    box: tuple[float, float, float, float]
    confidence: float
    error: float
    unsure: bool
    reason: str
    command: Command
    input_size: tuple[int, int]

    def to_dict(self) -> dict[str, Any]:
        """Plain data (for events and the UI)."""
        return {
            "box": list(self.box),
            "confidence": self.confidence,
            "error": self.error,
            "unsure": self.unsure,
            "reason": self.reason,
            "v": self.command.v,
            "w": self.command.w,
            "input_size": list(self.input_size),
        }


class DetectionController:
    """The detection controller: one frame's maps → best box → PID on its horizontal offset → (v, ω);
    stops and says why when the box's confidence is below ``control.min_confidence``."""

    def __init__(self, detector: Detector, control: ControlConfig) -> None:
        self.detector = detector
        self.control = control
        cfg = detector.config
        self.kp = control.kp if control.kp is not None else cfg.full_shift_w / cfg.max_shift
        self.last: Detection | None = None
        self._integral = 0.0
        self._previous: float | None = None

    @property
    def unsure(self) -> bool:
        """The last frame's detection was below the confidence threshold (the robot stopped)."""
        return self.last is not None and self.last.unsure

    @property
    def reason(self) -> str:
        return self.last.reason if self.last is not None else ""

    def reset(self) -> None:
        """Forget the PID state (integral and previous error), e.g. after a take-over."""
        self._integral, self._previous = 0.0, None

    def act(self, encoded: EncoderOutput) -> Command:
        """The command for one encoder pass over one frame (its c3–c5 maps); :attr:`last` says why.

        Raises:
            ModelError: not one frame, or maps of another input size than the detector's.
        """
        if encoded.c3.shape[0] != 1:
            raise ModelError(f"DetectionController.act: got {encoded.c3.shape[0]} frames; expected one encoder pass over one frame")
        self.detector.check_maps(encoded)
        boxes, conf = self.detector.detect(encoded.c3, encoded.c4, encoded.c5)
        x0, y0, x1, y1 = (float(v) for v in boxes[0])
        box = (x0, y0, x1, y1)
        confidence = float(conf[0])
        width = self.detector.input_size[1]
        error = ((box[0] + box[2]) / 2 - width / 2) / width
        c = self.control
        if confidence < c.min_confidence:
            self.reset()
            reason = (
                f"unsure: direction confidence {confidence:.2f} < threshold {c.min_confidence:.2f} "
                "(the view is unlike this trajectory's demonstrations); stopped"
            )
            self.last = Detection(box, confidence, error, True, reason, STOP, self.detector.input_size)
            return STOP
        self._integral = max(-c.integral_limit, min(c.integral_limit, self._integral + error * c.dt))
        derivative = 0.0 if self._previous is None else (error - self._previous) / c.dt
        self._previous = error
        w = -(self.kp * error + c.ki * self._integral + c.kd * derivative)
        w = max(-c.max_w, min(c.max_w, w))
        v = c.speed * max(c.min_speed_factor, 1.0 - (1.0 - c.min_speed_factor) * abs(w) / c.max_w)
        command = Command(v, w)
        self.last = Detection(box, confidence, error, False, "", command, self.detector.input_size)
        return command


# ---- publishing and loading -----------------------------------------------------------------------


def model_payload(detector: Detector) -> dict[str, Any]:
    """What the model file holds besides its kind and metadata: the weights, and the int8 runtime
    graph when the training job built one (``onnx_detector``)."""
    payload: dict[str, Any] = {
        "format": FORMAT_VERSION,
        "state_dict": detector.state_dict(),
        "config": detector.config.to_dict(),
        "input_size": list(detector.input_size),
    }
    runtime = detector.runtime
    if runtime is not None and runtime.precision == "int8":
        payload["runtime_graph"] = graph_tensor(runtime.graph)
        payload["runtime_precision"] = "int8"
    if runtime is not None and runtime.agreement is not None:
        # The int8 check and its frames (float16: inputs of a comparison), so that another CPU can repeat it.
        payload["runtime_check"] = asdict(runtime.agreement)
        feeds = runtime.check_feeds
        payload["runtime_check_maps"] = {n: torch.from_numpy(np.concatenate([f[n] for f in feeds]).astype(np.float16)) for n in NAMES}
    return payload


def _read_model_file(store: ProjectStore, record: ModelRecord) -> dict[str, Any]:
    path = store.root / record.path
    fix = f"retrain it: tng-studio train --project {store.name} --kind {KIND}"
    if not path.is_file():
        raise ModelError(f"{path}: detection model file missing; {fix}")
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    if record.meta.get("sha256") and digest != record.meta["sha256"]:
        raise ModelError(f"{path}: detection model file is corrupt (checksum mismatch); {fix}")
    try:
        data: dict[str, Any] = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ModelError(f"{path}: corrupt or not a TNG Studio model ({type(e).__name__}); {fix}") from e
    if data.get("kind") != KIND or data.get("format") != FORMAT_VERSION:
        raise ModelError(
            f"{path}: holds kind {data.get('kind')!r} format {data.get('format')!r}, expected {KIND!r} format {FORMAT_VERSION}; {fix}"
        )
    return data


def load_detection(
    store: ProjectStore,
    record: ModelRecord,
    encoder_id: str,
    input_size: tuple[int, int],
    control: Mapping[str, Any] | None = None,
    runtime: bool = True,
) -> DetectionController:
    """A ready :class:`DetectionController` from a published detection model, after checking that it was
    trained in this project, on this encoder and input size, for a trajectory the project still has
    (``models.check_compatible``). ``control`` overrides settings of the published :class:`ControlConfig`.
    The detector runs on onnxruntime (:func:`~tng_studio.learning.onnx_detector.compile_detector`: the
    int8 graph the model file carries, else the float32 inference graph) unless ``runtime`` is False.

    Raises:
        ModelError: the record is not a detection model, does not match, or its file is missing or corrupt.
    """
    if record.kind != KIND:
        raise ModelError(f"model {record.id} is a {record.kind} model, not a {KIND} model; pick one from `tng-studio models`")
    check_compatible(store, record, encoder_id, input_size)
    data = _read_model_file(store, record)
    try:
        config = DetectionConfig.from_dict(data["config"])
    except TrainingError as e:
        raise ModelError(f"model {record.id}: {e}; retrain it") from e
    h, w = (int(v) for v in data["input_size"])
    detector = Detector(config, (h, w))
    try:
        detector.load_state_dict(data["state_dict"])
    except RuntimeError as e:
        raise ModelError(f"model {record.id}: weights do not fit this code's detector ({e}); retrain it") from e
    detector.eval()
    if runtime:
        graph = data.get("runtime_graph")
        precision = data.get("runtime_precision", "int8")
        if graph is not None and (not isinstance(graph, torch.Tensor) or precision != "int8"):
            raise ModelError(f"model {record.id}: malformed runtime graph in the model file; retrain it")
        check = None
        if isinstance(data.get("runtime_check"), dict) and isinstance(data.get("runtime_check_maps"), dict):
            maps = data["runtime_check_maps"]
            frames = len(maps["c3"])
            feeds = [{n: maps[n][i : i + 1].float().numpy() for n in NAMES} for i in range(frames)]
            check = (Agreement(**data["runtime_check"]), feeds)
        published = tensor_graph(graph) if graph is not None else None
        detector.runtime = compile_detector(detector, f"detector {record.id}", published, check=check)
    return DetectionController(detector, ControlConfig.from_dict({**record.meta.get("control", {}), **(control or {})}))
