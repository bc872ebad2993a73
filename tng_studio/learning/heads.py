"""Heads on the frozen encoder's pooled features: the regression controller ``f_i`` and the
trajectory classifier ``g`` (the paper's §2.1 and §3.2).

- Regression controller: MLP [2048, 1024, 256, 32, 2] with ReLU, ridge loss (squared error +
  λ‖θ‖²), Adam; its output is clipped to [-1.5, 1.5] (the paper's control-pad range) and mapped to
  the robot's (v, ω) by :class:`CommandScale`.
- Trajectory classifier: MLP [512, 256, 32, C] with ReLU and softmax, cross-entropy.

Each family is a config dataclass, an ``nn.Module`` whose ``forward`` has one purpose, and a
``train_*`` function taking data and a progress callback (which may ask to stop).

**Training precision** (``precision`` in both configs): ``"auto"`` trains with bfloat16 autocast
on CPUs with native bfloat16 (AVX512-BF16 / AMX) and float32 elsewhere, since there it trains
faster with the same losses; weights, the optimiser and inference stay float32. The precision used
is recorded with each model (``History.precision``).

**Input dropout of the classifier** (``input_dropout``, default 0.2): each training batch zeroes a
random fifth of the 1280 features (one mask per batch, rescaled), so no single feature can carry a
trajectory; without it, held-out accuracy depends on the training seed (figures in
docs/results/design-choices.md).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Protocol

import numpy as np
import torch
from torch import nn

from tng_studio.errors import TngError

FEATURE_DIM = 1280  # EfficientNet-Lite0 pooled features
PAD_RANGE = 1.5  # the paper's control range for the regression output


class TrainingError(TngError):
    """Training data or settings are unusable; the message says which and why."""


class Cancelled(TngError):
    """Training stopped because its job was cancelled."""


@dataclass(frozen=True)
class CommandScale:
    """Maps (v, ω) in m/s and rad/s to the controller's [-1.5, 1.5] output range and back."""

    max_v: float = 1.0
    max_w: float = 1.5

    def to_output(self, v: np.ndarray, w: np.ndarray) -> np.ndarray:
        return np.stack([v / self.max_v, w / self.max_w], axis=-1).astype(np.float32) * PAD_RANGE

    def to_command(self, y: np.ndarray) -> tuple[float, float]:
        y = np.clip(y, -PAD_RANGE, PAD_RANGE) / PAD_RANGE
        return float(y[0] * self.max_v), float(y[1] * self.max_w)


@dataclass(frozen=True)
class Progress:
    fraction: float
    epoch: int
    loss: float
    message: str = ""


ProgressCallback = Callable[[Progress], None]


class HeadRuntime(Protocol):
    """What runs a trained head's MLP outside torch (:class:`~tng_studio.learning.onnx_heads.OnnxHead`):
    ``precision`` is what runs; ``int8_refusal`` says why float32 runs where int8 was asked for."""

    @property
    def precision(self) -> str: ...

    @property
    def int8_refusal(self) -> str | None: ...

    def run(self, features: np.ndarray) -> np.ndarray: ...


def _mlp(sizes: Sequence[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


Precision = str  # "auto", "fp32" or "bf16"
PRECISIONS = ("auto", "fp32", "bf16")


def native_bf16() -> bool:
    """Does this CPU do bfloat16 matrix products natively (AVX512-BF16 or AMX)?"""
    cpu = torch.cpu
    return bool(getattr(cpu, "_is_avx512_bf16_supported", lambda: False)() or getattr(cpu, "_is_amx_tile_supported", lambda: False)())


def resolve_precision(precision: Precision) -> str:
    if precision not in PRECISIONS:
        raise TrainingError(f"precision={precision!r}: expected one of {', '.join(PRECISIONS)}")
    if precision == "auto":
        return "bf16" if native_bf16() else "fp32"
    return precision


# ---- regression controller ------------------------------------------------------------------


@dataclass(frozen=True)
class RegressionConfig:
    hidden: tuple[int, ...] = (2048, 1024, 256, 32)
    ridge: float = 1e-5  # λ of the ridge penalty, per parameter-square summed
    lr: float = 1e-3
    epochs: int = 12
    batch: int = 512
    samples_per_epoch: int = 3000  # drawn each epoch: a random subset (10 Hz frames are highly redundant), or the data again when fewer
    seed: int = 0
    turn_weight: float = 4.0  # frames turning harder than turn_above are drawn this many times as often...
    turn_above: float = 0.3  # ...(|output ω| in the [-1.5, 1.5] range): turns are rare, and missing one leaves the route
    precision: Precision = "auto"  # training arithmetic (module notes)

    def __post_init__(self) -> None:
        resolve_precision(self.precision)
        if self.turn_weight < 1.0:
            raise TrainingError(f"turn_weight={self.turn_weight}: expected at least 1 (1 draws every frame equally)")
        if self.epochs < 1 or self.batch < 1 or self.samples_per_epoch < 1:
            raise TrainingError(
                f"epochs={self.epochs}, batch={self.batch}, samples_per_epoch={self.samples_per_epoch}: all must be at least 1"
            )
        if not (0 <= self.ridge < 1):
            raise TrainingError(f"ridge={self.ridge}: expected 0 <= ridge < 1")


class RegressionHead(nn.Module):
    """Pooled features (N, 1280) -> raw output (N, 2); :meth:`act` clips and maps to (v, ω)."""

    def __init__(self, config: RegressionConfig, in_dim: int = FEATURE_DIM) -> None:
        super().__init__()
        self.config = config
        self.net = _mlp([in_dim, *config.hidden, 2])
        self.runtime: HeadRuntime | None = None  # onnxruntime at control time (onnx_heads), else torch

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.net(features)

    @torch.no_grad()
    def predict(self, features: np.ndarray) -> np.ndarray:
        """Clipped outputs (N, 2) in [-1.5, 1.5]."""
        if self.runtime is not None:
            return np.clip(self.runtime.run(features), -PAD_RANGE, PAD_RANGE)
        out = self.forward(torch.from_numpy(np.asarray(features, np.float32)))
        return out.clamp(-PAD_RANGE, PAD_RANGE).numpy()


# ---- trajectory classifier ------------------------------------------------------------------


@dataclass(frozen=True)
class ClassifierConfig:
    hidden: tuple[int, ...] = (512, 256, 32)
    lr: float = 1e-3
    weight_decay: float = 1e-5
    epochs: int = 15
    batch: int = 512
    seed: int = 0
    precision: Precision = "auto"  # training arithmetic (module notes)
    input_dropout: float = 0.2  # share of input features zeroed per training batch (module notes)

    def __post_init__(self) -> None:
        resolve_precision(self.precision)
        if self.epochs < 1 or self.batch < 1:
            raise TrainingError(f"epochs={self.epochs}, batch={self.batch}: both must be at least 1")
        if not (0.0 <= self.input_dropout < 1.0):
            raise TrainingError(f"input_dropout={self.input_dropout}: expected 0 <= input_dropout < 1")


class ClassifierHead(nn.Module):
    """Pooled features (N, 1280) -> logits (N, C); :meth:`probabilities` applies the softmax."""

    def __init__(self, config: ClassifierConfig, classes: Sequence[str], in_dim: int = FEATURE_DIM) -> None:
        super().__init__()
        if len(classes) < 2:
            raise TrainingError(f"classifier: needs at least 2 trajectories, got {list(classes)}")
        self.config = config
        self.classes = tuple(classes)
        self.net = _mlp([in_dim, *config.hidden, len(classes)])
        self.runtime: HeadRuntime | None = None  # onnxruntime at control time (onnx_heads), else torch

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        p = self.config.input_dropout
        if self.training and p > 0:
            # One mask of features per batch, not per sample: the same regulariser for the head
            # (no feature can be relied on alone) at 1/batch of the random numbers.
            keep = (torch.rand(features.shape[-1]) >= p).to(features.dtype) / (1.0 - p)
            features = features * keep
        return self.net(features)

    @torch.no_grad()
    def probabilities(self, features: np.ndarray) -> np.ndarray:
        if self.runtime is not None:
            z = self.runtime.run(features)
            e = np.exp(z - z.max(axis=-1, keepdims=True))
            return np.asarray(e / e.sum(axis=-1, keepdims=True), np.float32)
        logits = self.forward(torch.from_numpy(np.asarray(features, np.float32)))
        return torch.softmax(logits, dim=-1).numpy()


# ---- training ------------------------------------------------------------------------------


@dataclass
class History:
    loss: list[float] = field(default_factory=list)
    seconds: float = 0.0
    precision: str = "fp32"  # the arithmetic training used ("fp32" or "bf16")


def _batches(n: int, batch: int, rng: np.random.Generator, limit: int | None = None, weights: np.ndarray | None = None) -> list[np.ndarray]:
    """One epoch's mini-batches: ``limit`` samples (all ``n`` without one). Fewer samples than
    ``limit`` are drawn again (with replacement), so that an epoch is as many optimiser steps
    whatever the data's size: a short pass would otherwise get one step an epoch and stay underfit."""
    size = limit or n
    if weights is None:
        order = np.concatenate([rng.permutation(n) for _ in range(-(-size // n))])[:size]
    else:
        order = rng.choice(n, size=size, replace=size > n, p=weights / weights.sum())
    return [order[i : i + batch] for i in range(0, len(order), batch)]


def _fit(
    model: nn.Module,
    opt: torch.optim.Optimizer,
    n: int,
    batch: int,
    epochs: int,
    limit: int | None,
    rng: np.random.Generator,
    batch_loss: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]],
    progress: ProgressCallback | None,
    weights: np.ndarray | None = None,
    precision: Precision = "auto",
) -> History:
    """The mini-batch loop shared by the heads. ``batch_loss(indices)`` returns the loss to
    minimise and the one to report; ``limit`` samples per epoch if given (see :func:`_batches`)."""
    history, started = History(precision=resolve_precision(precision)), time.perf_counter()
    bf16 = history.precision == "bf16"
    per_epoch = limit or n
    for epoch in range(epochs):
        total, seen = 0.0, 0
        for idx in _batches(n, batch, rng, limit, weights):
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                loss, report = batch_loss(torch.from_numpy(idx))
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(report.detach()) * len(idx)
            seen += len(idx)
            if progress:
                progress(Progress((epoch + seen / per_epoch) / epochs, epoch + 1, total / seen))
        history.loss.append(total / seen)
    history.seconds = time.perf_counter() - started
    model.eval()
    return history


def _check(features: np.ndarray, n: int, what: str) -> None:
    if features.ndim != 2 or features.shape[0] != n or n == 0:
        raise TrainingError(f"{what}: expected features (N, D) and N labels with N > 0, got {features.shape} and {n}")
    if not np.isfinite(features).all():
        raise TrainingError(f"{what}: features contain NaN or infinity; re-cache the features")


def train_regression(
    features: np.ndarray, targets: np.ndarray, config: RegressionConfig, progress: ProgressCallback | None = None
) -> tuple[RegressionHead, History]:
    """Fit the regression controller on (N, 1280) features and (N, 2) targets in [-1.5, 1.5]."""
    _check(features, len(targets), "regression training")
    torch.set_flush_denormal(True)  # dead ReLUs make denormals, which are slow on a CPU: flush them to zero
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    model = RegressionHead(config, features.shape[1])
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)
    x = torch.from_numpy(np.asarray(features, np.float32))
    y = torch.from_numpy(np.asarray(targets, np.float32))
    params = [p for name, p in model.named_parameters() if name.endswith("weight")]

    def batch_loss(i: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        err = ((model(x[i]).float() - y[i]) ** 2).sum(dim=1).mean()
        return err + config.ridge * sum((p**2).sum() for p in params), err

    turning = np.abs(np.asarray(targets)[:, 1]) > config.turn_above
    weights = np.where(turning, config.turn_weight, 1.0)
    history = _fit(
        model, opt, len(x), config.batch, config.epochs, config.samples_per_epoch, rng, batch_loss, progress, weights, config.precision
    )
    return model, history


def train_classifier(
    features: np.ndarray,
    labels: np.ndarray,
    classes: Sequence[str],
    config: ClassifierConfig,
    progress: ProgressCallback | None = None,
) -> tuple[ClassifierHead, History]:
    """Fit the trajectory classifier on (N, 1280) features and integer labels in [0, C)."""
    _check(features, len(labels), "classifier training")
    if labels.min() < 0 or labels.max() >= len(classes):
        raise TrainingError(f"classifier training: labels must be in [0, {len(classes)}), got {labels.min()}..{labels.max()}")
    torch.set_flush_denormal(True)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    model = ClassifierHead(config, classes, features.shape[1])
    opt = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    # Balance classes: a long route must not drown a short one.
    counts = np.bincount(labels, minlength=len(classes)).astype(np.float32)
    weights = torch.from_numpy(np.where(counts > 0, counts.sum() / (len(classes) * np.maximum(counts, 1)), 0.0).astype(np.float32))
    loss_fn = nn.CrossEntropyLoss(weight=weights)
    x = torch.from_numpy(np.asarray(features, np.float32))
    y = torch.from_numpy(np.asarray(labels, np.int64))

    def batch_loss(i: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loss = loss_fn(model(x[i]).float(), y[i])
        return loss, loss

    history = _fit(model, opt, len(x), config.batch, config.epochs, None, rng, batch_loss, progress, precision=config.precision)
    return model, history


def config_dict(config: RegressionConfig | ClassifierConfig) -> dict[str, object]:
    d = asdict(config)
    d["hidden"] = list(config.hidden)
    return d


def regression_metrics(model: RegressionHead, features: np.ndarray, targets: np.ndarray, scale: CommandScale) -> dict[str, float]:
    """Held-out controller error in the robot's units."""
    pred = model.predict(features)
    v_true, w_true = targets[:, 0] / PAD_RANGE * scale.max_v, targets[:, 1] / PAD_RANGE * scale.max_w
    v_pred, w_pred = pred[:, 0] / PAD_RANGE * scale.max_v, pred[:, 1] / PAD_RANGE * scale.max_w
    return {
        "mse_output": float(((pred - targets) ** 2).sum(axis=1).mean()),
        "v_mae_m_s": float(np.abs(v_pred - v_true).mean()),
        "w_mae_rad_s": float(np.abs(w_pred - w_true).mean()),
        "w_rmse_rad_s": float(math.sqrt(((w_pred - w_true) ** 2).mean())),
        "frames": float(len(targets)),
    }


def classifier_metrics(model: ClassifierHead, features: np.ndarray, labels: np.ndarray) -> dict[str, object]:
    probs = model.probabilities(features)
    pred = probs.argmax(axis=1)
    c = len(model.classes)
    confusion = np.zeros((c, c), dtype=int)
    np.add.at(confusion, (labels, pred), 1)
    return {
        "accuracy": float((pred == labels).mean()),
        "confusion": confusion.tolist(),
        "classes": list(model.classes),
        "frames": len(labels),
    }
