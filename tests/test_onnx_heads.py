"""Trained heads run by onnxruntime give what torch gives: float32 to rounding, the regression
controller's int8 weights to within a small fraction of its error, on real recorded features."""

from __future__ import annotations

import importlib
import logging
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from tng_studio.learning.encoder import load_encoder
from tng_studio.learning.features import classifier_data, regression_data, split_passes
from tng_studio.learning.heads import ClassifierConfig, ClassifierHead, CommandScale, RegressionConfig, RegressionHead, TrainingError
from tng_studio.learning.models import load_classifier, load_regression
from tng_studio.learning.onnx_heads import OnnxHead, compile_head
from tng_studio.store import ProjectStore


def test_float32_graph_equals_torch() -> None:
    torch.manual_seed(0)
    x = np.random.default_rng(0).random((16, 1280), dtype=np.float32)
    for head in (RegressionHead(RegressionConfig()).eval(), ClassifierHead(ClassifierConfig(), ["a", "b", "c"]).eval()):
        with torch.no_grad():
            want = head(torch.from_numpy(x)).numpy()
        got = OnnxHead(head.net, type(head).__name__, "fp32").run(x)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
        assert OnnxHead(head.net, "one row", "fp32").run(x[0]).shape == (1, want.shape[1])


def test_only_linear_and_relu_layers_export() -> None:
    with pytest.raises(TrainingError, match="layer 1 is a Tanh; only Linear and ReLU layers export"):
        OnnxHead(nn.Sequential(nn.Linear(4, 4), nn.Tanh(), nn.Linear(4, 2)), "odd head")
    with pytest.raises(TrainingError, match="precision='int4'"):
        OnnxHead(nn.Sequential(nn.Linear(4, 2)), "head", "int4")  # type: ignore[arg-type]


def test_without_onnxruntime_the_head_stays_in_torch(monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    real = importlib.import_module

    def no_ort(name: str, *args: object) -> object:
        if name.startswith("onnxruntime"):
            raise ImportError(f"No module named {name!r}")
        return real(name, *args)  # type: ignore[arg-type]

    monkeypatch.setattr(importlib, "import_module", no_ort)
    head = ClassifierHead(ClassifierConfig(), ["a", "b"]).eval()
    with caplog.at_level(logging.WARNING, logger="tng_studio.learning.onnx_heads"):
        assert compile_head(head.net, "classifier 7", "fp32") is None
    assert "classifier 7 runs in torch: onnxruntime is unavailable" in caplog.text


def test_trained_heads_on_onnxruntime_match_torch_on_held_out_frames(taught_loops: tuple[Path, str]) -> None:
    projects, name = taught_loops
    encoder = load_encoder()
    with ProjectStore.open(projects / name) as store:
        split = split_passes(store)
        trajectories = store.trajectories()
        l1 = store.trajectory("L1")
        record = next(m for m in store.models("regression") if m.trajectory_id == l1.id)
        fast = load_regression(store, record, encoder.id, encoder.input_size)
        slow = load_regression(store, record, encoder.id, encoder.input_size, runtime=False)
        assert fast.runtime is not None and slow.runtime is None
        held = split.held_out[l1.id]
        assert held is not None
        scale = CommandScale(**record.meta.get("scale", {}))
        x, y = regression_data(store, encoder.id, [held], scale, augment=False)
        a, b = fast.predict(x), slow.predict(x)
        # int8 weights where they follow float32 on this CPU (checked at load), else float32 says why.
        runtime = fast.runtime
        assert isinstance(runtime, OnnxHead) and runtime.agreement is not None and runtime.agreement.here()
        assert runtime.precision == ("int8" if runtime.agreement.ok else "fp32")
        assert (runtime.int8_refusal is None) == runtime.agreement.ok
        # int8: measured on the five office trajectories' held-out passes, outputs within 0.01 of
        # float32 (range +-1.5) and the held-out error (MAE) the same to 0.001.
        assert np.abs(a - b).max() <= 0.05, np.abs(a - b).max()
        assert abs(np.abs(a - y).mean() - np.abs(b - y).mean()) <= 0.005
        crecord = store.models("classifier")[-1]
        cfast = load_classifier(store, crecord, encoder.id, encoder.input_size)
        cslow = load_classifier(store, crecord, encoder.id, encoder.input_size, runtime=False)
        hx, _ = classifier_data(store, encoder.id, [[h] for t in trajectories if (h := split.held_out[t.id]) is not None], augment=False)
        p, q = cfast.probabilities(hx), cslow.probabilities(hx)
        np.testing.assert_allclose(p, q, rtol=0, atol=1e-4)
        assert (p.argmax(1) == q.argmax(1)).all()
