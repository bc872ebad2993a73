"""The shared frozen encoder: ImageNet weights really loaded, ONNX equal to eager torch on rendered
frames, the int8 network close to both and still an ImageNet classifier, documented shapes, frozen
and deterministic, clear errors, and a reusable, atomic ONNX cache."""

from __future__ import annotations

import dataclasses
import logging
import shutil
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import onnxruntime
import pytest
import torch
from skimage import data

from sim.robot import Command
from sim.sim import Sim
from sim.world import World
from tng_studio.errors import TngError
from tng_studio.learning.encoder import (
    ENCODER_THREADS,
    EncoderError,
    EncoderOutput,
    OnnxEncoder,
    TorchEncoder,
    classify,
    default_cache_dir,
    default_weights_path,
    feature_shapes,
    load_encoder,
    load_network,
    onnx_cache_path,
    ort_session,
    set_session_threads,
)
from tng_studio.learning.encoder_int8 import BOUND_MEAN, BOUND_WORST, check_path, int8_cache_path
from tng_studio.learning.int8_check import Agreement, cosines, cpu_kind

FIELDS = ("pooled", "c3", "c4", "c5")
IMAGENET_CATS = range(281, 286)  # tabby, tiger cat, Persian, Siamese, Egyptian cat
ESPRESSO = 967


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("onnx-cache")


@pytest.fixture(scope="module")
def onnx_encoder(cache_dir: Path) -> OnnxEncoder:
    return OnnxEncoder.load(cache_dir=cache_dir)


@pytest.fixture(scope="module")
def torch_encoder() -> TorchEncoder:
    return TorchEncoder.load()


def _with_float32_file(folder: Path, onnx_encoder: OnnxEncoder) -> Path:
    """``folder`` holding a copy of the exported float32 file, so an int8 build there only quantizes."""
    assert onnx_encoder.path is not None
    shutil.copy(onnx_encoder.path, folder / onnx_encoder.path.name)
    return folder


@pytest.fixture(scope="module")
def int8_cache_dir(tmp_path_factory: pytest.TempPathFactory, onnx_encoder: OnnxEncoder) -> Path:
    return _with_float32_file(tmp_path_factory.mktemp("int8-cache"), onnx_encoder)


@pytest.fixture(scope="module")
def int8_encoder(int8_cache_dir: Path) -> OnnxEncoder:
    return OnnxEncoder.load(cache_dir=int8_cache_dir, precision="int8")


@pytest.fixture(scope="module")
def frames(office: World) -> np.ndarray:
    """Four consecutive camera images (4, 120, 160, 3) uint8 from the start of office route T1."""
    with Sim(office) as sim:
        images = [sim.reset(0, "T1").image]
        images += [sim.step(Command(0.5, 0.0)).image for _ in range(3)]
    return np.stack(images)


@pytest.fixture(params=["onnx", "torch", "int8"])
def encoder(request: pytest.FixtureRequest) -> Iterator[OnnxEncoder | TorchEncoder]:
    yield request.getfixturevalue(f"{request.param}_encoder")


def test_weights_are_imagenet_trained(torch_encoder: TorchEncoder) -> None:
    probs = classify(
        np.stack([cv2.resize(data.chelsea(), (224, 224)), cv2.resize(data.coffee(), (224, 224))]), network=torch_encoder.network
    )
    top5 = np.argsort(-probs, axis=1)[:, :5]
    assert set(top5[0]) & set(IMAGENET_CATS), f"chelsea top-5 {top5[0]} has no cat class 281–285"
    assert ESPRESSO in top5[1], f"coffee top-5 {top5[1]} lacks espresso (967)"
    assert top5[0][0] in IMAGENET_CATS and top5[1][0] == ESPRESSO  # and both are the top-1 with these weights
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, rtol=1e-5)


def test_classify_resizes_any_photo_size(torch_encoder: TorchEncoder) -> None:
    probs = classify(data.coffee()[None], network=torch_encoder.network)  # 400×600, resized to 224×224
    assert probs.shape == (1, 1000) and probs.dtype == np.float32
    assert int(probs.argmax()) == ESPRESSO


def test_onnx_equals_eager_torch_on_rendered_frames(onnx_encoder: OnnxEncoder, torch_encoder: TorchEncoder, frames: np.ndarray) -> None:
    a, b = onnx_encoder.encode(frames), torch_encoder.encode(frames)
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        scale = float(np.abs(y).max())
        assert scale > 0.1, f"{name} is all but zero: not a meaningful comparison"
        # Relative to the map's own scale: float32 rounding differs between the two runtimes' kernels.
        # Measured: 1.4e-4 absolute on c3 values up to 44 (3e-6 relative), 1e-5 on pooled.
        diff = float(np.abs(x - y).max())
        assert diff <= 1e-4 * max(1.0, scale), f"{name}: max |onnx - torch| = {diff:.2e} for values up to {scale:.1f}"
    assert onnx_encoder.id == torch_encoder.id == "efficientnet-lite0-imagenet@120x160"


def _int8_file(int8_cache_dir: Path, onnx_encoder: OnnxEncoder) -> OnnxEncoder:
    """The int8 graph itself on this CPU, whatever the check decided (the encoder's load made it)."""
    assert onnx_encoder.path is not None
    path = int8_cache_path(int8_cache_dir / onnx_encoder.path.name)
    return OnnxEncoder(ort_session(onnxruntime, path), onnx_encoder.input_size, onnx_encoder.batch_size, path, "int8")


def test_int8_runs_only_where_it_follows_float32(
    int8_encoder: OnnxEncoder, int8_cache_dir: Path, onnx_encoder: OnnxEncoder, frames: np.ndarray
) -> None:
    """The int8 graph is measured on this CPU; it runs only within the bound, else float32 runs and says why."""
    graph = _int8_file(int8_cache_dir, onnx_encoder)
    verdict = Agreement.load(check_path(graph.path))  # type: ignore[arg-type]
    assert verdict is not None and verdict.here() and verdict.n >= 100
    a, b = graph.encode(frames), onnx_encoder.encode(frames)
    cos = cosines(a.pooled, b.pooled)
    if verdict.ok:
        assert int8_encoder.precision == "int8" and int8_encoder.int8_refusal is None
        assert int8_encoder.id == "efficientnet-lite0-imagenet-int8@120x160" != onnx_encoder.id
        assert cos.min() >= BOUND_WORST, f"pooled cosine int8 vs float32: {cos.round(3)}"
        for name in FIELDS:
            x, y = getattr(a, name), getattr(b, name)
            assert x.shape == y.shape and x.dtype == np.float32
            rel = float(np.abs(x - y).mean() / np.abs(y).mean())
            assert rel <= 0.3, f"{name}: int8 differs from float32 by {rel:.0%} of the mean magnitude"
    else:
        # Refused: the encoder is the float32 one, and says which CPU and which figures refused it.
        assert int8_encoder.precision == "fp32" and int8_encoder.id == onnx_encoder.id
        assert int8_encoder.int8_refusal is not None and cpu_kind() in int8_encoder.int8_refusal
        assert f"mean {verdict.mean:.3f}" in int8_encoder.int8_refusal
        np.testing.assert_array_equal(int8_encoder.encode(frames).pooled, b.pooled)
        assert verdict.mean < BOUND_MEAN or verdict.worst < BOUND_WORST


def test_a_verdict_from_another_kind_of_cpu_is_measured_again(int8_cache_dir: Path, onnx_encoder: OnnxEncoder) -> None:
    graph = _int8_file(int8_cache_dir, onnx_encoder)
    assert graph.path is not None
    here = Agreement.load(check_path(graph.path))
    assert here is not None
    elsewhere = dataclasses.replace(here, cpu="Some CPU; VNNI" if "no VNNI" in here.cpu else "Some CPU; no VNNI", mean=0.5, worst=0.1)
    elsewhere.save(check_path(graph.path))
    again = OnnxEncoder.load(cache_dir=int8_cache_dir, precision="int8")
    measured = Agreement.load(check_path(graph.path))
    assert measured is not None and measured.here() and measured.mean == pytest.approx(here.mean, abs=1e-6)
    assert again.precision == ("int8" if measured.ok else "fp32")


def test_int8_network_still_classifies_imagenet_photos(
    int8_cache_dir: Path, int8_encoder: OnnxEncoder, onnx_encoder: OnnxEncoder, torch_encoder: TorchEncoder
) -> None:
    photos = np.stack([cv2.resize(p, (160, 120), interpolation=cv2.INTER_AREA) for p in (data.chelsea(), data.coffee())])
    fc = torch_encoder.network._fc
    top5 = {}
    for name, enc in (("int8", _int8_file(int8_cache_dir, onnx_encoder)), ("fp32", onnx_encoder)):
        with torch.inference_mode():
            probs = torch.softmax(fc(torch.from_numpy(enc.encode_pooled(photos))), dim=1).numpy()
        top5[name] = np.argsort(-probs, axis=1)[:, :5]
    # Even where saturating kernels refuse it, the int8 graph still names a cat and the espresso.
    assert top5["int8"][0][0] in IMAGENET_CATS and top5["int8"][1][0] == ESPRESSO, top5
    if int8_encoder.precision == "int8":
        for i in range(2):
            assert len(set(top5["int8"][i]) & set(top5["fp32"][i])) >= 4, top5


def test_int8_build_is_cached_and_reproducible(int8_cache_dir: Path, onnx_encoder: OnnxEncoder, tmp_path: Path) -> None:
    path = _int8_file(int8_cache_dir, onnx_encoder).path
    assert path is not None and path.is_file() and path.name.endswith("-int8-q1.onnx")
    mtime = path.stat().st_mtime_ns
    OnnxEncoder.load(cache_dir=int8_cache_dir, precision="int8")
    assert path.stat().st_mtime_ns == mtime
    assert not [p for p in int8_cache_dir.iterdir() if p.name.startswith(".")], "a temporary file was left behind"
    other = OnnxEncoder.load(cache_dir=_with_float32_file(tmp_path, onnx_encoder), precision="int8")  # quantized again elsewhere
    assert other.path is not None
    assert int8_cache_path(tmp_path / path.name.replace("-int8-q1", "")).read_bytes() == path.read_bytes()


def test_a_process_holding_one_cpu_encodes_the_same_on_one_thread(cache_dir: Path, onnx_encoder: OnnxEncoder, frames: np.ndarray) -> None:
    set_session_threads(1)
    try:
        single = OnnxEncoder.load(cache_dir=cache_dir)
    finally:
        set_session_threads(ENCODER_THREADS)
    assert single.session.get_session_options().intra_op_num_threads == 1
    assert onnx_encoder.session.get_session_options().intra_op_num_threads == ENCODER_THREADS
    a, b = single.encode(frames), onnx_encoder.encode(frames)
    assert all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("pooled", "c3", "c4", "c5"))
    with pytest.raises(ValueError, match="at least 1"):
        set_session_threads(0)


def test_precision_is_checked_and_named(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(EncoderError, match=r"precision='fp16': expected one of fp32, int8"):
        load_encoder(precision="fp16")  # type: ignore[arg-type]
    monkeypatch.setenv("TNG_ENCODER_PRECISION", "int4")
    with pytest.raises(EncoderError, match=r"TNG_ENCODER_PRECISION='int4'"):
        load_encoder()
    monkeypatch.setenv("TNG_ENCODER_PRECISION", "fp32")
    assert load_encoder("torch").id == "efficientnet-lite0-imagenet@120x160"
    with pytest.raises(EncoderError, match=r"backend='torch' runs the float32 network only, precision='int8'"):
        load_encoder("torch", precision="int8")
    monkeypatch.setenv("TNG_ENCODER_PRECISION", "int8")
    with pytest.raises(EncoderError, match=r"TNG_ENCODER_PRECISION='int8'; use precision 'fp32'"):
        load_encoder("torch")
    monkeypatch.delenv("TNG_ENCODER_PRECISION")
    assert load_encoder("torch").id == "efficientnet-lite0-imagenet@120x160"  # the default: float32 there


def test_shapes_at_camera_size(encoder: OnnxEncoder | TorchEncoder, frames: np.ndarray) -> None:
    out = encoder.encode(frames)
    assert isinstance(out, EncoderOutput)
    expected = {"pooled": (4, 1280), "c3": (4, 40, 15, 20), "c4": (4, 112, 8, 10), "c5": (4, 320, 4, 5)}
    assert {k: getattr(out, k).shape for k in FIELDS} == expected
    assert {k: (4, *v) for k, v in feature_shapes((120, 160)).items()} == expected
    assert all(getattr(out, k).dtype == np.float32 for k in FIELDS)
    assert encoder.input_size == (120, 160)
    assert (out.pooled >= 0).all() and (out.pooled <= 6).all()  # mean of ReLU6 activations


def test_encode_pooled_equals_encode(encoder: OnnxEncoder | TorchEncoder, frames: np.ndarray) -> None:
    np.testing.assert_array_equal(encoder.encode_pooled(frames), encoder.encode(frames).pooled)


def test_other_image_sizes_are_resized_with_inter_area(encoder: OnnxEncoder | TorchEncoder, frames: np.ndarray) -> None:
    big = np.stack([cv2.resize(f, (320, 240), interpolation=cv2.INTER_LINEAR) for f in frames[:2]])
    expected = encoder.encode(np.stack([cv2.resize(f, (160, 120), interpolation=cv2.INTER_AREA) for f in big]))
    out = encoder.encode(big)
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(out, name), getattr(expected, name), err_msg=name)
    assert encoder.encode_pooled(big[:, :, ::-1]).shape == (2, 1280)  # a mirrored view (not contiguous) is fine too


def test_large_batches_are_chunked_with_the_same_result(torch_encoder: TorchEncoder, frames: np.ndarray) -> None:
    chunked = TorchEncoder(torch_encoder.network, batch_size=3)
    np.testing.assert_allclose(chunked.encode_pooled(frames), torch_encoder.encode_pooled(frames), rtol=1e-5, atol=1e-6)


def test_empty_batch_gives_empty_outputs(encoder: OnnxEncoder | TorchEncoder) -> None:
    out = encoder.encode(np.zeros((0, 120, 160, 3), np.uint8))
    assert out.c4.shape == (0, 112, 8, 10) and out.pooled.shape == (0, 1280)


def test_encoder_is_frozen(torch_encoder: TorchEncoder) -> None:
    net = torch_encoder.network
    assert not any(p.requires_grad for p in net.parameters())
    assert not any(m.training for m in net.modules())


def test_encoder_is_deterministic(encoder: OnnxEncoder | TorchEncoder, frames: np.ndarray) -> None:
    first, second = encoder.encode(frames), encoder.encode(frames.copy())
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(first, name), getattr(second, name), err_msg=name)


@pytest.mark.parametrize(
    ("images", "named"),
    [
        (np.zeros((1, 120, 160, 3), np.float32), ["float32", "(1, 120, 160, 3)", "uint8"]),
        (np.zeros((2, 120, 160, 4), np.uint8), ["(2, 120, 160, 4)", "(N, H, W, 3)"]),
        (np.zeros((120, 160, 3), np.uint8), ["(120, 160, 3)", "images[None]"]),
    ],
    ids=["float-image", "four-channels", "no-batch-axis"],
)
def test_bad_images_name_the_shape_and_dtype(encoder: OnnxEncoder | TorchEncoder, images: np.ndarray, named: list[str]) -> None:
    with pytest.raises(EncoderError) as err:
        encoder.encode(images)
    assert isinstance(err.value, TngError)
    for text in named:
        assert text in str(err.value)


def test_onnx_cache_is_reused_and_written_atomically(onnx_encoder: OnnxEncoder, cache_dir: Path, frames: np.ndarray) -> None:
    path = onnx_encoder.path
    assert path is not None and path == onnx_cache_path(cache_dir, default_weights_path(), (120, 160))
    assert "120x160" in path.name and path.suffix == ".onnx"
    mtime = path.stat().st_mtime_ns
    again = OnnxEncoder.load(cache_dir=cache_dir)
    assert again.path == path and path.stat().st_mtime_ns == mtime
    assert sorted(p.name for p in cache_dir.iterdir()) == [path.name]  # no temporary file left behind
    np.testing.assert_array_equal(again.encode_pooled(frames[:1]), onnx_encoder.encode_pooled(frames[:1]))


def test_failed_export_leaves_no_file_and_auto_falls_back_to_torch(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    def half_written_export(model: object, args: object, f: str, *a: object, **kw: object) -> None:
        Path(f).write_bytes(b"\x08\x07 half an onnx file")
        raise RuntimeError("simulated exporter crash")

    monkeypatch.setattr(torch.onnx, "export", half_written_export)
    with pytest.raises(EncoderError, match="simulated exporter crash"):
        load_encoder("onnx", cache_dir=tmp_path)
    assert list(tmp_path.iterdir()) == []
    with caplog.at_level(logging.WARNING, logger="tng_studio.learning.encoder"):
        encoder = load_encoder("auto", cache_dir=tmp_path)
    assert isinstance(encoder, TorchEncoder)
    assert "using eager torch" in caplog.text and "simulated exporter crash" in caplog.text
    assert list(tmp_path.iterdir()) == []


def test_damaged_cache_file_is_rebuilt(tmp_path: Path, onnx_encoder: OnnxEncoder, frames: np.ndarray) -> None:
    path = onnx_cache_path(tmp_path, default_weights_path(), (120, 160))
    path.write_bytes(b"not an onnx model")
    rebuilt = OnnxEncoder.load(cache_dir=tmp_path)
    assert path.stat().st_size > 1_000_000
    np.testing.assert_array_equal(rebuilt.encode_pooled(frames[:1]), onnx_encoder.encode_pooled(frames[:1]))


def test_missing_or_corrupt_weights_name_the_path_and_the_fix(tmp_path: Path) -> None:
    missing = tmp_path / "absent.pth"
    with pytest.raises(EncoderError, match="not found") as err:
        load_network(missing)
    assert str(missing) in str(err.value) and "pip install" in str(err.value)
    corrupt = tmp_path / "corrupt.pth"
    corrupt.write_bytes(b"definitely not a state dict")
    with pytest.raises(EncoderError, match="cannot load") as err:
        load_network(corrupt)
    assert str(corrupt) in str(err.value) and "pip install" in str(err.value)


def test_unknown_backend_is_refused() -> None:
    with pytest.raises(EncoderError, match="'tpu'"):
        load_encoder("tpu")  # type: ignore[arg-type]


def test_default_cache_dir_follows_xdg(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert default_cache_dir() == tmp_path / "tng-studio"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert default_cache_dir() == Path.home() / ".cache" / "tng-studio"
