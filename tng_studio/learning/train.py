"""The training jobs: feature caching, regression controllers and the trajectory classifier.

Each job function takes a :class:`~tng_studio.jobs.JobContext` (store, parameters, progress) and
returns the id of the model it published. Offline metrics come from each trajectory's held-out
pass (its last complete pass), which training never sees.
"""

from __future__ import annotations

from typing import Any

from tng_studio.jobs import JobContext, JobFunction
from tng_studio.learning.features import (
    cache_features,
    classifier_data,
    data_hash,
    regression_data,
    split_passes,
)
from tng_studio.learning.heads import (
    ClassifierConfig,
    CommandScale,
    Progress,
    RegressionConfig,
    TrainingError,
    classifier_metrics,
    config_dict,
    regression_metrics,
    train_classifier,
    train_regression,
)
from tng_studio.learning.models import project_id, publish


def _encoder(ctx: JobContext) -> Any:
    from tng_studio.learning.encoder import load_encoder

    encoder = load_encoder(ctx.params.get("backend", "auto"))
    ctx.log(f"encoder {encoder.id}")
    return encoder


def _scaled(ctx: JobContext, lo: float, hi: float) -> Any:
    def report(p: Progress) -> None:
        ctx.progress(lo + (hi - lo) * p.fraction, p.epoch, p.loss)

    return report


def job_features(ctx: JobContext) -> int | None:
    encoder = _encoder(ctx)
    stats = cache_features(ctx.store, encoder, progress=lambda f, m: ctx.progress(f, message=""))
    ctx.log(f"cached {stats.cached} of {stats.passes} passes: {stats.images} images in {stats.seconds:.1f} s ({stats.images_per_s:.0f}/s)")
    return None


def job_regression(ctx: JobContext) -> int | None:
    store = ctx.store
    name = ctx.params.get("trajectory")
    if not name:
        raise TrainingError("regression job: give the trajectory to train (params.trajectory)")
    t = store.trajectory(name)
    split = split_passes(store)
    train_passes = split.train[t.id]
    if not train_passes:
        raise TrainingError(f"trajectory {t.name!r} has no complete pass to train on; record one first")
    encoder = _encoder(ctx)
    held = split.held_out[t.id]
    cache_features(store, encoder, [*train_passes, *([held] if held else [])], progress=lambda f, m: ctx.progress(0.2 * f))
    scale = CommandScale()
    x, y = regression_data(store, encoder.id, train_passes, scale, augment=ctx.params.get("augment", True))
    cfg = RegressionConfig(**{k: v for k, v in ctx.params.get("config", {}).items()})
    ctx.log(f"training on {len(x)} samples ({len(train_passes)} passes, augmented)")
    model, history = train_regression(x, y, cfg, _scaled(ctx, 0.2, 0.95))
    metrics: dict[str, Any] = {"train_loss": history.loss[-1], "seconds": history.seconds}
    if held:
        hx, hy = regression_data(store, encoder.id, [held], scale, augment=False)
        metrics["held_out"] = regression_metrics(model, hx, hy, scale)
        metrics["held_out_pass"] = held.number
    ctx.log(f"metrics {metrics}")
    meta = {
        "encoder": encoder.id,
        "input_size": list(encoder.input_size),
        "project_id": project_id(store),
        "trajectory_ids": [t.id],
        "trajectory_names": [t.name],
        "data_hash": data_hash(store, train_passes, repr(config_dict(cfg))),
        "config": config_dict(cfg),
        "scale": {"max_v": scale.max_v, "max_w": scale.max_w},
        "metrics": metrics,
        "loss_history": history.loss,
    }
    payload = {"state_dict": model.state_dict(), "config": config_dict(cfg), "in_dim": int(x.shape[1])}
    return publish(store, "regression", payload, meta, trajectory_id=t.id, job_id=ctx.job.id).id


def job_classifier(ctx: JobContext) -> int | None:
    store = ctx.store
    trajectories = store.trajectories()
    if len(trajectories) < 2:
        raise TrainingError("classifier: the project needs at least two trajectories")
    split = split_passes(store)
    missing = [t.name for t in trajectories if not split.train[t.id]]
    if missing:
        raise TrainingError(f"classifier: no complete pass for {', '.join(missing)}; record them first")
    encoder = _encoder(ctx)
    everything = [p for t in trajectories for p in split.train[t.id]]
    everything += [h for t in trajectories if (h := split.held_out[t.id]) is not None]
    cache_features(store, encoder, everything, progress=lambda f, m: ctx.progress(0.3 * f))
    classes = [t.name for t in trajectories]
    x, y = classifier_data(store, encoder.id, [split.train[t.id] for t in trajectories], augment=ctx.params.get("augment", True))
    cfg = ClassifierConfig(**{k: v for k, v in ctx.params.get("config", {}).items()})
    model, history = train_classifier(x, y, classes, cfg, _scaled(ctx, 0.3, 0.95))
    metrics: dict[str, Any] = {"train_loss": history.loss[-1], "seconds": history.seconds}
    held = [[h] if (h := split.held_out[t.id]) is not None else [] for t in trajectories]
    if all(held):
        hx, hy = classifier_data(store, encoder.id, held, augment=False)
        metrics["held_out"] = classifier_metrics(model, hx, hy)
    ctx.log(f"metrics {metrics}")
    all_train = [p for t in trajectories for p in split.train[t.id]]
    meta = {
        "encoder": encoder.id,
        "input_size": list(encoder.input_size),
        "project_id": project_id(store),
        "trajectory_ids": [t.id for t in trajectories],
        "trajectory_names": classes,
        "classes": classes,
        "data_hash": data_hash(store, all_train, repr(config_dict(cfg))),
        "config": config_dict(cfg),
        "metrics": metrics,
        "loss_history": history.loss,
    }
    payload = {"state_dict": model.state_dict(), "config": config_dict(cfg), "classes": classes, "in_dim": int(x.shape[1])}
    return publish(store, "classifier", payload, meta, job_id=ctx.job.id).id


def job_dagger(ctx: JobContext) -> int | None:
    """DAgger iterations for one trajectory's regression controller (simulator worlds only)."""
    from tng_studio.learning.dagger import DaggerSettings, collect

    store = ctx.store
    name = ctx.params.get("trajectory")
    if not name:
        raise TrainingError("dagger job: give the trajectory (params.trajectory)")
    t = store.trajectory(name)
    settings = DaggerSettings(**ctx.params.get("settings", {}))
    current = [m for m in store.models("regression") if m.trajectory_id == t.id]
    model_id = current[-1].id if current else None
    for it in range(settings.iterations):
        if model_id is None:
            model_id = job_regression(ctx)
        assert model_id is not None
        frames, takeovers = collect(ctx, t.name, model_id, settings, it)
        ctx.log(f"dagger iteration {it + 1}: {frames} frames relabelled, expert drove {takeovers} of them")
        ctx.progress((it + 0.5) / settings.iterations, message=f"iteration {it + 1}: {takeovers} take-over steps of {frames}")
        model_id = job_regression(ctx)
    return model_id


JOBS: dict[str, JobFunction] = {
    "dagger": job_dagger,
    "features": job_features,
    "regression": job_regression,
    "classifier": job_classifier,
}
