"""The detection controller's detector on onnxruntime: an inference graph of the trained network,
int8 when its training job calibrated one.

Training stays in torch (:class:`~tng_studio.learning.detection.Detector`). For inference the same
function is rearranged (:class:`InferenceDetector`; equal outputs to 1e-4, checked by
``tests/test_detection.py``):

- the per-channel standardisation of the c3-c5 maps is folded into the lateral 1x1 convolutions;
- the classification and box subnets, which read the same pyramid level, run as one convolution per
  layer (the box and score weights side by side; zero blocks where a later layer of one subnet
  would see the other's hidden channels);
- one output, ``raw`` (N, 5A, positions): per position of every level, A scores and 4A box deltas.
  :meth:`OnnxDetector.run` turns it into the training layout (logits (N, K), deltas (N, K, 4)).

**int8.** The detection job calibrates the graph on a sample of its training maps and quantizes
it (onnxruntime static quantization, QDQ: int8 weights per output channel, uint8 activations,
min/max ranges), except the last convolution, whose outputs are the scores and box deltas
themselves. The model file carries the int8 graph, so what the job measured offline is what
drives (timings and box agreement in docs/results/performance.md).

**Checked on the CPU that runs it** (:mod:`tng_studio.learning.int8_check`): the job compares the
best box of the int8 graph with the float32 graph's on its calibration frames and publishes the
int8 graph only when they agree (IoU at least :data:`BOUND_IOU_MEAN` on average and
:data:`BOUND_IOU_WORST` on every frame). The model file keeps :data:`CHECK_FRAMES` of those frames
and the CPU kind of the verdict; loaded on another kind of CPU, the graph is checked again on them,
and the float32 inference graph runs when it falls short.

A detector published before the int8 graph existed runs on the float32 inference graph.
"""

from __future__ import annotations

import importlib
import io
import logging
import tempfile
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from tng_studio.learning.encoder import ort_session
from tng_studio.learning.int8_check import Agreement, measure, say_refused

if TYPE_CHECKING:  # detection imports this module
    from tng_studio.learning.detection import Detector

log = logging.getLogger(__name__)

DetectorPrecision = Literal["fp32", "int8"]
NAMES = ("c3", "c4", "c5")
CALIBRATION_FRAMES = 200  # training frames whose maps fix the int8 activation ranges
CHECK_FRAMES = 24  # of those, kept in the model file to check the int8 graph on another CPU
BOUND_IOU_MEAN = 0.9
BOUND_IOU_WORST = 0.5


def _conv(weight: torch.Tensor, bias: torch.Tensor | None) -> nn.Conv2d:
    out, c_in, k, _ = weight.shape
    conv = nn.Conv2d(c_in, out, k, padding=k // 2)
    conv.weight.data = weight.detach().clone()
    assert bias is not None and conv.bias is not None  # every detector conv has a bias
    conv.bias.data = bias.detach().clone()
    return conv


class InferenceDetector(nn.Module):
    """``Detector.forward`` rearranged for inference (see the module notes): ``(c3, c4, c5) -> raw``
    of shape (N, A + 4A, positions), levels c3, c4, c5 one after another, rows then columns."""

    context_mean: torch.Tensor
    context_projection: torch.Tensor

    def __init__(self, trained: Detector) -> None:
        super().__init__()
        detector: Any = trained  # its submodules are read as the layers they are
        cfg = detector.config
        self.coord_channels = bool(cfg.coord_channels)
        self.context = int(cfg.context_components)
        self.lateral = nn.ModuleList()
        for name, conv in zip(NAMES, detector.lateral, strict=True):
            mean = getattr(detector, f"{name}_mean").reshape(-1)
            std = getattr(detector, f"{name}_std").reshape(-1)
            weight = conv.weight.detach() / std.view(1, -1, 1, 1)  # conv((x - m) / s) = conv'(x)
            self.lateral.append(_conv(weight, conv.bias.detach() - (weight[:, :, 0, 0] * mean).sum(1)))
        self.output = nn.ModuleList(_conv(c.weight, c.bias) for c in detector.output)
        for name in NAMES:
            self.register_buffer(f"{name}_coords", getattr(detector, f"{name}_coords").clone())
        self.register_buffer("context_mean", detector.context_mean.clone())
        self.register_buffer("context_projection", detector.context_projection.clone())
        cls, box = detector.cls_subnet, detector.box_subnet
        c = cfg.channels
        self.hidden = nn.ModuleList()
        for layer, (hc, hb) in enumerate(zip(cls.hidden, box.hidden, strict=True)):
            # The first layer of both reads the level itself (weights side by side); a later one reads its
            # own subnet's hidden channels and the shared extra channels.
            weight = torch.cat([hc.weight, hb.weight]) if layer == 0 else self._blocks(hc.weight, hb.weight, c)
            self.hidden.append(_conv(weight, torch.cat([hc.bias, hb.bias])))
        weight = self._blocks(cls.last.weight, box.last.weight, c) if cls.hidden else torch.cat([cls.last.weight, box.last.weight])
        self.last = _conv(weight, torch.cat([cls.last.bias, box.last.bias]))

    @staticmethod
    def _blocks(a: torch.Tensor, b: torch.Tensor, c: int) -> torch.Tensor:
        """Weights of two convs over ``[own hidden (c), extra]`` as one conv over ``[a's hidden, b's
        hidden, extra]``."""
        extra = a.shape[1] - c
        weight = torch.zeros(a.shape[0] + b.shape[0], 2 * c + extra, *a.shape[2:])
        weight[: a.shape[0], :c] = a[:, :c]
        weight[a.shape[0] :, c : 2 * c] = b[:, :c]
        weight[: a.shape[0], 2 * c :] = a[:, c:]
        weight[a.shape[0] :, 2 * c :] = b[:, c:]
        return weight

    def forward(self, c3: torch.Tensor, c4: torch.Tensor, c5: torch.Tensor) -> torch.Tensor:
        lat3, lat4, lat5 = (conv(x) for conv, x in zip(self.lateral, (c3, c4, c5), strict=True))
        p5 = lat5
        p4 = lat4 + F.interpolate(p5, size=lat4.shape[-2:], mode="nearest")
        p3 = lat3 + F.interpolate(p4, size=lat3.shape[-2:], mode="nearest")
        n = c3.shape[0]
        gist = (c5.mean(dim=(2, 3)) - self.context_mean) @ self.context_projection
        outs = []
        for name, conv, p in zip(NAMES, self.output, (p3, p4, p5), strict=True):
            x = conv(p)
            extra = []
            if self.coord_channels:
                extra.append(getattr(self, f"{name}_coords").expand(n, -1, -1, -1))
            if self.context:
                extra.append(gist[:, :, None, None].expand(-1, -1, *x.shape[-2:]))
            for hidden in self.hidden:
                x = F.relu(hidden(torch.cat([x, *extra], dim=1) if extra else x))
            outs.append(self.last(torch.cat([x, *extra], dim=1) if extra else x).flatten(2))
        return torch.cat(outs, dim=2)


def inference_graph(detector: Detector) -> bytes:
    """The float32 ONNX graph of :class:`InferenceDetector` (batch size free)."""
    net = InferenceDetector(detector).eval()
    dummy = tuple(torch.zeros(1, *detector.map_shapes[name]) for name in NAMES)
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the tracer's notes on shapes it takes as constants: fixed here
        torch.onnx.export(
            net,
            dummy,
            buffer,  # type: ignore[arg-type]  # a file-like object is accepted
            input_names=list(NAMES),
            output_names=["raw"],
            dynamic_axes={k: {0: "batch"} for k in (*NAMES, "raw")},
            opset_version=17,
            dynamo=False,
        )
    return buffer.getvalue()


def calibration_sample(maps: Mapping[str, np.ndarray], frames: int = CALIBRATION_FRAMES) -> list[dict[str, np.ndarray]]:
    """Evenly spaced single frames of training maps (``c3``, ``c4``, ``c5``: (N, C, h, w)) as feeds."""
    n = len(maps["c3"])
    picked = np.unique(np.linspace(0, n - 1, min(frames, n)).round().astype(int))
    return [{name: np.ascontiguousarray(maps[name][i : i + 1], dtype=np.float32) for name in NAMES} for i in picked]


def quantize_graph(graph: bytes, feeds: Sequence[Mapping[str, np.ndarray]]) -> bytes:
    """The int8 graph of a float32 :func:`inference_graph`, its activation ranges from ``feeds``."""
    import onnx
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    if not feeds:
        raise ValueError("quantize_graph: no calibration frames")

    class _Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self.items = iter(feeds)

        def get_next(self) -> dict[str, np.ndarray] | None:
            item = next(self.items, None)
            return None if item is None else dict(item)

    with tempfile.TemporaryDirectory(prefix="tng-detector-") as work:
        plain, prepared, quantized = (Path(work) / f"{n}.onnx" for n in ("plain", "prepared", "int8"))
        plain.write_bytes(graph)
        quant_pre_process(str(plain), str(prepared), skip_symbolic_shape=True)
        # The last convolution writes the scores and box deltas: kept float32.
        last = [n.name for n in onnx.load(str(prepared)).graph.node if n.op_type == "Conv" and n.name.startswith("/last")]
        if len(last) != len(NAMES):
            raise RuntimeError(f"quantize_graph: expected one last convolution per level, found {last}")
        quantize_static(
            str(prepared),
            str(quantized),
            _Reader(),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            nodes_to_exclude=last,
        )
        return quantized.read_bytes()


class OnnxDetector:
    """A detector on onnxruntime: ``run(c3, c4, c5) -> (logits (N, K), deltas (N, K, 4))``, the layout
    of ``Detector.forward``."""

    def __init__(self, graph: bytes, anchors_per_position: int, precision: DetectorPrecision) -> None:
        self.session = ort_session(importlib.import_module("onnxruntime"), graph)
        self.graph = graph
        self.anchors_per_position = anchors_per_position
        self.precision = precision
        self.agreement: Agreement | None = None  # the int8 graph's check (int8_check), when one was made
        self.check_feeds: list[dict[str, np.ndarray]] = []  # the frames it was made on (kept in the model file)
        self.int8_refusal: str | None = None  # why float32 runs though an int8 graph was built

    def run(self, c3: np.ndarray, c4: np.ndarray, c5: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        feed = {name: np.ascontiguousarray(x, dtype=np.float32) for name, x in zip(NAMES, (c3, c4, c5), strict=True)}
        raw = np.asarray(self.session.run(["raw"], feed)[0])
        n, a, positions = raw.shape[0], self.anchors_per_position, raw.shape[2]
        logits = raw[:, :a].transpose(0, 2, 1).reshape(n, positions * a)
        deltas = raw[:, a:].reshape(n, a, 4, positions).transpose(0, 3, 1, 2).reshape(n, positions * a, 4)
        return logits, deltas


def best_box_ious(fp32: OnnxDetector, int8: OnnxDetector, anchors: np.ndarray, feeds: Sequence[Mapping[str, np.ndarray]]) -> np.ndarray:
    """Per frame, the IoU of the best-scoring box of ``int8`` with that of ``fp32`` (what steers)."""
    from tng_studio.learning.detection import decode_boxes

    ious = []
    for feed in feeds:
        boxes = []
        for runtime in (fp32, int8):
            logits, deltas = runtime.run(*(feed[n] for n in NAMES))
            k = int(np.argmax(logits[0]))
            boxes.append(decode_boxes(deltas[0, k], anchors[k]))
        a, b = boxes
        inter = max(0.0, min(a[2], b[2]) - max(a[0], b[0])) * max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
        union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
        ious.append(inter / union if union > 0 else 0.0)
    return np.asarray(ious)


def check_int8(detector: Detector, fp32: OnnxDetector, int8: OnnxDetector, feeds: Sequence[Mapping[str, np.ndarray]]) -> Agreement:
    anchors = detector.anchors.detach().cpu().numpy()
    return measure("detector best-box IoU", best_box_ious(fp32, int8, anchors, feeds), BOUND_IOU_MEAN, BOUND_IOU_WORST)


def _checked(detector: Detector, name: str, int8_graph: bytes, feeds: Sequence[Mapping[str, np.ndarray]]) -> OnnxDetector:
    """The int8 graph when it follows the float32 graph on ``feeds`` on this CPU, else the float32 graph."""
    fp32 = OnnxDetector(inference_graph(detector), detector.anchors_per_position, "fp32")
    int8 = OnnxDetector(int8_graph, detector.anchors_per_position, "int8")
    agreement = check_int8(detector, fp32, int8, feeds)
    chosen = int8 if agreement.ok else fp32
    chosen.agreement, chosen.check_feeds = agreement, [dict(f) for f in feeds]
    if not agreement.ok:
        fp32.int8_refusal = say_refused(name, agreement)
    return chosen


def build_runtime(
    detector: Detector, calibration: Sequence[Mapping[str, np.ndarray]] | None = None, name: str = "detector"
) -> OnnxDetector:
    """An :class:`OnnxDetector` of a trained detector: int8 calibrated on ``calibration`` feeds
    (:func:`calibration_sample`) when it follows float32 on them on this CPU, else float32. Its
    ``graph`` holds the ONNX bytes."""
    graph = inference_graph(detector)
    if calibration:
        step = max(1, len(calibration) // CHECK_FRAMES)
        return _checked(detector, name, quantize_graph(graph, calibration), list(calibration)[::step][:CHECK_FRAMES])
    return OnnxDetector(graph, detector.anchors_per_position, "fp32")


def compile_detector(
    detector: Detector,
    name: str,
    graph: bytes | None = None,
    quantize_on: Mapping[str, np.ndarray] | None = None,
    check: tuple[Agreement | None, Sequence[Mapping[str, np.ndarray]]] | None = None,
) -> OnnxDetector | None:
    """The onnxruntime form of a detector: its published int8 ``graph`` when the model file has one
    (``check``: the verdict it was published with and the frames it was checked on; on another kind
    of CPU, or without a verdict, it is checked again there); else int8 calibrated on the training
    maps ``quantize_on`` (``c3``, ``c4``, ``c5``) when given; else the float32 inference graph. None
    (the detector then runs in torch) when onnxruntime is missing or cannot build it, the reason logged."""
    try:
        if graph is not None:
            agreement, feeds = check if check is not None else (None, [])
            if (agreement is not None and agreement.here()) or not feeds:
                runtime = OnnxDetector(graph, detector.anchors_per_position, "int8")
                runtime.agreement, runtime.check_feeds = agreement, [dict(f) for f in feeds]
                return runtime
            return _checked(detector, name, graph, feeds)
        return build_runtime(detector, calibration_sample(quantize_on) if quantize_on is not None else None, name)
    except ImportError as e:
        log.warning("%s runs in torch: onnxruntime is unavailable (%s)", name, e)
    except Exception as e:
        log.warning("%s runs in torch: onnxruntime cannot build it (%s: %s)", name, type(e).__name__, e)
    return None


def graph_tensor(graph: bytes) -> torch.Tensor:
    """Graph bytes as a uint8 tensor, to travel in a model file loaded with ``weights_only=True``."""
    return torch.frombuffer(bytearray(graph), dtype=torch.uint8)


def tensor_graph(tensor: Any) -> bytes:
    return bytes(tensor.numpy().tobytes())
