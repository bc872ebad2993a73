"""The model registry: the model files a job published, with their metadata and metrics."""

from __future__ import annotations

import json
import time
from typing import Any

from tng_studio.errors import StoreError
from tng_studio.store.database import Database
from tng_studio.store.records import ModelRecord, as_dict, new_id, to_model


class ModelRegistry(Database):
    """The models table."""

    # ---- models ----------------------------------------------------------------------------

    def add_model(self, kind: str, path: str, trajectory: int | None, meta: dict[str, Any], job_id: int | None = None) -> ModelRecord:
        """Register a published model file (``path`` relative to the project)."""
        with self._writing(f"the {kind} model"):
            mid = (
                self.db.table("models")
                .insert(
                    {
                        "kind": kind,
                        "trajectory_id": trajectory,
                        "path": path,
                        "created": time.time(),
                        "encoder": meta.get("encoder"),
                        "input_size": json.dumps(meta.get("input_size")),
                        "classes": json.dumps(meta.get("classes")),
                        "data_hash": meta.get("data_hash"),
                        "metrics": json.dumps(meta.get("metrics", {})),
                        "meta": json.dumps(meta),
                        "status": "current",
                        "job_id": job_id,
                    }
                )
                .last_pk
            )
            # The newest model of a kind for a trajectory is current; older ones are kept, superseded.
            self.db.execute(
                "UPDATE models SET status = 'superseded' WHERE kind = ? AND id != ? AND "
                "((trajectory_id IS NULL AND ? IS NULL) OR trajectory_id = ?)",
                [kind, mid, trajectory, trajectory],
            )
        return self.model(new_id(mid))

    def model(self, model_id: int) -> ModelRecord:
        row = self.db.execute("SELECT * FROM models WHERE id = ?", [model_id]).fetchone()
        if row is None:
            raise StoreError(f"model {model_id}: not in project {self.name!r}")
        return to_model(as_dict(self.db, "models", row))

    def current_model(self, kind: str, trajectory_id: int | None = None) -> ModelRecord | None:
        """The current model of ``kind`` for a trajectory (None: of the project, as the classifier
        and the recognisers are), or None when there is none: :meth:`add_model` keeps one current
        per kind and trajectory."""
        args: list[Any] = [kind]
        if trajectory_id is None:
            sql = "kind = ? AND trajectory_id IS NULL"
        else:
            sql = "kind = ? AND trajectory_id = ?"
            args.append(trajectory_id)
        row = self.db.execute(f"SELECT * FROM models WHERE {sql} AND status = 'current' ORDER BY id DESC LIMIT 1", args).fetchone()
        return None if row is None else to_model(as_dict(self.db, "models", row))

    def models(self, kind: str | None = None, current_only: bool = True) -> list[ModelRecord]:
        sql, where = "SELECT * FROM models", []
        args: list[Any] = []
        if kind:
            where.append("kind = ?")
            args.append(kind)
        if current_only:
            where.append("status = 'current'")
        if where:
            sql += " WHERE " + " AND ".join(where)
        return [to_model(as_dict(self.db, "models", r)) for r in self.db.execute(sql + " ORDER BY id", args).fetchall()]
