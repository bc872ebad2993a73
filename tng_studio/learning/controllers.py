"""Controllers: objects with one ``act(features) -> Command`` method, used by the navigator and
the closed-loop evaluation (:mod:`~tng_studio.learning.closed_loop`). No if/elif over model kinds
in the control loop."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, cast

import numpy as np

from sim.robot import Command
from tng_studio.learning.encoder import EncoderOutput, column_features
from tng_studio.learning.heads import CommandScale, RegressionHead, TrainingError


class Controller(Protocol):
    """A vertex controller f_i. ``encoded`` is one encoder pass over one frame (batch of 1): every head
    reads what it needs from it (pooled features, or the c3–c5 maps), so the CNN runs once per step."""

    def act(self, encoded: EncoderOutput) -> Command: ...


class FrameEncoder(Protocol):
    def encode(self, images: np.ndarray) -> EncoderOutput: ...


REGRESSION_INPUTS = ("columns", "pooled")  # what a regression head reads (models saved before columns read pooled)


def regression_input(encoded: EncoderOutput, kind: str) -> np.ndarray:
    """The features a regression head of input ``kind`` reads from one encoder pass."""
    if kind == "columns":
        return column_features(encoded.c5)
    if kind == "pooled":
        return encoded.pooled
    raise TrainingError(f"regression input {kind!r}: expected one of {', '.join(REGRESSION_INPUTS)}")


@dataclass
class RegressionController:
    """The regression controller f_i: the encoder's column features (or, for models trained before
    them, pooled features) -> clipped output -> (v, ω)."""

    head: RegressionHead
    scale: CommandScale
    inputs: str = "pooled"

    def act(self, encoded: EncoderOutput) -> Command:
        v, w = self.scale.to_command(self.head.predict(regression_input(encoded, self.inputs))[0])
        return Command(v, w)


def load_detection_controller(store: Any, record: Any, encoder_id: str, input_size: tuple[int, int]) -> Controller:
    """The detection controller (box + PID) of a published ``detection`` model."""
    from tng_studio.learning.detection import load_detection

    return cast(Controller, load_detection(store, record, encoder_id, input_size))


CONTROLLER_KINDS = ("regression", "detection")


def load_controller(store: Any, record: Any, encoder_id: str, input_size: tuple[int, int]) -> Controller:
    """The vertex controller of a published model, by its kind (checked against the project and the
    encoder): the one place a model kind becomes a controller."""
    if record.kind == "regression":
        from tng_studio.learning.models import load_regression

        inputs = str(record.meta.get("input", "pooled"))
        head = load_regression(store, record, encoder_id, input_size)
        return RegressionController(head, CommandScale(**record.meta.get("scale", {})), inputs)
    if record.kind == "detection":
        return load_detection_controller(store, record, encoder_id, input_size)
    raise TrainingError(f"model {record.id} is a {record.kind} model; a controller is one of: {', '.join(CONTROLLER_KINDS)}")
