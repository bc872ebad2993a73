"""Training jobs in background processes.

A job is a row in the project's ``jobs`` table: queued -> running -> done / failed / cancelled
(cancelling in between). Its process reports progress (fraction, epoch, loss, message) as events
for live plots, writes a log file under ``runs/jobs/``, and checks for cancellation at every
progress report; a job that does not stop within ``CANCEL_GRACE_S`` is killed.

The interface is small on purpose — :meth:`JobRunner.submit`, :meth:`~JobRunner.status`,
:meth:`~JobRunner.cancel`, :meth:`~JobRunner.events` — so that a distributed engine runs the same job
functions when one machine is outgrown (:mod:`tng_studio.jobs_ray`, on Ray). A job changes the
project only through its context (:meth:`JobContext.commit`, :meth:`JobContext.recorder`), so that
on another machine its writes can be handed to the one process that writes the database.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import Any, Literal, TextIO, TypeVar

from tng_studio.errors import TngError
from tng_studio.store import Job, JobEvent, ProjectStore, pid_alive, remove_stale_temps

CANCEL_GRACE_S = 1.5
TERMINAL = ("done", "failed", "cancelled")
T = TypeVar("T")


class JobCancelled(TngError):
    """Raised inside a job when it has been asked to stop."""


class JobInterrupted(TngError):
    """Raised inside a job whose runner has died (a job does not outlive the program that started it)."""


@dataclass
class JobContext:
    """Handed to a job function: the store, its parameters, and progress reporting."""

    store: ProjectStore
    job: Job
    log_file: TextIO
    _last_event: float = 0.0
    _parent: int = field(default_factory=os.getppid)  # the runner; if it dies, the job stops too

    @property
    def params(self) -> dict[str, Any]:
        return self.job.params

    def log(self, message: str) -> None:
        self.log_file.write(f"{time.strftime('%H:%M:%S')} {message}\n")
        self.log_file.flush()

    def progress(
        self, fraction: float, epoch: int | None = None, loss: float | None = None, message: str = "", force: bool = False
    ) -> None:
        """Report progress (at most 10 events a second) and stop if the job was cancelled."""
        now = time.monotonic()
        if force or now - self._last_event >= 0.1 or fraction >= 1.0:
            self._last_event = now
            self._record_event(float(min(max(fraction, 0.0), 1.0)), epoch, loss, message)
            if message:
                self.log(message)
        self.check_cancelled()

    def _record_event(self, fraction: float, epoch: int | None, loss: float | None, message: str) -> None:
        self.store.add_job_event(self.job.id, fraction, epoch, loss, message)

    def check_cancelled(self) -> None:
        if os.getppid() != self._parent:
            raise JobInterrupted(f"interrupted: the program that started job {self.job.id} (pid {self._parent}) stopped; start it again")
        if self.store.job(self.job.id).status == "cancelling":
            raise JobCancelled(f"job {self.job.id} cancelled")

    def commit(self, write: Callable[..., T], *args: Any) -> T:
        """``write(store, *args)`` run by the process that writes the project, and its result: how a
        job changes the project (publishing a model, adding what it recorded). A job process here
        writes itself; a job on another machine hands the write to its head, after which
        :attr:`store` shows it (the database has one writer)."""
        return write(self.store, *args)

    @contextlib.contextmanager
    def recorder(self) -> Iterator[ProjectStore]:
        """The store to record passes into: here the project's own. A job on another machine records
        into a private copy, handed to the writer when the block ends; :meth:`kept_pass` then gives a
        recorded pass's id in the project."""
        yield self.store

    def kept_pass(self, pass_id: int) -> int:
        """The project's id of a pass recorded in :meth:`recorder` (here the same id)."""
        return pass_id


JobFunction = Callable[[JobContext], int | None]  # returns the published model id, if any


def _unknown_kind(kind: str, kinds: Mapping[str, JobFunction]) -> TngError:
    return TngError(f"job kind {kind!r}: unknown; known kinds: {', '.join(sorted(kinds))}")


@dataclass(frozen=True)
class JobOutcome:
    """How a job's function ended: done (with the model it published, if any), failed (why) or cancelled."""

    status: Literal["done", "failed", "cancelled"]
    model_id: int | None = None
    error: str | None = None


def call_job(ctx: JobContext, kinds: Mapping[str, JobFunction], where: str = "") -> JobOutcome:
    """Run the job's function with ``ctx``; its outcome, never its exception (a failure's traceback
    goes to the job's log, whose first line names the job, and ``where`` it runs if given)."""
    ctx.log(f"job {ctx.job.id}: {ctx.job.kind} {ctx.job.params}" + (f" on {where}" if where else ""))
    try:
        fn = kinds.get(ctx.job.kind)
        if fn is None:
            raise _unknown_kind(ctx.job.kind, kinds)
        return JobOutcome("done", fn(ctx))
    except JobCancelled:
        ctx.log("cancelled")
        return JobOutcome("cancelled")
    except Exception as exc:
        ctx.log(traceback.format_exc())
        return JobOutcome("failed", error=f"{type(exc).__name__}: {exc}")


def log_path(job_id: int) -> str:
    """A job's log file, relative to the project folder."""
    return f"runs/jobs/job-{job_id}.log"


def run_job(project_root: str, job_id: int, kinds: Mapping[str, JobFunction]) -> None:
    """The body of a job process (also callable in-process).

    ``kinds`` maps a job's kind to its function; module-level functions, so that a spawned process
    receives them by name and imports their modules itself."""
    with ProjectStore.open(project_root) as store:
        if not store.set_job_status_if(job_id, ["queued"], "running", started=time.time(), pid=os.getpid()):
            return
        (store.root / "runs" / "jobs").mkdir(parents=True, exist_ok=True)
        rel = log_path(job_id)
        store.update_job(job_id, log=rel)
        with open(store.root / rel, "a", encoding="utf-8") as log_file:
            ctx = JobContext(store, store.job(job_id), log_file)
            outcome = call_job(ctx, kinds)
            if outcome.status == "cancelled":
                store.set_job_status_if(job_id, ["running", "cancelling"], "cancelled", ended=time.time())
                return
            if outcome.status == "failed":
                store.set_job_status_if(job_id, ["running", "cancelling"], "failed", ended=time.time(), error=outcome.error)
                return
            ctx.progress(1.0, message="done", force=True)
            store.set_job_status_if(job_id, ["running", "cancelling"], "done", ended=time.time(), model_id=outcome.model_id)


class JobRunner:
    """Runs a project's jobs in background processes, ``max_parallel`` at a time.

    A runner starts only the jobs submitted through it: two programs on one project (two
    ``tng-studio train`` commands, or the studio and a command) each run their own. (When any
    runner started any queued job, each ran the other's, and the first to quit killed the other's
    job with it.) A queued job records its runner's pid; one whose runner is gone is failed, saying so.

    The runner knows no job kind itself: ``kinds`` maps each kind it may run to its function. The
    kinds live above the runner (they report through :class:`JobContext`), so the program at the
    top hands them down (:class:`tng_studio.job_kinds.StudioJobRunner` knows every kind of the studio).
    """

    def __init__(self, project_root: Path | str, kinds: Mapping[str, JobFunction], max_parallel: int = 1) -> None:
        self.root = Path(project_root)
        self.kinds = dict(kinds)
        self.max_parallel = max_parallel
        self._procs: dict[int, BaseProcess] = {}
        self._submitted: set[int] = set()
        self._cancel_at: dict[int, float] = {}
        self._ctx = mp.get_context("spawn")  # no forked copies of threads, sockets or pybullet
        self._open: ProjectStore | None = None
        self._lock = threading.RLock()

    @contextlib.contextmanager
    def _store(self) -> Iterator[ProjectStore]:
        """The runner's one connection, opened on first use (``wait`` polls ten times a second:
        reopening the database each time repeated its pragmas and migration check)."""
        with self._lock:
            if self._open is None:
                self._open = ProjectStore.open(self.root)
                self._fail_orphans(self._open)
                # A job killed while publishing leaves its model's temporary file (tens of MB);
                # only files whose writer pid is gone are removed, so a running job's stay.
                remove_stale_temps(self.root, ("models",))
            yield self._open

    @staticmethod
    def _fail_orphans(store: ProjectStore) -> None:
        """Jobs left running or queued by a runner that died (its job processes die with it): failed, saying so."""
        for job in store.jobs("queued"):
            if job.pid is not None and not pid_alive(job.pid):
                store.set_job_status_if(
                    job.id,
                    ["queued"],
                    "failed",
                    ended=time.time(),
                    error=f"interrupted: the program that queued it (pid {job.pid}) stopped before it started; start it again",
                )
        for job in [*store.jobs("running"), *store.jobs("cancelling")]:
            if job.pid is not None and pid_alive(job.pid):
                continue
            who = f"its process (pid {job.pid})" if job.pid else "its process"
            store.set_job_status_if(
                job.id,
                ["running", "cancelling"],
                "failed",
                ended=time.time(),
                error=f"interrupted: {who} stopped before it finished (the program that started it quit or was killed); start it again",
            )

    def _runs_here(self, job: Job) -> bool:
        """Whether a job runs as a process of this machine (another engine runs the rest)."""
        return True

    def running(self) -> list[int]:
        """Ids of the jobs whose processes this runner started and are still being watched."""
        return list(self._procs)

    def submit(self, kind: str, params: dict[str, Any] | None = None) -> int:
        if kind not in self.kinds:
            raise _unknown_kind(kind, self.kinds)
        with self._store() as store:
            job = store.add_job(kind, params or {})
            store.update_job(job.id, pid=os.getpid())  # the runner's, until the job's own process starts
            self._submitted.add(job.id)
        self.poll()
        return job.id

    def status(self, job_id: int) -> Job:
        self.poll()
        with self._store() as store:
            return store.job(job_id)

    def events(self, job_id: int, after: int = 0) -> list[JobEvent]:
        with self._store() as store:
            return store.job_events(job_id, after)

    def cancel(self, job_id: int) -> Job:
        with self._store() as store:
            job = store.job(job_id)
            if job.status == "queued":
                store.set_job_status_if(job_id, ["queued"], "cancelled", ended=time.time())
            elif job.status == "running":
                store.set_job_status_if(job_id, ["running"], "cancelling")
                self._cancel_at[job_id] = time.monotonic()
        self.poll()
        return self.status(job_id)

    def cancel_all(self) -> list[Job]:
        """Cancel every job this runner submitted that has not ended: the queued ones first (so
        that none of them starts when the running one stops), then the running one. Returns them."""
        with self._lock, self._store() as store:
            mine = [j for j in store.jobs() if j.id in self._submitted and j.status in ("queued", "running")]
            for job in sorted(mine, key=lambda j: j.status != "queued"):
                self.cancel(job.id)
            return [store.job(j.id) for j in mine]

    def poll(self) -> None:
        """Reap finished processes, kill ones that ignore a cancel, start queued jobs."""
        with self._store() as store:
            for job_id, proc in list(self._procs.items()):
                asked = self._cancel_at.get(job_id)
                if proc.is_alive() and asked is not None and time.monotonic() - asked > CANCEL_GRACE_S:
                    proc.kill()
                    proc.join(timeout=5)
                    store.set_job_status_if(job_id, ["running", "cancelling"], "cancelled", ended=time.time())
                if not proc.is_alive():
                    proc.join(timeout=1)
                    if proc.exitcode not in (0, None):
                        store.set_job_status_if(
                            job_id,
                            ["running", "queued"],
                            "failed",
                            ended=time.time(),
                            error=f"job process exited with code {proc.exitcode}",
                        )
                    del self._procs[job_id]
                    self._cancel_at.pop(job_id, None)
            free = self.max_parallel - len(self._procs)
            mine = [job for job in store.jobs("queued") if job.id in self._submitted and self._runs_here(job)]
            for job in mine[: max(free, 0)]:
                proc = self._ctx.Process(target=run_job, args=(str(self.root), job.id, self.kinds), daemon=True)
                proc.start()
                self._procs[job.id] = proc

    def wait(self, job_id: int, timeout: float | None = None, on_poll: Callable[[Job], None] | None = None) -> Job:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            job = self.status(job_id)
            if on_poll:
                on_poll(job)
            if job.status in TERMINAL:
                proc = self._procs.get(job_id)
                if proc is not None:  # the process is on its way out: reap it
                    proc.join(timeout=5)
                    self.poll()
                return job
            if deadline is not None and time.monotonic() > deadline:
                raise TngError(f"job {job_id} still {job.status} after {timeout} s")
            time.sleep(0.1)

    def close(self) -> None:
        for proc in self._procs.values():
            with contextlib.suppress(Exception):
                proc.kill()
        self._procs.clear()
        if self._open is not None:
            self._open.close()
            self._open = None
