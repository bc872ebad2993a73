"""The detection controller, as the paper's §2.2 specifies it: a box centred when the robot drives
straight and shifted toward the turn, a RetinaNet-style detector (feature pyramid, focal loss) trained on
the frozen encoder's maps of a real recording, a PID on the box that stops when unsure — and one lap of
the ``loops`` world's L1 driven closed-loop by it."""

from __future__ import annotations

import dataclasses
import hashlib
import re
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from sim.robot import STOP
from sim.sim import Sim
from sim.world import load_world
from tng_studio.jobs import JobContext
from tng_studio.learning.closed_loop import drive_lap
from tng_studio.learning.dagger import DaggerSettings, collect
from tng_studio.learning.detection import (
    DetectionConfig,
    DetectionController,
    detection_metrics,
    focal_loss,
    label_boxes,
    load_detection,
    predict,
    train_detection,
    turn_rate_of_box,
)
from tng_studio.learning.detection.maps import cache_map_views, cache_maps, load_pass_maps, load_pass_views, map_data
from tng_studio.learning.encoder import Encoder, load_encoder
from tng_studio.learning.features import HFOV, SHIFT_GAIN, shift_label, split_passes
from tng_studio.learning.heads import TrainingError
from tng_studio.learning.models import ModelError
from tng_studio.learning.onnx_detector import compile_detector
from tng_studio.learning.train_detection import job_detection
from tng_studio.store import ProjectStore

SIZE = (120, 160)  # (H, W) of the encoder input and the recorded images


# ---- labels ---------------------------------------------------------------------------------------


def test_straight_driving_gives_a_centred_box_of_the_papers_proportions() -> None:
    (box,) = label_boxes([0.0], SIZE, DetectionConfig())
    assert box.tolist() == pytest.approx([24.0, 30.0, 136.0, 90.0])  # 0.7 W × 0.5 H = 112 × 60 px, centred


def test_a_left_turn_shifts_the_box_left_in_proportion_to_the_turn_rate_and_keeps_it_inside() -> None:
    cfg = DetectionConfig()  # full shift (24 px at 160 px: the box touches the edge) at |ω| = 1.5 rad/s
    boxes = label_boxes([0.75, -0.75, 1.5, 3.0, -3.0], SIZE, cfg)
    centres = (boxes[:, 0] + boxes[:, 2]) / 2
    assert centres.tolist() == pytest.approx([68.0, 92.0, 56.0, 56.0, 104.0])  # left turn (ω > 0): left
    assert boxes[:, 0].min() >= 0 and boxes[:, 2].max() <= 160
    assert (boxes[:, 2] - boxes[:, 0]).tolist() == pytest.approx([112.0] * 5)
    assert turn_rate_of_box(centres, 160, cfg).tolist() == pytest.approx([0.75, -0.75, 1.5, 1.5, -1.5])


def test_a_shifted_image_gets_the_box_of_its_corrected_turn_rate() -> None:
    cfg = DetectionConfig()
    # Content moved 12 px right = the camera looks 5.3 degrees left of the expert's heading: steer right.
    corrected = shift_label(0.0, 12, 160)
    assert corrected == pytest.approx(-SHIFT_GAIN * 12 * HFOV / 160)
    (straight,), (shifted,) = label_boxes([0.0], SIZE, cfg), label_boxes([corrected], SIZE, cfg)
    assert (shifted[0] + shifted[2]) / 2 > (straight[0] + straight[2]) / 2  # box to the right: turn right


# ---- the loss -------------------------------------------------------------------------------------


def test_focal_loss_lets_easy_negatives_contribute_little_and_keeps_hard_examples() -> None:
    easy_negatives = torch.full((10_000,), -6.0)  # p = 0.0025 on background anchors
    hard_positive = torch.tensor([-1.0])  # p = 0.27 on the one object anchor
    zeros, ones = torch.zeros(10_000), torch.ones(1)
    ce_neg = torch.nn.functional.binary_cross_entropy_with_logits(easy_negatives, zeros, reduction="sum")
    ce_pos = torch.nn.functional.binary_cross_entropy_with_logits(hard_positive, ones, reduction="sum")
    fl_neg, fl_pos = focal_loss(easy_negatives, zeros).sum(), focal_loss(hard_positive, ones).sum()
    assert ce_neg > 10 * ce_pos  # cross-entropy: the background drowns the object ...
    assert fl_pos > 20 * fl_neg  # ... focal loss: the object dominates
    assert float(fl_neg / ce_neg) < 1e-5  # (1 - α) p² on easy negatives
    assert float(fl_pos / ce_pos) == pytest.approx(0.25 * (1 - torch.sigmoid(hard_positive)) ** 2, rel=1e-5)


# ---- settings and job parameters ------------------------------------------------------------------


def test_bad_settings_name_the_field_and_the_fix() -> None:
    with pytest.raises(TrainingError, match=r"unknown setting\(s\) chanels; valid settings: .*channels"):
        DetectionConfig.from_dict({"chanels": 32})
    with pytest.raises(TrainingError, match=r"box_width=1\.2"):
        DetectionConfig(box_width=1.2)
    with pytest.raises(TrainingError, match=r"momentum=1\.5"):
        DetectionConfig(momentum=1.5)


def test_the_job_refuses_bad_parameters_before_training(tmp_path: Path) -> None:
    with ProjectStore.create(tmp_path / "p", "loops") as store:
        store.add_trajectory("L1", world="loops", route="L1")
        cases: list[tuple[dict[str, Any], str]] = [
            ({}, "params.trajectory"),
            ({"trajectory": "L1", "backend": "cuda"}, "params.backend='cuda'"),
            ({"trajectory": "L1", "config": [1]}, "params.config must be a dict"),
            ({"trajectory": "L1", "config": {"lr": -1}}, "lr=-1"),
            ({"trajectory": "L1", "control": {"min_confidence": 2}}, "min_confidence=2"),
            ({"trajectory": "L1"}, "no complete pass"),
        ]
        for params, message in cases:
            job = store.add_job("detection", params)
            with open(tmp_path / "log.txt", "w") as log, pytest.raises(TrainingError, match=re.escape(message)):
                job_detection(JobContext(store, job, log))


# ---- on a real recording of L1 --------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Trained:
    root: Path
    model_id: int
    encoder: Encoder


@pytest.fixture(scope="module")
def l1(detection_loops: tuple[Path, int]) -> Iterator[Trained]:
    """Three expert passes of L1 in ``loops`` (the shared ``taught_loops`` project, recorded with the
    CLI's ``record``; copied, with its feature cache) and a detection controller trained on the first two
    by the job function (the third is held out): the session's ``detection_loops``."""
    root, model_id = detection_loops
    yield Trained(root, model_id, load_encoder())


def test_training_publishes_held_out_metrics_and_its_settings(l1: Trained) -> None:
    with ProjectStore.open(l1.root) as store:
        record = store.model(l1.model_id)
        assert record.kind == "detection" and record.trajectory_id == store.trajectory("L1").id
        meta = record.meta
        assert meta["encoder"] == l1.encoder.id and meta["input_size"] == list(SIZE) and meta["trajectory_names"] == ["L1"]
        assert meta["config"] == DetectionConfig().to_dict() and len(meta["loss_history"]) == DetectionConfig().epochs
        assert meta["loss_history"][-1] < meta["loss_history"][0]
        held = record.metrics["held_out"]
        assert held["iou_mean"] > 0.9 and held["iou_at_least_0_5"] == 1.0, held
        # As the regression controller (test_closed_loop.py): the demonstrations' human-like noise is not predictable.
        assert held["w_mae_rad_s"] < 0.15 and held["centre_mae_px"] < 2.5, held
        assert held["unsure_fraction"] < 0.01, held
        # The caches are current: a second call encodes nothing.
        split = split_passes(store)
        (train, held_out) = split.train[record.trajectory_id or 0], split.held_out[record.trajectory_id or 0]
        assert held_out is not None and len(train) == 2
        assert cache_maps(store, l1.encoder, train).cached == 0 and cache_maps(store, l1.encoder, [held_out], augment=False).cached == 0
        assert cache_map_views(store, l1.encoder, train).cached == 0
        assert load_pass_views(store, l1.encoder.id, train[0].id) is not None
        assert load_pass_views(store, l1.encoder.id, held_out.id) is None  # never trained on


def test_the_shifted_copies_carry_the_corrected_turn_rate(l1: Trained) -> None:
    with ProjectStore.open(l1.root) as store:
        first = store.passes("L1")[0]
        frames = store.frames(first.id)
        data = map_data(store, l1.encoder.id, [first])
        n = len(frames)
        views = load_pass_views(store, l1.encoder.id, first.id)
        assert views is not None and 0.9 * n < len(views.w) <= n
        assert len(data) == 3 * n + len(views.w)  # original, shifted, lighting + dropout, offset views
        w = np.array([f.w for f in frames], np.float32)
        dx = load_pass_maps(store, l1.encoder.id, first.id).shift_dx
        assert np.allclose(data.w[:n], w) and np.allclose(data.w[2 * n : 3 * n], w)
        assert np.allclose(data.w[n : 2 * n], [shift_label(float(a), int(d), 160) for a, d in zip(w, dx, strict=True)], atol=1e-6)
        assert np.all(np.sign(data.w[n : 2 * n] - w) == -np.sign(dx))  # content moved right: turn right
        assert np.allclose(data.w[3 * n :], views.w)  # the expert's commands at the offset poses
        assert np.abs(views.w).mean() > np.abs(w).mean()  # off the route: it steers back


def test_the_detector_overfits_a_small_batch_of_real_frames(l1: Trained) -> None:
    with ProjectStore.open(l1.root) as store:
        data = map_data(store, l1.encoder.id, [store.passes("L1")[0]], augment=False)
    pick = np.argsort(data.w)[np.linspace(0, len(data) - 1, 32).astype(int)]  # the whole range of turns
    small = dataclasses.replace(data, c3=data.c3[pick], c4=data.c4[pick], c5=data.c5[pick], w=data.w[pick])
    cfg = DetectionConfig(epochs=150, batch=16, samples_per_epoch=32, warmup_steps=10)
    detector, history = train_detection(small, cfg, SIZE)
    assert history.loss[-1] < 0.2 * history.loss[0]
    metrics = detection_metrics(detector, small, min_confidence=0.3)
    assert metrics["centre_mae_px"] < 1.0 and metrics["w_mae_rad_s"] < 0.06, metrics
    assert metrics["confidence_min"] > 0.5, metrics


def test_a_loaded_detector_runs_its_published_int8_graph_close_to_torch(l1: Trained) -> None:
    with ProjectStore.open(l1.root) as store:
        record = store.model(l1.model_id)
        fast = load_detection(store, record, l1.encoder.id, SIZE)
        slow = load_detection(store, record, l1.encoder.id, SIZE, runtime=False)
        held = split_passes(store).held_out[record.trajectory_id or 0]
        assert held is not None
        data = map_data(store, l1.encoder.id, [held], augment=False)
    runtime = fast.detector.runtime
    assert runtime is not None and slow.detector.runtime is None
    # The job checked its int8 graph against float32 on this CPU and published it only if it agreed.
    agreement = runtime.agreement
    assert agreement is not None and agreement.here() and agreement.n == len(runtime.check_feeds) > 0
    m = record.metrics
    assert m["runtime"] == f"onnxruntime {runtime.precision}" and m["int8_check"]["mean"] == pytest.approx(agreement.mean)
    assert runtime.precision == ("int8" if agreement.ok else "fp32"), agreement
    boxes, conf = fast.detector.detect(data.c3, data.c4, data.c5)
    want_boxes, want_conf = slow.detector.detect(data.c3, data.c4, data.c5)
    # Measured on L1's held-out pass with int8: box centres 0.3-0.5 px apart on average (of 160 px).
    centre = np.abs((boxes[:, 0] + boxes[:, 2]) - (want_boxes[:, 0] + want_boxes[:, 2])) / 2
    assert centre.mean() < 1.0 and np.percentile(centre, 95) < 3.0, (centre.mean(), np.percentile(centre, 95))
    assert np.abs(conf - want_conf).max() < 0.05
    # The job measured both; the graph that drives does about as well offline as float32.
    assert abs(m["held_out"]["w_mae_rad_s"] - m["held_out_float32"]["w_mae_rad_s"]) < 0.02, m
    assert abs(m["held_out"]["iou_mean"] - m["held_out_float32"]["iou_mean"]) < 0.01, m


def test_a_detector_checked_on_another_kind_of_cpu_is_checked_again_here(l1: Trained, tmp_path: Path) -> None:
    with ProjectStore.open(l1.root) as store:
        record = store.model(l1.model_id)
        data = torch.load(store.root / record.path, weights_only=True)
        here = data["runtime_check"]["cpu"]
        data["runtime_check"]["cpu"] = "Some CPU; VNNI" if "no VNNI" in here else "Some CPU; no VNNI"
        moved = store.root / "models" / "moved.pt"
        torch.save(data, moved)
        meta = {**record.meta, "sha256": hashlib.sha256(moved.read_bytes()).hexdigest()}
        carried = dataclasses.replace(record, path="models/moved.pt", meta=meta)
        runtime = load_detection(store, carried, l1.encoder.id, SIZE).detector.runtime
    assert runtime is not None and runtime.agreement is not None
    assert runtime.agreement.cpu == here and runtime.agreement.here()  # measured again, on this CPU
    assert runtime.precision == ("int8" if runtime.agreement.ok else "fp32")


def test_the_float32_inference_graph_equals_the_torch_detector(l1: Trained) -> None:
    """Folded normalisation, merged subnets and one output: the same function (a detector published
    without an int8 graph runs on it)."""
    with ProjectStore.open(l1.root) as store:
        record = store.model(l1.model_id)
        detector = load_detection(store, record, l1.encoder.id, SIZE, runtime=False).detector
        data = map_data(store, l1.encoder.id, [store.passes("L1")[0]], augment=False)
    runtime = compile_detector(detector, "test detector")
    assert runtime is not None and runtime.precision == "fp32"
    n = min(len(data), 64)
    logits, deltas = runtime.run(data.c3[:n], data.c4[:n], data.c5[:n])
    with torch.no_grad():
        want_logits, want_deltas = detector(*(torch.from_numpy(np.asarray(x[:n], np.float32)) for x in (data.c3, data.c4, data.c5)))
    np.testing.assert_allclose(logits, want_logits.numpy(), rtol=0, atol=1e-4)
    np.testing.assert_allclose(deltas, want_deltas.numpy(), rtol=0, atol=1e-4)


def test_a_published_model_loads_only_where_it_fits(l1: Trained) -> None:
    with ProjectStore.open(l1.root) as store:
        record = store.model(l1.model_id)
        controller = load_detection(store, record, l1.encoder.id, SIZE)
        held = split_passes(store).held_out[record.trajectory_id or 0]
        assert held is not None
        again = detection_metrics(controller.detector, map_data(store, l1.encoder.id, [held], augment=False), 0.3)
        assert again["w_mae_rad_s"] == pytest.approx(record.metrics["held_out"]["w_mae_rad_s"], rel=1e-5)
        with pytest.raises(ModelError, match=rf"trained on encoder '{re.escape(l1.encoder.id)}'.*resnet.*retrain"):
            load_detection(store, record, "resnet18@120x160", SIZE)
        with pytest.raises(ModelError, match=r"expects input \[120, 160\]"):
            load_detection(store, record, l1.encoder.id, (240, 320))
        with pytest.raises(ModelError, match="is a regression model, not a detection model"):
            load_detection(store, dataclasses.replace(record, kind="regression"), l1.encoder.id, SIZE)
        corrupt = store.root / "models" / "corrupt.pt"
        corrupt.write_bytes((store.root / record.path).read_bytes()[:-100])
        with pytest.raises(ModelError, match="corrupt"):
            load_detection(store, dataclasses.replace(record, path="models/corrupt.pt"), l1.encoder.id, SIZE)
        with pytest.raises(ModelError, match=r"min_confidence=1\.5"):
            load_detection(store, record, l1.encoder.id, SIZE, control={"min_confidence": 1.5})


def test_below_the_confidence_threshold_the_robot_stops_and_says_why(l1: Trained) -> None:
    with ProjectStore.open(l1.root) as store:
        record = store.model(l1.model_id)
        frame = store.load_image(store.frames(store.passes("L1")[-1].id)[100].image)
        sure = load_detection(store, record, l1.encoder.id, SIZE)
        command = sure.act(l1.encoder.encode(frame[None]))
        assert not sure.unsure and command.v > 0.2 and sure.reason == ""
        assert sure.last is not None and sure.last.confidence >= 0.3 and sure.last.to_dict()["v"] == command.v
        # The same frame, with a threshold above the detector's confidence in it.
        strict: DetectionController = load_detection(store, record, l1.encoder.id, SIZE, control={"min_confidence": 0.9999999})
        assert strict.act(l1.encoder.encode(frame[None])) == STOP
        assert strict.unsure and strict.last is not None and strict.last.unsure
        assert "confidence" in strict.reason and "threshold 1.00" in strict.reason and "stopped" in strict.reason
        assert strict.last.box == pytest.approx(sure.last.box)  # still there for the UI to draw
        with pytest.raises(ModelError, match="got 2 frames"):
            sure.act(l1.encoder.encode(np.stack([frame, frame])))


def test_the_detection_controller_drives_a_lap_of_L1_closed_loop(l1: Trained) -> None:
    with ProjectStore.open(l1.root) as store:
        controller = load_detection(store, store.model(l1.model_id), l1.encoder.id, SIZE)
    world = load_world("loops")
    with Sim(world) as sim:
        result = drive_lap(sim, l1.encoder, controller, world.route("L1"), seed=0)
    assert result.completed and result.collisions == 0, result
    assert not controller.unsure


def test_dagger_collects_with_the_detection_controller_as_the_learner(l1: Trained, tmp_path: Path) -> None:
    root = tmp_path / "l1"
    shutil.copytree(l1.root, root, ignore=shutil.ignore_patterns("cache"))  # DAgger encodes live
    with ProjectStore.open(root) as store, open(tmp_path / "log.txt", "w") as log:
        ctx = JobContext(store, store.add_job("detection_dagger", {"trajectory": "L1"}), log)
        frames, takeovers = collect(ctx, "L1", l1.model_id, DaggerSettings(laps_per_iteration=0.1), iteration=0)
        (dagger,) = [p for p in store.passes() if p.driver == "dagger"]
        assert dagger.status == "complete" and dagger.frame_count == frames > 40 and 0 <= takeovers < frames
        assert dagger in split_passes(store).train[store.trajectory("L1").id]  # aggregated for the next training


def test_predict_gives_one_box_and_confidence_per_frame(l1: Trained) -> None:
    with ProjectStore.open(l1.root) as store:
        controller = load_detection(store, store.model(l1.model_id), l1.encoder.id, SIZE)
        data = map_data(store, l1.encoder.id, [store.passes("L1")[0]], augment=False)
    boxes, conf = predict(controller.detector, data)
    assert boxes.shape == (len(data), 4) and conf.shape == (len(data),)
    assert ((conf >= 0) & (conf <= 1)).all()
