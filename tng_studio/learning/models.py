"""Publishing and loading trained models.

A model is published atomically: written to a temporary file, verified by loading it back, then
renamed into ``<project>/models/`` and registered in the store with its metadata (kind, encoder,
input size, trajectory ids and names / classes, a hash of the training data, offline metrics, the
file's sha256). Loading checks the metadata against the project and the running encoder, so a model
from another project, another encoder or another input size — or a corrupt file — is a clear
error, never a wrong answer.
"""

from __future__ import annotations

import hashlib
import io
import os
import time
from pathlib import Path
from typing import Any

import torch

from tng_studio.errors import TngError
from tng_studio.learning.heads import ClassifierConfig, ClassifierHead, RegressionConfig, RegressionHead
from tng_studio.learning.onnx_heads import compile_head
from tng_studio.store import ModelRecord, ProjectStore, temp_name


class ModelError(TngError):
    """A model file cannot be used with this project; the message names it and the fix."""


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def publish(
    store: ProjectStore,
    kind: str,
    payload: dict[str, Any],
    meta: dict[str, Any],
    trajectory_id: int | None = None,
    job_id: int | None = None,
) -> ModelRecord:
    """Write ``payload`` (tensors and plain data) as a model file and register it."""
    folder = store.root / "models"
    folder.mkdir(parents=True, exist_ok=True)
    tname = store.trajectory(trajectory_id).name.replace(" ", "_") if trajectory_id is not None else "all"
    name = f"{kind}-{tname}-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}.pt"
    final = folder / name
    tmp = folder / temp_name(name)
    buffer = io.BytesIO()
    torch.save({"kind": kind, "meta": meta, **payload}, buffer)
    tmp.write_bytes(buffer.getvalue())
    try:
        check = torch.load(tmp, map_location="cpu", weights_only=True)
        if check.get("kind") != kind:
            raise ModelError(f"{tmp}: verification failed (kind {check.get('kind')!r})")
    except Exception:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, final)
    meta = {**meta, "sha256": _sha256(final), "file": f"models/{name}"}
    return store.add_model(kind, f"models/{name}", trajectory_id, meta, job_id)


def _load_file(store: ProjectStore, record: ModelRecord) -> dict[str, Any]:
    path = store.root / record.path
    if not path.is_file():
        raise ModelError(f"{path}: model file missing; retrain with `tng-studio train --project {store.name} --kind {record.kind}`")
    if record.meta.get("sha256") and _sha256(path) != record.meta["sha256"]:
        raise ModelError(f"{path}: model file is corrupt (checksum mismatch); retrain it")
    try:
        data: dict[str, Any] = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ModelError(f"{path}: model file is corrupt or not a TNG Studio model ({type(exc).__name__}); retrain it") from exc
    return data


def file_problem(store: ProjectStore, record: ModelRecord) -> str | None:
    """Why a registered model file cannot be loaded ("missing" or "corrupt"), or None if it can."""
    if not (store.root / record.path).is_file():
        return "missing"
    try:
        _load_file(store, record)
    except ModelError:
        return "corrupt"
    return None


def check_compatible(store: ProjectStore, record: ModelRecord, encoder_id: str, input_size: tuple[int, int]) -> None:
    """Raise ModelError unless the model was trained in this project, for this encoder and input."""
    meta = record.meta
    if meta.get("project_id") not in (None, project_id(store)):
        raise ModelError(f"model {record.id} ({record.path}) was trained in another project; retrain it here")
    if meta.get("encoder") != encoder_id:
        why = ""
        if "int8" in str(meta.get("encoder")) and "int8" not in encoder_id:
            # Trained where the int8 encoder was faithful, loaded on a CPU where it is not (int8_check).
            why = " (this CPU runs the float32 encoder: `tng-studio models` says why)"
        raise ModelError(
            f"model {record.id} was trained on encoder {meta.get('encoder')!r}, the studio runs {encoder_id!r}{why}; retrain it"
        )
    if tuple(meta.get("input_size") or ()) != tuple(input_size):
        raise ModelError(f"model {record.id} expects input {meta.get('input_size')}, the camera gives {list(input_size)}; retrain it")
    names = {t.id: t.name for t in store.trajectories()}
    for tid, tname in zip(meta.get("trajectory_ids", []), meta.get("trajectory_names", []), strict=False):
        if names.get(tid) != tname:
            raise ModelError(
                f"model {record.id} was trained for trajectory {tname!r} (id {tid}), which this project "
                f"{'calls ' + repr(names[tid]) if tid in names else 'does not have'}; retrain it"
            )


def project_id(store: ProjectStore) -> str:
    """A stable identity of the project: its creation time and name as recorded at creation."""
    row = store.db.execute("SELECT value FROM meta WHERE key = 'created'").fetchone()
    return f"{store.db.execute('SELECT value FROM meta WHERE key = ?', ['name']).fetchone()[0]}@{row[0] if row else '?'}"


def load_regression(
    store: ProjectStore, record: ModelRecord, encoder_id: str, input_size: tuple[int, int], runtime: bool = True
) -> RegressionHead:
    """A saved regression controller, its MLP on onnxruntime with int8 weights (:mod:`onnx_heads`)
    unless ``runtime`` is False (then eager torch, float32)."""
    check_compatible(store, record, encoder_id, input_size)
    data = _load_file(store, record)
    cfg = data["config"]
    model = RegressionHead(RegressionConfig(**{**cfg, "hidden": tuple(cfg["hidden"])}), int(data["in_dim"]))
    model.load_state_dict(data["state_dict"])
    model.eval()
    if runtime:
        model.runtime = compile_head(model.net, f"regression controller {record.id}", "int8", str(record.meta.get("input", "pooled")))
    return model


def load_classifier(
    store: ProjectStore, record: ModelRecord, encoder_id: str, input_size: tuple[int, int], runtime: bool = True
) -> ClassifierHead:
    """A saved trajectory classifier, on onnxruntime (float32) unless ``runtime`` is False."""
    check_compatible(store, record, encoder_id, input_size)
    data = _load_file(store, record)
    cfg = data["config"]
    current = [t.name for t in store.trajectories()]
    classes = list(data["classes"])
    if sorted(classes) != sorted(current):
        raise ModelError(f"classifier {record.id} knows trajectories {classes}, the project has {current}; retrain the classifier")
    model = ClassifierHead(ClassifierConfig(**{**cfg, "hidden": tuple(cfg["hidden"])}), classes, int(data["in_dim"]))
    model.load_state_dict(data["state_dict"])
    model.eval()
    if runtime:
        model.runtime = compile_head(model.net, f"classifier {record.id}", "fp32")
    return model


def metrics_summary(kind: str, metrics: dict[str, Any]) -> str:
    """One line of a model's offline metrics on its held-out pass, for the CLI and the studio."""
    held = metrics.get("held_out")
    if not isinstance(held, dict) or not held:
        loss = metrics.get("train_loss")
        return f"train loss {loss:.4f} (no held-out pass)" if isinstance(loss, float) else "no held-out metrics"
    if kind == "classifier" and "accuracy" in held:
        return f"accuracy {held['accuracy'] * 100:.1f}% on {held.get('frames', 0):.0f} held-out frames"
    if kind == "recogniser" and "edges" in held:
        if not held["edges"]:  # no edge leaves a trajectory with a held-out pass
            return "no held-out pass to score it on (a trajectory with two or more taught passes keeps its last one back)"
        places = f" ({held['places_found']}/{held['places']} places)" if "places" in held else ""
        rate = held.get("false_fires_per_100m")
        return (
            f"{held['edges_found']}/{held['edges']} edges found{places}, {held['false_fires']} false fires "
            f"({'?' if rate is None else rate} per 100 m elsewhere)"
        )
    if kind == "detection" and "iou_mean" in held:
        return (
            f"box IoU {held['iou_mean']:.3f}, ω MAE {held['w_mae_rad_s']:.3f} rad/s, "
            f"unsure {100 * held.get('unsure_fraction', 0.0):.1f}% on {held.get('frames', 0):.0f} frames"
        )
    if kind == "regression" and "v_mae_m_s" in held:
        return f"v MAE {held['v_mae_m_s']:.3f} m/s, ω MAE {held['w_mae_rad_s']:.3f} rad/s on {held.get('frames', 0):.0f} frames"
    return ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in held.items() if not isinstance(v, dict | list))
