"""Training the detector on cached maps, its loss, predictions and metrics."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from tng_studio.learning.detection.boxes import box_iou, encode_boxes, label_boxes, turn_rate_of_box
from tng_studio.learning.detection.config import LEVELS, DetectionConfig
from tng_studio.learning.detection.model import Detector
from tng_studio.learning.encoder import feature_shapes
from tng_studio.learning.heads import History, Progress, ProgressCallback, TrainingError

# ---- training -------------------------------------------------------------------------------------


def focal_loss(logits: torch.Tensor, targets: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0) -> torch.Tensor:
    """Element-wise sigmoid focal loss (Lin et al. 2017): ``−α_t (1 − p_t)^γ log p_t`` for targets in {0, 1};
    an easy example (p_t near 1) contributes almost nothing, so the many background anchors do not
    drown the few positives."""
    p = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    p_t = p * targets + (1 - p) * (1 - targets)
    alpha_t = alpha * targets + (1 - alpha) * (1 - targets)
    return alpha_t * (1 - p_t) ** gamma * ce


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
