"""The job queue: a job's row, its status changes and its progress events (the runner is
:mod:`tng_studio.jobs`)."""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from typing import Any

from tng_studio.errors import StoreError
from tng_studio.store.database import Database
from tng_studio.store.records import Job, JobEvent, as_dict, new_id, to_job


class JobQueue(Database):
    """The jobs table and its events."""

    # ---- training jobs ---------------------------------------------------------------------

    def add_job(self, kind: str, params: dict[str, Any]) -> Job:
        with self._writing(f"a {kind} job"):
            jid = (
                self.db.table("jobs")
                .insert({"kind": kind, "params": json.dumps(params), "status": "queued", "progress": 0.0, "created": time.time()})
                .last_pk
            )
        return self.job(new_id(jid))

    def job(self, job_id: int) -> Job:
        row = self.db.execute("SELECT * FROM jobs WHERE id = ?", [job_id]).fetchone()
        if row is None:
            raise StoreError(f"job {job_id}: not in project {self.name!r}")
        return to_job(as_dict(self.db, "jobs", row))

    def jobs(self, status: str | None = None) -> list[Job]:
        sql, args = "SELECT * FROM jobs", []
        if status:
            sql, args = sql + " WHERE status = ?", [status]
        return [to_job(as_dict(self.db, "jobs", r)) for r in self.db.execute(sql + " ORDER BY id", args).fetchall()]

    def update_job(self, job_id: int, **fields: Any) -> None:
        allowed = {"status", "progress", "epoch", "loss", "started", "ended", "log", "error", "model_id", "pid"}
        unknown = set(fields) - allowed
        if unknown:
            raise StoreError(f"job fields {sorted(unknown)}: not updatable; allowed: {sorted(allowed)}")
        sets = ", ".join(f"{k} = ?" for k in fields)
        with self._writing(f"job {job_id}", bump="status" in fields):
            self.db.execute(f"UPDATE jobs SET {sets} WHERE id = ?", [*fields.values(), job_id])

    def set_job_status_if(self, job_id: int, expected: Sequence[str], status: str, **fields: Any) -> bool:
        """Compare-and-set the job status (so a cancel and a finish cannot both win)."""
        marks = ", ".join("?" * len(expected))
        sets = ", ".join(["status = ?", *(f"{k} = ?" for k in fields)])
        with self._writing(f"job {job_id}", bump=False):
            cur = self.db.execute(
                f"UPDATE jobs SET {sets} WHERE id = ? AND status IN ({marks})", [status, *fields.values(), job_id, *expected]
            )
            if cur.rowcount:
                self._bump()
        return bool(cur.rowcount)

    def add_job_event(self, job_id: int, progress: float, epoch: int | None, loss: float | None, message: str = "") -> None:
        with self._writing(f"job {job_id} progress", bump=False):
            self.db.execute(
                "INSERT INTO job_events (job_id, t, progress, epoch, loss, message) VALUES (?, ?, ?, ?, ?, ?)",
                [job_id, time.time(), progress, epoch, loss, message],
            )
            self.db.execute("UPDATE jobs SET progress = ?, epoch = ?, loss = ? WHERE id = ?", [progress, epoch, loss, job_id])

    def job_events(self, job_id: int, after: int = 0) -> list[JobEvent]:
        rows = self.db.execute(
            "SELECT id, t, progress, epoch, loss, message FROM job_events WHERE job_id = ? AND id > ? ORDER BY id", [job_id, after]
        ).fetchall()
        return [JobEvent(*r) for r in rows]
