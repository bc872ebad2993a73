"""The controller that drives with a trained detector (:class:`DetectionController`), and
publishing and loading its model file."""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

from sim.robot import STOP, Command
from tng_studio.learning.detection.config import FORMAT_VERSION, KIND, DetectionConfig, config_from
from tng_studio.learning.detection.model import Detector
from tng_studio.learning.encoder import EncoderOutput
from tng_studio.learning.heads import CommandScale, TrainingError
from tng_studio.learning.int8_check import Agreement
from tng_studio.learning.models import ModelError, check_compatible
from tng_studio.learning.onnx_detector import NAMES, compile_detector, graph_tensor, tensor_graph
from tng_studio.store import ModelRecord, ProjectStore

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
            config: ControlConfig = config_from(cls, values, "detection control settings")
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
