"""Controllers: objects with one ``act(features) -> Command`` method, used by the closed-loop
evaluation and (later) the navigator. No if/elif over model kinds in the control loop."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, cast

import numpy as np

from sim.expert import Expert
from sim.geometry import wrap_angle
from sim.sim import Command, Sim
from sim.world import Route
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


@dataclass(frozen=True)
class LapResult:
    """A closed-loop run of a learned controller, scored against the route (ground truth, metrics
    only): how far it got, how far it strayed, whether it collided."""

    steps: int
    progress_m: float
    route_length_m: float
    max_offset_m: float
    mean_offset_m: float
    max_heading_error_deg: float
    collisions: int

    @property
    def completed(self) -> bool:
        return self.progress_m >= self.route_length_m


def drive_lap(
    sim: Sim, encoder: FrameEncoder, controller: Controller, route: Route, seed: int = 0, max_steps: int | None = None
) -> LapResult:
    """Drive one lap of ``route`` with ``controller`` from the route's start, no intervention."""
    judge = Expert(route)  # only to measure progress along the route and distance from it
    obs = sim.reset(seed, route.name)
    judge.reset(sim.pose)
    limit = max_steps or int(3 * judge.line.length / max(route.speed, 0.1) * sim.config.control_hz)
    offsets, heading_err, collisions, steps = [], 0.0, 0, 0
    while judge.progress < judge.line.length and steps < limit:
        command = controller.act(encoder.encode(obs.image[None]))
        obs = sim.step(command)
        steps += 1
        judge.act(sim.pose, sim.dt)  # updates progress; its command is ignored
        truth = sim.truth
        offsets.append(judge.distance_to_route(truth.pose))
        heading_err = max(heading_err, abs(wrap_angle(truth.pose.theta - judge.line.heading_at(judge.s))))
        collisions += truth.collision
        if offsets[-1] > 1.5:  # lost: a safety driver would take over here
            break
    return LapResult(
        steps,
        judge.progress,
        judge.line.length,
        max(offsets, default=0.0),
        float(np.mean(offsets)) if offsets else 0.0,
        math.degrees(heading_err),
        collisions,
    )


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
