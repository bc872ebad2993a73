"""The MLP heads (regression controller, trajectory classifier) run by onnxruntime at control time.

A head is an MLP of ``nn.Linear`` and ``nn.ReLU`` layers; its ONNX graph is written directly from
the weights (``MatMul``, ``Add``, ``Relu``: no tracing, a few milliseconds) and run on a session
of its own. At batch 1 the regression MLP [1280, 2048, 1024, 256, 32, 2] is bound by reading its
19 MB of float32 weights, so its weights are quantized to int8 (onnxruntime's dynamic
quantization: int8 weights per tensor, activations quantized per call), a quarter of the bytes.

The classifier [1280, 512, 256, 32, C] stays float32: its weights are small enough that reading
them does not bound it. int8 weights must not change what a controller does: its outputs stay close
to float32's (range ±1.5) and its held-out error the same (``tests/test_onnx_heads.py`` checks both;
timings in docs/results/performance.md).

The int8 graph is checked on the CPU that runs it (:mod:`tng_studio.learning.int8_check`): its
outputs against the float32 graph's on the pooled features of the encoder's calibration renders;
where they differ by more than :data:`BOUND_ERROR_MEAN` on average or :data:`BOUND_ERROR_WORST` on
any input (the saturating integer kernels of CPUs without VNNI), the float32 graph runs instead,
and ``OnnxHead.int8_refusal`` says why.

The detector has a module of its own (:mod:`~tng_studio.learning.onnx_detector`).

Training stays in torch (:mod:`tng_studio.learning.heads`); :func:`compile_head` is called when a
saved head is loaded (:mod:`tng_studio.learning.models`). Without onnxruntime the heads run in
torch, with the same float32 results.
"""

from __future__ import annotations

import importlib
import logging
import tempfile
from pathlib import Path
from typing import Any, Literal

import numpy as np
from torch import nn

from tng_studio.learning.encoder import ort_session
from tng_studio.learning.encoder_int8 import QuietQuantizer, calibration_features
from tng_studio.learning.heads import TrainingError
from tng_studio.learning.int8_check import Agreement, measure, say_refused

log = logging.getLogger(__name__)

HeadPrecision = Literal["fp32", "int8"]
# Largest output difference int8 vs float32 (outputs span [-1.5, 1.5]) accepted on average and on any
# calibration input: int8 weights with 32-bit accumulation stay far inside these.
BOUND_ERROR_MEAN = 0.03
BOUND_ERROR_WORST = 0.15


def mlp_graph(net: nn.Sequential, name: str) -> Any:
    """An ONNX model of an ``nn.Sequential`` of ``Linear`` and ``ReLU`` layers: input ``features``
    (batch, in) float32, output ``out`` (batch, out)."""
    onnx = importlib.import_module("onnx")
    helper, numpy_helper = onnx.helper, onnx.numpy_helper
    nodes, inits = [], []
    current = "features"
    first = next(m for m in net if isinstance(m, nn.Linear))
    last = None
    for i, layer in enumerate(net):
        if isinstance(layer, nn.Linear):
            w = layer.weight.detach().float().numpy().T.copy()  # (in, out) for MatMul
            b = layer.bias.detach().float().numpy().copy()
            inits += [numpy_helper.from_array(w, f"w{i}"), numpy_helper.from_array(b, f"b{i}")]
            nodes += [helper.make_node("MatMul", [current, f"w{i}"], [f"mm{i}"]), helper.make_node("Add", [f"mm{i}", f"b{i}"], [f"y{i}"])]
            current, last = f"y{i}", layer
        elif isinstance(layer, nn.ReLU):
            nodes.append(helper.make_node("Relu", [current], [f"r{i}"]))
            current = f"r{i}"
        else:
            raise TrainingError(f"{name}: layer {i} is a {type(layer).__name__}; only Linear and ReLU layers export")
    assert last is not None
    nodes.append(helper.make_node("Identity", [current], ["out"]))
    graph = helper.make_graph(
        nodes,
        name,
        [helper.make_tensor_value_info("features", onnx.TensorProto.FLOAT, ["batch", first.in_features])],
        [helper.make_tensor_value_info("out", onnx.TensorProto.FLOAT, ["batch", last.out_features])],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


def _session(data: bytes) -> Any:
    return ort_session(importlib.import_module("onnxruntime"), data)


class OnnxHead:
    """One head's MLP on an onnxruntime session: ``run(features (N, in)) -> (N, out)`` float32."""

    def __init__(self, net: nn.Sequential, name: str, precision: HeadPrecision = "fp32", inputs: str = "pooled") -> None:
        importlib.import_module("onnxruntime")  # fail early, before building the graph
        model = mlp_graph(net, name)
        if precision == "int8":
            quantization = importlib.import_module("onnxruntime.quantization")
            with tempfile.TemporaryDirectory(prefix="tng-head-") as work:
                out = Path(work) / "int8.onnx"
                with QuietQuantizer("consider to run pre-processing"):
                    quantization.quantize_dynamic(model, out, weight_type=quantization.QuantType.QInt8)
                data = out.read_bytes()
        elif precision == "fp32":
            data = model.SerializeToString()
        else:
            raise TrainingError(f"{name}: precision={precision!r}; expected 'fp32' or 'int8'")
        self.session = _session(data)
        self.precision: HeadPrecision = precision
        self.name = name
        self.agreement: Agreement | None = None
        self.int8_refusal: str | None = None
        if precision == "int8":
            fp32 = _session(model.SerializeToString())
            x = calibration_features(kind=inputs)
            error = np.abs(self._run(self.session, x) - self._run(fp32, x)).max(axis=1)
            self.agreement = measure(f"{name} output error", error, BOUND_ERROR_MEAN, BOUND_ERROR_WORST, higher_is_better=False)
            if not self.agreement.ok:
                self.int8_refusal = say_refused(name, self.agreement)
                self.session, self.precision = fp32, "fp32"

    @staticmethod
    def _run(session: Any, x: np.ndarray) -> np.ndarray:
        return np.asarray(session.run(["out"], {"features": np.ascontiguousarray(x, dtype=np.float32)})[0])

    def run(self, features: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(features, dtype=np.float32)
        if x.ndim == 1:
            x = x[None]
        return np.asarray(self.session.run(["out"], {"features": x})[0])


def compile_head(net: nn.Sequential, name: str, precision: HeadPrecision, inputs: str = "pooled") -> OnnxHead | None:
    """An :class:`OnnxHead` reading ``inputs`` features (its int8 graph is checked on those), or None
    (the head then runs in torch) when onnxruntime is missing or cannot build it; the reason is logged."""
    try:
        return OnnxHead(net, name, precision, inputs)
    except ImportError as e:
        log.warning("%s runs in torch: onnxruntime is unavailable (%s)", name, e)
    except Exception as e:
        log.warning("%s runs in torch: onnxruntime cannot build it (%s: %s)", name, type(e).__name__, e)
    return None
