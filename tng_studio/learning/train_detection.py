"""The detection-controller training job (and its DAgger loop).

``job_detection(ctx)`` parameters: ``trajectory`` (name, required), ``config`` (a dict of
:class:`~tng_studio.learning.detection.DetectionConfig` settings, optional), ``control`` (a dict of
:class:`~tng_studio.learning.detection.ControlConfig` settings to publish, optional), ``augment``
(default true), ``sim_views`` (default true: simulator offset views of the training frames) and
``backend`` (``auto`` | ``onnx`` | ``torch``). It caches the c3–c5 maps of the trajectory's passes,
trains on every pass but the held-out one (the last taught pass), evaluates on the held-out pass and
publishes a ``detection`` model; it returns the model's id.

Run it from a terminal, printing its times and held-out metrics, with
``python -m tng_studio.learning.train_detection --project demo --trajectory T1`` (figures in
docs/results/performance.md).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from dataclasses import asdict
from typing import Any, Literal

from tng_studio.errors import TngError
from tng_studio.jobs import JobContext
from tng_studio.learning.detection import (
    KIND,
    ControlConfig,
    DetectionConfig,
    detection_metrics,
    model_payload,
    train_detection,
)
from tng_studio.learning.detection.maps import cache_map_views, cache_maps, map_data, straight_speed
from tng_studio.learning.features import data_hash, split_passes
from tng_studio.learning.heads import Progress, TrainingError
from tng_studio.learning.models import ModelError, project_id, publish
from tng_studio.learning.onnx_detector import compile_detector
from tng_studio.store import ProjectStore, Trajectory

_BACKENDS = ("auto", "onnx", "torch")


def _trajectory(ctx: JobContext, job: str) -> Trajectory:
    name = ctx.params.get("trajectory")
    if not name or not isinstance(name, str):
        raise TrainingError(f"{job} job: give the trajectory to train (params.trajectory, a name such as 'T1'), got {name!r}")
    return ctx.store.trajectory(name)


def _dict_param(ctx: JobContext, key: str) -> dict[str, Any]:
    value = ctx.params.get(key) or {}
    if not isinstance(value, dict):
        raise TrainingError(f"detection job: params.{key} must be a dict of settings, got {type(value).__name__} {value!r}")
    return value


def job_detection(ctx: JobContext) -> int | None:
    """Train, evaluate and publish one trajectory's detection controller; returns the model id."""
    store = ctx.store
    t = _trajectory(ctx, KIND)
    backend = ctx.params.get("backend", "auto")
    if backend not in _BACKENDS:
        raise TrainingError(f"detection job: params.backend={backend!r}; expected one of {', '.join(_BACKENDS)}")
    cfg = DetectionConfig.from_dict(_dict_param(ctx, "config"))
    control_overrides = _dict_param(ctx, "control")
    try:
        ControlConfig.from_dict(control_overrides)  # fail before the long part
    except ModelError as e:
        raise TrainingError(f"detection job: params.control: {e}") from e
    split = split_passes(store)
    train_passes = split.train[t.id]
    if not train_passes:
        raise TrainingError(f"trajectory {t.name!r} has no complete pass to train on; record one first")
    held = split.held_out[t.id]

    from tng_studio.learning.encoder import load_encoder

    encoder = load_encoder(backend)
    ctx.log(f"encoder {encoder.id} ({encoder.backend})")
    input_size = (int(encoder.input_size[0]), int(encoder.input_size[1]))
    stats = cache_maps(store, encoder, train_passes, progress=lambda f, m: ctx.progress(0.12 * f))
    # The held-out pass is for evaluation only: no augmented copies.
    held_stats = cache_maps(store, encoder, [held] if held else [], augment=False, progress=lambda f, m: ctx.progress(0.12 + 0.03 * f))
    for what, st in (("training", stats), ("held-out", held_stats)):
        ctx.log(f"maps of {what} passes: cached {st.cached} of {st.passes}, {st.images} images in {st.seconds:.1f} s")
    views_seconds = 0.0
    if ctx.params.get("sim_views", True):
        views = cache_map_views(store, encoder, train_passes, progress=lambda f, m: ctx.progress(0.15 + 0.1 * f))
        views_seconds = views.seconds
        if views.cached:
            ctx.log(f"offset views: {views.images} rendered, labelled and encoded for {views.cached} passes in {views.seconds:.1f} s")
    data = map_data(store, encoder.id, train_passes, augment=bool(ctx.params.get("augment", True)))
    ctx.log(f"training on {len(data)} samples ({len(train_passes)} passes{', augmented' if ctx.params.get('augment', True) else ''})")

    def report(p: Progress) -> None:
        ctx.progress(0.25 + 0.7 * p.fraction, p.epoch, p.loss)

    detector, history = train_detection(data, cfg, input_size, report)
    started = time.perf_counter()
    detector.runtime = compile_detector(detector, f"{t.name} detector", quantize_on={n: getattr(data, n) for n in ("c3", "c4", "c5")})
    del data  # hundreds of MB of maps
    if detector.runtime is not None:
        ctx.log(f"onnxruntime {detector.runtime.precision} graph built in {time.perf_counter() - started:.1f} s")
        if detector.runtime.agreement is not None:
            ctx.log(f"int8 check: {detector.runtime.agreement.describe()}")
        if detector.runtime.int8_refusal:
            ctx.log(detector.runtime.int8_refusal)
    frames = [f for p in train_passes for f in store.frames(p.id)]
    control = ControlConfig.from_dict({"speed": round(straight_speed(frames), 3), **control_overrides})
    metrics: dict[str, Any] = {
        "train_loss": history.loss[-1],
        "train_cls_loss": history.cls_loss[-1],
        "train_box_loss": history.box_loss[-1],
        "seconds": history.seconds,
        "maps_seconds": stats.seconds + held_stats.seconds,
        "views_seconds": views_seconds,
    }
    if held:
        held_data = map_data(store, encoder.id, [held], augment=False)
        # Measured on the graph that will drive (int8 when built), and on the float32 network beside it.
        metrics["held_out"] = detection_metrics(detector, held_data, control.min_confidence)
        metrics["held_out_pass"] = held.number
        if detector.runtime is not None:
            metrics["runtime"] = f"onnxruntime {detector.runtime.precision}"
            if detector.runtime.agreement is not None:
                metrics["int8_check"] = asdict(detector.runtime.agreement)
            runtime, detector.runtime = detector.runtime, None
            metrics["held_out_float32"] = detection_metrics(detector, held_data, control.min_confidence)
            detector.runtime = runtime
    ctx.log(f"metrics {metrics}")
    meta = {
        "encoder": encoder.id,
        "input_size": list(input_size),
        "project_id": project_id(store),
        "trajectory_ids": [t.id],
        "trajectory_names": [t.name],
        "data_hash": data_hash(store, train_passes, repr(cfg.to_dict())),
        "config": cfg.to_dict(),
        "control": control.to_dict(),
        "metrics": metrics,
        "loss_history": history.loss,
        "cls_loss_history": history.cls_loss,
        "box_loss_history": history.box_loss,
    }
    return ctx.commit(publish, KIND, model_payload(detector), meta, t.id, ctx.job.id).id


def job_detection_dagger(ctx: JobContext) -> int | None:
    """DAgger for one trajectory's detection controller (simulator worlds only): the learner drives, the
    expert labels every visited state (and drives while the learner is off the route or unsure), the
    frames are aggregated as ``dagger`` passes, and the detector is retrained. Parameters as
    :func:`job_detection`, plus ``settings`` (a dict of :class:`~tng_studio.learning.dagger.DaggerSettings`)."""
    from tng_studio.learning.dagger import run_dagger

    return run_dagger(ctx, KIND, job_detection)


def summary_line(store: ProjectStore, model_id: int) -> str:
    """One line: where the model came from, how long it trained, how it does on the held-out pass."""
    record = store.model(model_id)
    m = record.metrics
    name = store.trajectory(record.trajectory_id).name if record.trajectory_id is not None else "?"
    line = (
        f"detection {name} ({store.world}): trained in {m['seconds']:.0f} s "
        f"(+ {m['maps_seconds']:.0f} s caching maps, {m.get('views_seconds', 0.0):.0f} s offset views)"
    )
    held = m.get("held_out")
    if not held:
        return line + "; no held-out pass (record a second pass)"
    return line + (
        f"; held-out pass {m['held_out_pass']} ({held['frames']:.0f} frames): IoU {held['iou_mean']:.3f} mean, "
        f"{100 * held['iou_at_least_0_5']:.0f}% >= 0.5, box centre {held['centre_mae_px']:.2f} px, "
        f"w MAE {held['w_mae_rad_s']:.3f} rad/s (always straight: {held['w_mae_straight_rad_s']:.3f}), "
        f"confidence p1 {held['confidence_p1']:.2f}, unsure {100 * held['unsure_fraction']:.1f}%"
    )


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m tng_studio.learning.train_detection --project P --trajectory T [--config JSON] [--backend B]``:
    run the detection job in this process (recorded as a job of the project) and print :func:`summary_line`."""
    import argparse
    import json
    import os
    import time

    from tng_studio.projects import open_project

    parser = argparse.ArgumentParser(prog="python -m tng_studio.learning.train_detection", description=job_detection.__doc__)
    parser.add_argument("--project", required=True)
    parser.add_argument("--trajectory", required=True)
    parser.add_argument("--config", default="{}", help="DetectionConfig settings as JSON, e.g. '{\"epochs\": 4}'")
    parser.add_argument("--backend", default="auto", choices=_BACKENDS)
    parser.add_argument("--drive", action="store_true", help="then drive one lap closed-loop with the new model (simulator routes)")
    args = parser.parse_args(argv)
    try:
        config = json.loads(args.config)
    except json.JSONDecodeError as e:
        print(f"error: --config is not JSON ({e})", file=sys.stderr)
        return 2
    with open_project(args.project) as store:
        job = store.add_job(KIND, {"trajectory": args.trajectory, "config": config, "backend": args.backend})
        store.set_job_status_if(job.id, ["queued"], "running", started=time.time(), pid=os.getpid())
        logs = store.root / "runs" / "jobs"
        logs.mkdir(parents=True, exist_ok=True)
        with open(logs / f"job-{job.id}.log", "a", encoding="utf-8") as log:
            store.update_job(job.id, log=f"runs/jobs/job-{job.id}.log")
            try:
                model_id = job_detection(JobContext(store, store.job(job.id), log))
            except TngError as e:
                store.set_job_status_if(job.id, ["running"], "failed", ended=time.time(), error=f"{type(e).__name__}: {e}")
                print(f"error: {e}", file=sys.stderr)
                return 1
            except BaseException as e:
                store.set_job_status_if(job.id, ["running"], "failed", ended=time.time(), error=f"{type(e).__name__}: {e}")
                raise
        store.set_job_status_if(job.id, ["running"], "done", ended=time.time(), model_id=model_id, progress=1.0)
        assert model_id is not None
        print(summary_line(store, model_id) + f" [load average {os.getloadavg()[0]:.1f}]")
        if args.drive:
            return drive_one_lap(store, model_id, args.backend)
    return 0


def drive_one_lap(store: ProjectStore, model_id: int, backend: Literal["auto", "onnx", "torch"] = "auto") -> int:
    """Drive one lap of the model's trajectory in the project's world with the detection controller, no
    intervention (``controllers.drive_lap``); print the result; 0 if the lap was completed."""
    from sim.sim import Sim
    from sim.world import load_world
    from tng_studio.learning.closed_loop import drive_lap
    from tng_studio.learning.detection import load_detection
    from tng_studio.learning.encoder import load_encoder

    record = store.model(model_id)
    if record.trajectory_id is None:
        raise TrainingError(f"model {model_id} has no trajectory to drive")
    t = store.trajectory(record.trajectory_id)
    encoder = load_encoder(backend)
    controller = load_detection(store, record, encoder.id, (int(encoder.input_size[0]), int(encoder.input_size[1])))
    world = load_world(store.world)
    with Sim(world) as sim:
        result = drive_lap(sim, encoder, controller, world.route(t.route or t.name))
    print(
        f"{t.name} closed loop with the detection controller: {'lap completed' if result.completed else 'lap NOT completed'} — "
        f"{result.progress_m:.1f} of {result.route_length_m:.1f} m in {result.steps} steps, "
        f"offset max {result.max_offset_m:.2f} m / mean {result.mean_offset_m:.2f} m, "
        f"heading error max {result.max_heading_error_deg:.0f} deg, {result.collisions} collision steps"
        + (f"; stopped unsure: {controller.reason}" if controller.unsure else "")
    )
    return 0 if result.completed else 1


if __name__ == "__main__":
    sys.exit(main())
