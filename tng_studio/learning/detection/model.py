"""The network: a small RetinaNet-style head over the encoder's c3–c5 maps (:class:`Detector`)."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from tng_studio.learning.detection.boxes import decode_boxes, make_anchors
from tng_studio.learning.detection.config import BOX_WEIGHTS, LEVELS, DetectionConfig
from tng_studio.learning.encoder import MAP_CHANNELS, MAP_STRIDES, EncoderOutput, feature_shapes
from tng_studio.learning.heads import TrainingError
from tng_studio.learning.models import ModelError
from tng_studio.learning.onnx_detector import OnnxDetector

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
