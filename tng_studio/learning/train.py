"""The training jobs: feature caching, regression controllers and the trajectory classifier.

Each job function takes a :class:`~tng_studio.jobs.JobContext` (store, parameters, progress) and
returns the id of the model it published, through :meth:`~tng_studio.jobs.JobContext.commit` (the
process that writes the project publishes it, wherever the job ran). Offline metrics come from each trajectory's held-out
pass (its last complete pass), which training never sees.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tng_studio.jobs import JobContext, JobFunction
from tng_studio.learning.features import (
    cache_features,
    classifier_data,
    data_hash,
    load_pass_features,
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


def _trajectory_param(ctx: JobContext, job: str) -> Any:
    name = ctx.params.get("trajectory")
    if not name:
        raise TrainingError(f"{job} job: give the trajectory to train (params.trajectory)")
    return ctx.store.trajectory(name)


def _scaled(ctx: JobContext, lo: float, hi: float) -> Any:
    def report(p: Progress) -> None:
        ctx.progress(lo + (hi - lo) * p.fraction, p.epoch, p.loss)

    return report


def _cache_views(ctx: JobContext, encoder: Any, passes: list[Any], lo: float, hi: float) -> None:
    """The simulator's offset views of the training passes (``params.sim_views``, default on)."""
    if not ctx.params.get("sim_views", True):
        return
    from tng_studio.learning.sim_views import cache_views

    stats = cache_views(ctx.store, encoder, passes, progress=lambda f: ctx.progress(lo + (hi - lo) * f))
    if stats.cached:
        ctx.log(f"offset views: {stats.images} rendered, labelled and encoded for {stats.cached} passes in {stats.seconds:.1f} s")


def _changes(ctx: JobContext) -> tuple[str, ...]:
    """The changes a controller is trained under (``params.changes``; none without the simulator's views)."""
    from tng_studio.learning.changed_views import DEFAULT_CHANGES, check_changes

    if not ctx.params.get("sim_views", True):
        return ()
    return check_changes(ctx.params.get("changes", DEFAULT_CHANGES))


def _cache_changed_views(ctx: JobContext, encoder: Any, passes: list[Any], changes: tuple[str, ...], lo: float, hi: float) -> None:
    """Each training pass seen in changed copies of its building (``params.changes``)."""
    if not changes:
        return
    from tng_studio.learning.changed_views import cache_changed_views

    stats = cache_changed_views(ctx.store, encoder, passes, changes, progress=lambda f: ctx.progress(lo + (hi - lo) * f))
    if stats.cached:
        ctx.log(f"changed views ({', '.join(changes)}): {stats.images} rendered for {stats.cached} passes in {stats.seconds:.1f} s")


def job_features(ctx: JobContext) -> int | None:
    encoder = _encoder(ctx)
    stats = cache_features(ctx.store, encoder, progress=lambda f, m: ctx.progress(f, message=""))
    ctx.log(f"cached {stats.cached} of {stats.passes} passes: {stats.images} images in {stats.seconds:.1f} s ({stats.images_per_s:.0f}/s)")
    return None


def job_regression(ctx: JobContext) -> int | None:
    store = ctx.store
    t = _trajectory_param(ctx, "regression")
    split = split_passes(store)
    train_passes = split.train[t.id]
    if not train_passes:
        raise TrainingError(f"trajectory {t.name!r} has no complete pass to train on; record one first")
    encoder = _encoder(ctx)
    held = split.held_out[t.id]
    cache_features(store, encoder, [*train_passes, *([held] if held else [])], progress=lambda f, m: ctx.progress(0.15 * f))
    changes = _changes(ctx)
    _cache_views(ctx, encoder, train_passes, 0.15, 0.22 if changes else 0.25)
    _cache_changed_views(ctx, encoder, train_passes, changes, 0.22, 0.25)
    scale = CommandScale()

    def changed(p: Any) -> Any:
        from tng_studio.learning.changed_views import load_changed_views

        return load_changed_views(store, encoder.id, p.id, changes)

    augment = ctx.params.get("augment", True)
    x, y = regression_data(store, encoder.id, train_passes, scale, augment=augment, more_views=changed if changes else None)
    cfg = RegressionConfig(**{k: v for k, v in ctx.params.get("config", {}).items()})
    ctx.log(f"training on {len(x)} samples ({len(train_passes)} passes, augmented)")
    model, history = train_regression(x, y, cfg, _scaled(ctx, 0.25, 0.95))
    metrics: dict[str, Any] = {"train_loss": history.loss[-1], "seconds": history.seconds, "precision": history.precision}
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
        "data_hash": data_hash(store, train_passes, repr(config_dict(cfg)) + (f":changes={','.join(changes)}" if changes else "")),
        "config": config_dict(cfg),
        "input": "columns",  # what the head reads (learning.controllers.regression_input)
        "scale": {"max_v": scale.max_v, "max_w": scale.max_w},
        "metrics": metrics,
        "loss_history": history.loss,
        "changes": list(changes),  # the changes of the building it was trained under (learning.changed_views)
    }
    payload = {"state_dict": model.state_dict(), "config": config_dict(cfg), "in_dim": int(x.shape[1])}
    return ctx.commit(publish, "regression", payload, meta, t.id, ctx.job.id).id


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
    metrics: dict[str, Any] = {"train_loss": history.loss[-1], "seconds": history.seconds, "precision": history.precision}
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
    return ctx.commit(publish, "classifier", payload, meta, None, ctx.job.id).id


def job_dagger(ctx: JobContext) -> int | None:
    """DAgger iterations for one trajectory's regression controller (simulator worlds only)."""
    from tng_studio.learning.dagger import run_dagger

    return run_dagger(ctx, "regression", job_regression)


NEAR_M = 0.6  # odometry metres around a snapshot that show the same place (calibration positives)
AWAY_M = 4.0  # further than this from every location of an edge: elsewhere (negatives, false fires)
CONFIRM_FRAMES = 2  # consecutive frames that must fire to recognise an edge (see recogniser.Confirmation)
FOUND_M = 2.5  # a held-out fire within this of an edge's location finds it (odometry drifts between passes)


def _pooled(store: Any, encoder: Any, pass_id: int, frames: list[Any], images: list[np.ndarray] | None = None) -> np.ndarray:
    """Pooled encoder features of ``frames`` of one pass: from the feature cache when it holds them,
    else encoded now from ``images`` (the frames' images, when the caller has them loaded) — the
    recogniser job does not need the cache, only uses it."""
    if not frames:
        return np.zeros((0, 0), np.float32)
    try:
        cached = load_pass_features(store, encoder.id, pass_id)
    except TrainingError:
        cached = None
    if cached is not None:
        index = {int(f): i for i, f in enumerate(cached.frame_ids)}
        if all(f.id in index for f in frames):
            return np.asarray(cached.pooled[[index[f.id] for f in frames]])
    loaded = images if images is not None else [store.load_image(f.image) for f in frames]
    return np.asarray(encoder.encode_pooled(np.stack(loaded)))


def _snapshot_images(ctx: JobContext, edge_snaps: list[Any]) -> tuple[list[str], list[np.ndarray]]:
    """The edge's snapshot images that show enough to match (paths, RGB images): one of a blank
    wall at a corner, with fewer keypoints than a recogniser needs, is left out."""
    from tng_studio.learning.recogniser import RecogniserSettings, describe

    floor = RecogniserSettings().min_inliers
    paths, images = [], []
    for path in (i.image for s in edge_snaps for i in s.images):
        image = ctx.store.load_image(path)
        if describe(image).count >= floor:
            paths.append(path)
            images.append(image)
        else:
            ctx.log(f"snapshot image {path}: fewer than {floor} keypoints, left out")
    return paths, images


def _edge_recogniser(
    ctx: JobContext, encoder: Any, edge_snaps: list[Any], source_passes: list[Any], snapshots: tuple[list[str], list[np.ndarray]]
) -> tuple[Any, list[float]]:
    """Calibrate one edge's recogniser from its usable snapshot images (:func:`_snapshot_images`)
    and the source trajectory's frames, with its feature gate (place_gate) on the same frames'
    pooled encoder features."""
    from tng_studio.learning.place_gate import calibrate_gate
    from tng_studio.learning.recogniser import calibrate

    store = ctx.store
    snapshot_paths, snapshot_images = snapshots
    marked = _marked_passes(edge_snaps, source_passes)
    own = set(marked[0][2]) if marked else set()
    positives, negatives, pos_f, neg_f = [], [], [], []
    for p, marks, _ in marked:
        pos_here, neg_here = [], []
        for k, f in enumerate(store.frames(p.id)):
            gap = min(abs(f.odom_distance - m) for m in marks)
            if gap <= NEAR_M and f.id not in own:
                pos_here.append(f)
            elif gap > AWAY_M and k % 2 == 0:
                neg_here.append(f)
        pos_images = [store.load_image(f.image) for f in pos_here]
        neg_images = [store.load_image(f.image) for f in neg_here]
        positives += pos_images
        negatives += neg_images
        pos_f.append(_pooled(store, encoder, p.id, pos_here, pos_images))
        neg_f.append(_pooled(store, encoder, p.id, neg_here, neg_images))
    locations = sorted({round(s.at_m, 2) for s in edge_snaps if s.pass_id is not None and s.at_m is not None})
    rec = calibrate(snapshot_images, positives, negatives, names=snapshot_paths)
    if rec.calibration is not None:
        kept = np.stack([snapshot_images[i] for i in rec.calibration.kept])
        gate = calibrate_gate(
            encoder.id,
            encoder.encode_pooled(kept),
            np.concatenate([x for x in pos_f if len(x)]),
            np.concatenate([x for x in neg_f if len(x)]),
            fired=np.array(rec.calibration.positive_inliers) >= rec.calibration.min_inliers,
            groups=np.concatenate([np.full(len(x), k) for k, x in enumerate(pos_f)]),
        )
        rec = rec.with_gate(gate)
    return rec, locations


def recogniser_problems(store: Any) -> list[str]:
    """Why the recogniser job would refuse the project's graph, from the store alone (no image is
    read): each edge needs an intersection snapshot on a pass that is not its source's held-out
    one, and on those passes frames to calibrate on — some within ``NEAR_M`` of a mark (the place
    on other frames) and some further than ``AWAY_M`` from every mark (elsewhere). Each problem
    names the edge and the fix; empty when the job can train."""
    split = split_passes(store)
    names = {t.id: t.name for t in store.trajectories()}
    edges = store.edges()
    if not edges:
        return ["the graph has no edges: mark an intersection while recording a pass where two trajectories meet"]
    problems = []
    for e in edges:
        label, src, dst = f"{names[e.src]}->{names[e.dst]}", names[e.src], names[e.dst]
        snaps = store.snapshots(kind="intersection", edge=(e.src, e.dst))
        if not snaps:
            problems.append(f"edge {label} has no intersection snapshot: mark it while recording {src}, or remove the edge (Graph tab)")
            continue
        held = split.held_out[e.src]
        if held is not None and all(sn.pass_id == held.id for sn in snaps):
            problems.append(
                f"edge {label}: its snapshots are all on {src}'s held-out pass (pass {held.number}, the last one, kept "
                f"for evaluation), so there is nothing to calibrate on; record another pass of {src} and mark the "
                f"intersection toward {dst} on it"
            )
            continue
        positives = negatives = 0
        for p, marks, own in _marked_passes(snaps, split.train[e.src]):
            near = " OR ".join(["ABS(odom_distance - ?) <= ?"] * len(marks))
            far = " AND ".join(["ABS(odom_distance - ?) > ?"] * len(marks))
            skip = f" AND id NOT IN ({', '.join('?' * len(own))})" if own else ""
            positives += store.db.execute(
                f"SELECT COUNT(*) FROM frames WHERE pass_id = ? AND ({near}){skip}", [p.id, *_pairs(marks, NEAR_M), *own]
            ).fetchone()[0]
            # Every other frame elsewhere is a negative (as _edge_recogniser takes them: seq counts from 0).
            negatives += store.db.execute(
                f"SELECT COUNT(*) FROM frames WHERE pass_id = ? AND seq % 2 = 0 AND {far}", [p.id, *_pairs(marks, AWAY_M)]
            ).fetchone()[0]
        if not positives or not negatives:
            what = "of the place around the mark" if not positives else f"more than {AWAY_M:g} m from the mark (of elsewhere)"
            problems.append(
                f"edge {label}: {src}'s marked passes have no frame {what} to calibrate its recogniser on; "
                f"record a longer pass of {src} that drives at least {AWAY_M:g} m before or after the place, and mark it there"
            )
    return problems


def _pairs(marks: list[float], limit: float) -> list[float]:
    return [x for m in marks for x in (m, limit)]


def _marked_passes(edge_snaps: list[Any], source_passes: list[Any]) -> list[tuple[Any, list[float], list[int]]]:
    """(pass, marks on it in odometry metres, the snapshots' own frame ids) for each training pass
    of the source that carries one of the edge's snapshots: what its recogniser calibrates on."""
    at_by_pass: dict[int, list[float]] = {}
    for s in edge_snaps:
        if s.pass_id is not None and s.at_m is not None:
            at_by_pass.setdefault(s.pass_id, []).append(s.at_m)
    own = sorted({i.frame_id for s in edge_snaps for i in s.images if i.frame_id is not None})
    return [(p, at_by_pass[p.id], own) for p in source_passes if at_by_pass.get(p.id)]


def job_recogniser(ctx: JobContext) -> int | None:
    """Intersection recognisers h_ij for every edge, calibrated from the recording and evaluated on
    each trajectory's held-out pass (images and odometry only). Every edge is checked before any
    work starts (:func:`recogniser_problems`); goal recognisers are calibrated when a goal is chosen
    (``navigation.bundle``)."""
    from tng_studio.learning.recogniser import Confirmation, RecogniserSettings, describe

    store = ctx.store
    problems = recogniser_problems(store)
    if problems:
        raise TrainingError("recogniser: " + "; ".join(problems))
    split = split_passes(store)
    names = {t.id: t.name for t in store.trajectories()}
    edges = store.edges()
    snaps = {e.id: store.snapshots(kind="intersection", edge=(e.src, e.dst)) for e in edges}
    usable = {e.id: _snapshot_images(ctx, snaps[e.id]) for e in edges}
    floor = RecogniserSettings().min_inliers
    blank = [
        f"edge {names[e.src]}->{names[e.dst]}: all {sum(len(s.images) for s in snaps[e.id])} snapshot images show fewer than {floor} "
        "keypoints; mark the intersection again where more is in view"
        for e in edges
        if not usable[e.id][1]
    ]
    if blank:
        raise TrainingError("recogniser: " + "; ".join(blank))
    entries: dict[str, Any] = {}
    metrics: dict[str, Any] = {}
    recognisers: dict[int, tuple[Any, list[float]]] = {}
    encoder = _encoder(ctx)
    for k, e in enumerate(edges):
        label = f"{names[e.src]}->{names[e.dst]}"
        rec, locations = _edge_recogniser(ctx, encoder, snaps[e.id], split.train[e.src], usable[e.id])
        recognisers[e.id] = (rec, locations)
        entries[label] = {"edge_id": e.id, "locations_m": locations, "recogniser": rec.to_dict(), "calibration": rec.calibration.summary()}
        ctx.progress(0.7 * (k + 1) / len(edges), message=f"{label}: {rec.calibration.summary()}")
    # Held-out evaluation: every out-edge recogniser on every frame of the source's held-out pass, as the
    # navigator uses them: an edge is recognised when it fires on CONFIRM_FRAMES consecutive frames.
    total_found = total_edges = false_fires = places_found = places = 0
    checks = keypoint_checks = 0
    elsewhere_m = 0.0
    for tid, held in split.held_out.items():
        out_edges = [e for e in edges if e.src == tid]
        if held is None or not out_edges:
            continue
        frames = store.frames(held.id)
        pooled = _pooled(store, encoder, held.id, frames)
        events: dict[int, list[float]] = {e.id: [] for e in out_edges}
        confirm = {e.id: Confirmation(CONFIRM_FRAMES) for e in out_edges}
        for f, feats in zip(frames, pooled, strict=True):
            keypoints = None  # described once per frame, and only if a gate lets the frame through
            for e in out_edges:
                rec = recognisers[e.id][0]
                decision = rec.screen(feats)
                checks += 1
                if decision is None:
                    if keypoints is None:
                        keypoints = describe(store.load_image(f.image))
                    decision = rec.check_features(keypoints)
                    keypoint_checks += 1
                if confirm[e.id].update(decision.fired):
                    events[e.id].append(f.odom_distance)
        near_any = [f for f in frames if any(min(abs(f.odom_distance - m) for m in recognisers[e.id][1]) <= AWAY_M for e in out_edges)]
        elsewhere_m += held.distance * (1.0 - len(near_any) / max(len(frames), 1))
        for e in out_edges:
            locs = recognisers[e.id][1]
            hits = [any(abs(d - m) <= FOUND_M for d in events[e.id]) for m in _places(locs)]
            # How far before the place the edge is recognised: the navigator drives on that far before it turns.
            early = [
                m - min(d for d in events[e.id] if abs(d - m) <= FOUND_M)
                for m in _places(locs)
                if any(abs(d - m) <= FOUND_M for d in events[e.id])
            ]
            false = sum(1 for d in events[e.id] if min(abs(d - m) for m in locs) > AWAY_M)
            label = f"{names[e.src]}->{names[e.dst]}"
            entries[label]["approach_m"] = round(max(float(np.median(early)), 0.0), 2) if early else 0.0
            entries[label]["held_out"] = {
                "found": any(hits),
                "places_found": sum(hits),
                "places": len(hits),
                "events": len(events[e.id]),
                "false_fires": false,
            }
            total_found += any(hits)
            total_edges += 1
            places_found += sum(hits)
            places += len(hits)
            false_fires += false
        ctx.progress(0.7 + 0.25 * (list(split.held_out).index(tid) + 1) / len(split.held_out), message=f"evaluated {names[tid]}")
    metrics["held_out"] = {
        "edges_found": total_found,
        "edges": total_edges,
        "places_found": places_found,
        "places": places,
        "confirm_frames": CONFIRM_FRAMES,
        "false_fires": false_fires,
        "elsewhere_m": round(elsewhere_m, 1),
        "false_fires_per_100m": round(100 * false_fires / elsewhere_m, 3) if elsewhere_m else None,
        # Recogniser checks on the held-out frames that the feature gate let through to keypoint matching.
        "keypoint_check_fraction": round(keypoint_checks / checks, 4) if checks else None,
    }
    ctx.log(f"metrics {metrics}")
    meta = {
        "encoder": encoder.id,  # of the feature gates
        "input_size": list(encoder.input_size),
        "project_id": project_id(store),
        "trajectory_ids": list(names),
        "trajectory_names": list(names.values()),
        "data_hash": data_hash(store, [p for ps in split.train.values() for p in ps]),
        "metrics": metrics,
    }
    return ctx.commit(publish, "recogniser", {"entries": entries}, meta, None, ctx.job.id).id


def _places(locations: list[float], merge_m: float = AWAY_M) -> list[float]:
    """Distinct places of an edge: its marks on several passes are one place when close."""
    places: list[float] = []
    for m in sorted(locations):
        if not places or m - places[-1] > merge_m:
            places.append(m)
    return places


def _detection_jobs() -> dict[str, JobFunction]:
    from tng_studio.learning.train_detection import job_detection, job_detection_dagger

    return {"detection": job_detection, "detection_dagger": job_detection_dagger}


def job_people(ctx: JobContext) -> int | None:
    from tng_studio.learning.people_data import job_people as run

    return run(ctx)


JOBS: dict[str, JobFunction] = {
    **_detection_jobs(),
    "people": job_people,
    "recogniser": job_recogniser,
    "dagger": job_dagger,
    "features": job_features,
    "regression": job_regression,
    "classifier": job_classifier,
}
