"""The detection head's settings (:class:`DetectionConfig`) and its fixed constants."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

from tng_studio.learning.encoder import MAP_CHANNELS
from tng_studio.learning.heads import TrainingError

KIND = "detection"
FORMAT_VERSION = 1  # of the published model file
MAPS_VERSION = 2  # of the map cache files: bump when what is cached changes
LEVELS = ("c3", "c4", "c5")
BOX_WEIGHTS = (10.0, 10.0, 5.0, 5.0)  # delta scaling (x, y, log w, log h), as in Faster R-CNN / RetinaNet
MAX_LOG_SCALE = math.log(1000.0 / 16)  # clamp of decoded log size deltas (torchvision's)


# ---- configuration --------------------------------------------------------------------------------


def config_from(cls: Any, values: Mapping[str, Any] | None, what: str) -> Any:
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
        config: DetectionConfig = config_from(cls, values, "detection config")
        return config

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["anchor_scales"], d["anchor_aspects"] = list(self.anchor_scales), list(self.anchor_aspects)
        return d

    @property
    def max_shift(self) -> float:
        """The largest horizontal shift of the box centre, as a fraction of the image width."""
        return (1.0 - self.box_width) / 2.0
