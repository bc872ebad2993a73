"""The heads learn what they are given: a separable classification and a smooth regression, with
the paper's layer sizes, clipping and progress reports."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tng_studio.learning.heads import (
    PAD_RANGE,
    ClassifierConfig,
    CommandScale,
    RegressionConfig,
    TrainingError,
    train_classifier,
    train_regression,
)


def test_classifier_separates_three_clusters_and_reports_progress() -> None:
    rng = np.random.default_rng(0)
    centres = rng.normal(0, 1, size=(3, 1280)).astype(np.float32)
    labels = rng.integers(0, 3, size=600)
    x = centres[labels] + rng.normal(0, 0.5, size=(600, 1280)).astype(np.float32)
    seen: list[float] = []
    model, history = train_classifier(x, labels, ["A", "B", "C"], ClassifierConfig(epochs=5), lambda p: seen.append(p.fraction))
    probs = model.probabilities(x)
    assert (probs.argmax(1) == labels).mean() > 0.97
    assert np.allclose(probs.sum(1), 1.0, atol=1e-5)
    assert [m.out_features for m in model.net if hasattr(m, "out_features")] == [512, 256, 32, 3]
    assert seen[-1] == pytest.approx(1.0) and history.loss[-1] < history.loss[0]


@pytest.mark.slow
def test_regression_fits_a_smooth_map_and_clips_its_output() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(0, 1, size=(2000, 1280)).astype(np.float32)
    w = rng.normal(0, 0.03, size=(1280, 2)).astype(np.float32)
    y = np.clip(x @ w, -1.4, 1.4)
    model, history = train_regression(x, y, RegressionConfig(epochs=8, samples_per_epoch=2000))
    assert [m.out_features for m in model.net if hasattr(m, "out_features")] == [2048, 1024, 256, 32, 2]
    assert history.loss[-1] < 0.5 * history.loss[0]
    assert np.abs(model.predict(x * 100)).max() <= PAD_RANGE


def test_command_scale_maps_both_ways() -> None:
    scale = CommandScale(max_v=1.0, max_w=1.5)
    out = scale.to_output(np.array([0.5]), np.array([-0.75]))
    assert out.tolist() == [[0.75, -0.75]]
    assert scale.to_command(out[0]) == pytest.approx((0.5, -0.75))


def test_bad_training_data_is_refused_clearly() -> None:
    with pytest.raises(TrainingError, match=r"expected features \(N, D\) and N labels"):
        train_regression(np.zeros((3, 1280), np.float32), np.zeros((2, 2)), RegressionConfig())
    with pytest.raises(TrainingError, match="NaN"):
        train_classifier(np.full((4, 8), np.nan, np.float32), np.array([0, 1, 0, 1]), ["a", "b"], ClassifierConfig())
    with pytest.raises(TrainingError, match="epochs=0"):
        RegressionConfig(epochs=0)


def test_bfloat16_training_fits_as_well_as_float32_and_is_recorded() -> None:
    from tng_studio.learning.heads import native_bf16, resolve_precision

    rng = np.random.default_rng(2)
    x = rng.normal(0, 1, size=(2000, 1280)).astype(np.float32)
    w = rng.normal(0, 0.03, size=(1280, 2)).astype(np.float32)
    y = np.clip(x @ w, -1.4, 1.4)
    held = rng.normal(0, 1, size=(500, 1280)).astype(np.float32)
    errors = {}
    # Without native bfloat16 (AVX2-only CPUs) torch emulates it, many times slower: the same
    # arithmetic is checked on a narrower network there (``auto`` never picks bf16 on such a CPU).
    hidden = RegressionConfig().hidden if native_bf16() else (256, 32)
    for precision in ("fp32", "bf16"):
        model, history = train_regression(x, y, RegressionConfig(hidden=hidden, epochs=8, samples_per_epoch=2000, precision=precision))
        assert history.precision == precision
        assert next(model.parameters()).dtype == torch.float32  # weights and inference stay float32
        errors[precision] = float(np.abs(model.predict(held) - np.clip(held @ w, -1.4, 1.4)).mean())
    assert errors["bf16"] < 1.1 * errors["fp32"], errors
    assert resolve_precision("auto") == ("bf16" if native_bf16() else "fp32")
    with pytest.raises(TrainingError, match=r"precision='fp16': expected one of auto, fp32, bf16"):
        RegressionConfig(precision="fp16")
    with pytest.raises(TrainingError, match=r"precision='half'"):
        ClassifierConfig(precision="half")
