"""People in the camera image: a small head on the encoder's c4 and c5 maps that finds each person,
their box and how far away they stand (:class:`PeopleHead`), read once per step from the same
encoder pass the controllers use.

The head is a grid detector: each cell of the stride-16 map (8 × 10 for a 120 × 160 image) says
whether a person's box centre lies in it, where in the cell, the box's size and the person's
distance. A person is *in the way* when they stand within the robot's lane ahead: the bearing of
their box's centre, through the camera's focal length, and their distance give how far they stand
to the side (:meth:`Person.lateral_m`). Trained on simulator views with people placed at known
places (:mod:`tng_studio.learning.people_data`); used by the navigator to slow and wait.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from tng_studio.learning.encoder import MAP_CHANNELS, MAP_STRIDES, EncoderOutput
from tng_studio.learning.models import _load_file, check_compatible
from tng_studio.store import ModelRecord, ProjectStore

CELL_PX = MAP_STRIDES["c4"]  # one grid cell: the c4 map's stride
OUTPUTS = 6  # per cell: person logit, centre x and y in the cell (0..1), log box width and height (cells), log distance (m)


@dataclass(frozen=True)
class PeopleConfig:
    channels: int = 64
    # An epoch is every view and its mirror image; more epochs overfit the few people rendered
    # (docs/results/people.md).
    epochs: int = 20
    batch_size: int = 64
    lr: float = 2e-3
    weight_decay: float = 1e-4
    positive_weight: float = 4.0  # a cell holding a person is rare: its loss counts this much more
    threshold: float = 0.5  # a cell's probability above this is a person
    seed: int = 0


@dataclass(frozen=True)
class Person:
    """One person found in the image: box in image pixels, probability, metres from the camera."""

    box: tuple[float, float, float, float]  # x0, y0, x1, y1
    score: float
    distance_m: float
    bearing: float  # radians, + left of the camera's axis

    @property
    def lateral_m(self) -> float:
        """Metres to the left (+) of the camera's axis."""
        return self.distance_m * math.sin(self.bearing)

    @property
    def ahead_m(self) -> float:
        """Metres ahead of the camera, along its axis."""
        return self.distance_m * math.cos(self.bearing)

    def to_dict(self) -> dict[str, Any]:
        return {
            "box": [round(v, 1) for v in self.box],
            "score": round(self.score, 3),
            "distance_m": round(self.distance_m, 2),
            "lateral_m": round(self.lateral_m, 2),
        }


class PeopleHead(nn.Module):
    """c4 and c5 maps (c5 upsampled to c4's grid) → per-cell outputs (N, OUTPUTS, h4, w4)."""

    def __init__(self, config: PeopleConfig, input_size: tuple[int, int], hfov_deg: float) -> None:
        super().__init__()
        self.config, self.input_size, self.hfov_deg = config, (int(input_size[0]), int(input_size[1])), float(hfov_deg)
        c = config.channels
        self.body = nn.Sequential(
            nn.Conv2d(MAP_CHANNELS["c4"] + MAP_CHANNELS["c5"], c, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(c, c, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(c, OUTPUTS, 1),
        )

    def forward(self, c4: torch.Tensor, c5: torch.Tensor) -> torch.Tensor:
        up = F.interpolate(c5, size=c4.shape[-2:], mode="nearest")
        return self.body(torch.cat([c4, up], dim=1))

    @property
    def focal_px(self) -> float:
        return (self.input_size[1] / 2) / math.tan(math.radians(self.hfov_deg) / 2)

    def detect(self, encoded: EncoderOutput) -> list[list[Person]]:
        """The people in each image of an encoder pass."""
        with torch.no_grad():
            out = self(torch.from_numpy(np.asarray(encoded.c4)), torch.from_numpy(np.asarray(encoded.c5))).numpy()
        return [self.decode(o) for o in out]

    def decode(self, out: np.ndarray) -> list[Person]:
        """People from one image's per-cell outputs (OUTPUTS, h, w): cells above the threshold,
        the weaker of two overlapping boxes dropped."""
        prob = 1.0 / (1.0 + np.exp(-np.clip(out[0], -30.0, 30.0)))
        found = []
        for i, j in zip(*np.nonzero(prob > self.config.threshold), strict=True):
            cx = (j + float(np.clip(out[1, i, j], 0, 1))) * CELL_PX
            cy = (i + float(np.clip(out[2, i, j], 0, 1))) * CELL_PX
            w = CELL_PX * float(np.exp(np.clip(out[3, i, j], -3, 3)))
            h = CELL_PX * float(np.exp(np.clip(out[4, i, j], -3, 3)))
            distance = float(np.exp(np.clip(out[5, i, j], -3, 3)))
            bearing = math.atan2(self.input_size[1] / 2 - cx, self.focal_px)
            found.append(Person((cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2), float(prob[i, j]), distance, bearing))
        found.sort(key=lambda p: -p.score)
        kept: list[Person] = []
        for p in found:
            if all(_iou(p.box, q.box) < 0.3 for q in kept):
                kept.append(p)
        return kept


def _iou(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = w * h
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def config_dict(config: PeopleConfig) -> dict[str, Any]:
    return asdict(config)


def load_people(store: ProjectStore, record: ModelRecord, encoder_id: str, input_size: tuple[int, int]) -> PeopleHead:
    """A saved people head (eager torch: it is a few small convolutions on maps already computed)."""
    check_compatible(store, record, encoder_id, input_size)
    data = _load_file(store, record)
    size = (int(data["input_size"][0]), int(data["input_size"][1]))
    model = PeopleHead(PeopleConfig(**data["config"]), size, float(data["hfov_deg"]))
    model.load_state_dict(data["state_dict"])
    model.eval()
    return model
