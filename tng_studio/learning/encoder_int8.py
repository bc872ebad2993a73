"""The int8 encoder: the exported float32 network quantized by onnxruntime, calibrated on renders of
the built-in worlds.

EfficientNet-Lite was designed for integer inference (ReLU6, no squeeze-excitation, §3 of its
release notes), and the paper's embedded stick ran an 8-bit network too. Static post-training
quantization: weights int8 per output channel, activations uint8 per tensor with ranges from
:data:`calibration_images` (min/max), onnxruntime's operator format (``QLinearConv``), which runs
faster than the quantize-dequantize format on a CPU (figures in docs/results/design-choices.md).

The int8 graph is checked against the float32 network on the CPU that runs it
(:mod:`tng_studio.learning.int8_check`): on CPUs without VNNI onnxruntime's integer convolution
kernels sum pairs of products in a saturating 16-bit integer, and there the pooled features follow
float32 less closely than :data:`BOUND_MEAN` / :data:`BOUND_WORST` allow; the encoder is then
float32 (``OnnxEncoder.int8_refusal`` says why; ``tng-studio models`` and the encoder benchmark
print it). Features of the two are not interchangeable: the encoder's id names its precision, so a
model or a feature cache made with one is never used with the other.

The build is deterministic (the same renders, the same ranges) and runs once per machine; the
result is cached beside the float32 file (see :func:`int8_cache_path`).
"""

from __future__ import annotations

import logging
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from tng_studio.learning.encoder import EncoderError, preprocess
from tng_studio.learning.int8_check import Agreement, cosines, measure

log = logging.getLogger(__name__)

# Bump when the calibration set or the quantization settings change, so stale files are not reused.
INT8_VERSION = 1
# The pooled-feature cosine int8 vs float32 on the calibration renders that the int8 encoder must
# reach, on average and on every image, to be used: with 32-bit accumulation it follows float32 far
# closer than this; a saturating kernel falls below it.
BOUND_MEAN = 0.97
BOUND_WORST = 0.90
_WORLDS = (("office", "none"), ("loops", "none"), ("office", "workday"), ("loops", "four-weeks-later"), ("office", "evening"))
_POSES_PER_ROUTE = 8
_CALIBRATION_BATCH = 16


class QuietQuantizer(logging.Filter):
    """Within ``with QuietQuantizer(...)``: drops the onnxruntime quantizer's root-logger warnings
    that contain one of ``fragments`` (advice a user cannot act on: it rescales the int32 bias of
    convolutions whose folded BatchNorm had a running variance of 0, and suggests a pre-processing
    pass that a graph written from weights does not need)."""

    def __init__(self, *fragments: str) -> None:
        super().__init__()
        self.fragments = fragments

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        return not any(f in message for f in self.fragments)

    def __enter__(self) -> QuietQuantizer:
        logging.getLogger().addFilter(self)
        return self

    def __exit__(self, *exc: object) -> None:
        logging.getLogger().removeFilter(self)


def int8_cache_path(fp32_path: Path) -> Path:
    """The int8 file built from the float32 file at ``fp32_path`` (same directory, same name stem)."""
    return fp32_path.with_name(f"{fp32_path.stem}-int8-q{INT8_VERSION}.onnx")


def calibration_reader(x: np.ndarray) -> Any:
    """An onnxruntime calibration reader of preprocessed images ``x`` in batches of the encoder's input."""
    from onnxruntime.quantization import CalibrationDataReader

    class Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self.at = 0

        def get_next(self) -> dict[str, np.ndarray] | None:
            if self.at >= len(x):
                return None
            self.at += _CALIBRATION_BATCH
            return {"image": x[self.at - _CALIBRATION_BATCH : self.at]}

    return Reader()


def check_path(int8_path: Path) -> Path:
    """Where the verdict of :func:`check_int8` on the int8 file at ``int8_path`` is kept."""
    return int8_path.with_suffix(".check.json")


def calibration_features_path(fp32_path: Path, kind: str = "pooled") -> Path:
    """The float32 encoder's ``kind`` features (pooled or columns) of :func:`calibration_images`
    (the heads' check inputs)."""
    return fp32_path.with_name(f"{fp32_path.stem}-calibration-{kind}.npy")


def check_int8(fp32_path: Path, int8_path: Path, input_size: tuple[int, int], x: np.ndarray | None = None) -> Agreement:
    """Measure the int8 file against the float32 one on this CPU (on ``x``, preprocessed calibration
    images; rendered when None), save the verdict beside it (:func:`check_path`) and the float32
    pooled features beside the float32 file (:func:`calibration_features_path`)."""
    import onnxruntime as ort

    from tng_studio.learning.encoder import ort_session

    if x is None:
        x = preprocess(calibration_images(), input_size)

    def pooled(path: Path) -> np.ndarray:
        session = ort_session(ort, path)
        batches = range(0, len(x), _CALIBRATION_BATCH)
        return np.concatenate([session.run(["pooled"], {"image": x[i : i + _CALIBRATION_BATCH]})[0] for i in batches])

    reference = pooled(fp32_path)
    agreement = measure("encoder pooled-feature cosine", cosines(pooled(int8_path), reference), BOUND_MEAN, BOUND_WORST)
    agreement.save(check_path(int8_path))
    features = calibration_features_path(fp32_path)
    tmp = features.with_name(f".{features.stem}.tmp.npy")
    np.save(tmp, reference.astype(np.float32))
    tmp.replace(features)
    log.info("int8 encoder check: %s", agreement.describe())
    return agreement


def verdict(fp32_path: Path, int8_path: Path, input_size: tuple[int, int]) -> Agreement:
    """The saved verdict on ``int8_path`` when it was reached on this kind of CPU, else a new one."""
    saved = Agreement.load(check_path(int8_path))
    if saved is not None and saved.here():
        return saved
    return check_int8(fp32_path, int8_path, input_size)


def describe_here(cache_dir: Path | None = None) -> str:
    """One line on which encoder precision runs on this machine, from the saved verdict (nothing is
    built or measured): for ``tng-studio models``."""
    from tng_studio.learning.encoder import DEFAULT_INPUT_SIZE, default_cache_dir, default_weights_path, onnx_cache_path

    try:
        fp32 = onnx_cache_path(cache_dir if cache_dir is not None else default_cache_dir(), default_weights_path(), DEFAULT_INPUT_SIZE)
    except EncoderError as e:
        return f"encoder: {e}"
    saved = Agreement.load(check_path(int8_cache_path(fp32)))
    if saved is None or not saved.here():
        return "encoder: int8 not yet checked on this CPU (it is, once, when the encoder first loads)"
    if saved.ok:
        return f"encoder: int8 on this CPU ({saved.describe()})"
    return f"encoder: float32 on this CPU, int8 refused ({saved.describe()})"


def calibration_features(cache_dir: Path | None = None, kind: str = "pooled") -> np.ndarray:
    """(N, D) float32 features of :func:`calibration_images` by the float32 encoder — ``pooled``
    (D = 1280) or ``columns`` (:func:`~tng_studio.learning.encoder.column_features`): real inputs for
    checking the heads' int8 graphs. Cached beside the float32 file (computed once per machine, with
    the float32 encoder, when the int8 encoder's check has not left them there)."""
    from tng_studio.learning.encoder import (
        DEFAULT_INPUT_SIZE,
        OnnxEncoder,
        column_features,
        default_cache_dir,
        default_weights_path,
        onnx_cache_path,
    )

    if kind not in ("pooled", "columns"):
        raise ValueError(f"calibration features {kind!r}: expected 'pooled' or 'columns'")
    folder = cache_dir if cache_dir is not None else default_cache_dir()
    path = calibration_features_path(onnx_cache_path(folder, default_weights_path(), DEFAULT_INPUT_SIZE), kind)
    try:
        return np.asarray(np.load(path), np.float32)
    except (OSError, ValueError):
        pass
    encoder = OnnxEncoder.load(cache_dir=folder, precision="fp32")
    images = calibration_images()
    features = (encoder.encode_pooled(images) if kind == "pooled" else column_features(encoder.encode(images).c5)).astype(np.float32)
    tmp = path.with_name(f".{path.stem}.tmp.npy")
    np.save(tmp, features)
    tmp.replace(path)
    return features


def calibration_images(width: int = 160, height: int = 120) -> np.ndarray:
    """(N, height, width, 3) uint8 camera images from evenly spaced poses on every route of the
    built-in worlds, plain and under the lighting and furniture variations the experiments use
    (184 images at the default size). Rendered, so nothing is downloaded and every machine gets
    the same set."""
    from sim.bullet import BulletScene
    from sim.geometry import Polyline
    from sim.robot import CameraSpec
    from sim.variations import apply_variation
    from sim.world import load_world

    images = []
    for name, variation in _WORLDS:
        world = apply_variation(load_world(name), variation, seed=0)
        scene = BulletScene(world, CameraSpec(width=width, height=height), tile=2.0)
        try:
            for route in world.routes:
                line = Polyline.of(route.waypoints, route.closed)
                for s in np.linspace(0.0, line.length, _POSES_PER_ROUTE, endpoint=False):
                    images.append(scene.render(line.pose_at(float(s))))
        finally:
            scene.close()
    return np.stack(images)


def build_int8(fp32_path: Path, out_path: Path, input_size: tuple[int, int]) -> None:
    """Quantize the float32 ONNX file at ``fp32_path`` to ``out_path`` (written to a temporary file
    in the same directory, then renamed: a concurrent reader never sees half a file).

    Raises:
        EncoderError: the quantizer is unavailable, or quantization or writing fails.
    """
    try:
        from onnxruntime.quantization import QuantFormat, QuantType, quantize_static
        from onnxruntime.quantization.shape_inference import quant_pre_process
    except ImportError as e:
        fix = "pip install onnx onnxruntime, or use precision 'fp32'"
        raise EncoderError(f"the int8 encoder needs onnxruntime's quantization tools ({e}); {fix}") from e
    h, w = input_size
    x = preprocess(calibration_images(), input_size)

    try:
        out_path.parent.mkdir(parents=True, exist_ok=True)
        with QuietQuantizer("exceeds the range of a int32"), tempfile.TemporaryDirectory(dir=out_path.parent, prefix=".int8-") as work:
            prepared = Path(work) / "prepared.onnx"
            quantized = Path(work) / "int8.onnx"
            # Shapes are static (H and W fixed), so the symbolic shape pass (sympy) is not needed.
            quant_pre_process(str(fp32_path), str(prepared), skip_symbolic_shape=True)
            quantize_static(
                str(prepared),
                str(quantized),
                calibration_reader(x),
                quant_format=QuantFormat.QOperator,
                per_channel=True,
                activation_type=QuantType.QUInt8,
                weight_type=QuantType.QUInt8,
            )
            os.replace(quantized, out_path)
        check_int8(fp32_path, out_path, input_size, x)
    except EncoderError:
        raise
    except Exception as e:
        raise EncoderError(
            f"cannot quantize the encoder {fp32_path.name} at {h}x{w} to {out_path} ({type(e).__name__}: {e}); use precision 'fp32'"
        ) from e
    log.info("int8 encoder built at %s from %d calibration renders", out_path, len(x))
