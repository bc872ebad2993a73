"""Jobs as tasks on a Ray cluster, behind the same :class:`~tng_studio.jobs.JobRunner` interface.

A :class:`RayJobRunner` runs the kinds it is given as remote (training, DAgger) as Ray tasks and
every other kind (recording, proposing: they write the project as they go) as local processes, as
:class:`~tng_studio.jobs.JobRunner` does. Ray schedules the tasks over the cluster's CPUs.

The project database keeps one writer: the program that runs the runner (the head). A task reads
a copy of the database (:meth:`~tng_studio.store.database.Database.copy_database`: SQLite's WAL
mode cannot be shared between machines) and the project's files, and sends everything else to the
head through a :class:`Channel`, an actor on the head's machine:

* ``started``: the head marks the job running and opens its log (``runs/jobs/job-<id>.log``);
* ``log`` lines, which the head appends to the log, and progress ``event``s, which it stores, as a
  local job's process would;
* ``commit``: a write (``write(store, *args)``: publishing a model, adding a DAgger pass) that the
  head runs on the project, answering with its result and a fresh database copy the task reads from then
  on. A model is published by the head the way a local job publishes it (temporary file, verified,
  renamed into ``models/``, registered), so publishing stays atomic;
* ``end``: sent last and waited for, so the head has every message before it reads the outcome.

Cancelling: the job is marked ``cancelling`` and the task is cancelled (``ray.cancel``). Ray
interrupts a running task as a Ctrl+C would; the task turns that into a flag, and the job stops at
its next progress report (:class:`~tng_studio.jobs.JobCancelled`), as a local job does. A task that
has not stopped after :data:`~tng_studio.jobs.CANCEL_GRACE_S` is killed (``ray.cancel(force=True)``).
A task that has not started yet is cancelled in Ray's queue and never runs. A task whose worker dies (killed,
out of memory, its node gone) fails, saying so, and is not retried (a job is not run twice).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import io
import itertools
import logging
import os
import shutil
import signal
import tempfile
import threading
import time
import traceback
from collections.abc import Callable, Collection, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO, TypeVar, cast

import ray
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

from tng_studio.errors import TngError
from tng_studio.jobs import (
    CANCEL_GRACE_S,
    JobCancelled,
    JobContext,
    JobFunction,
    JobInterrupted,
    JobOutcome,
    JobRunner,
    call_job,
    log_path,
)
from tng_studio.ray_cluster import worker_env
from tng_studio.store import DB_NAME, Job, ProjectStore, import_recording

log = logging.getLogger(__name__)
T = TypeVar("T")

POLL_S = 0.1  # the head takes the tasks' messages this often (a local job's events are as fresh)
ANSWER_POLL_S = 0.05  # a task waiting for a commit asks for the answer this often
HEAD_TIMEOUT_S = 120.0  # a head that answers nothing for this long is gone: the task stops
_runner_ids = itertools.count(1)


@ray.remote(num_cpus=0, max_restarts=0)
class Channel:
    """The head's mailbox: the tasks' messages in order, and the answers to their commits. It holds
    only small values (a commit's data travels as an object reference)."""

    def __init__(self) -> None:
        self._inbox: list[tuple[int, str, Any]] = []
        self._answers: dict[tuple[int, int], tuple[bool, Any]] = {}

    def post(self, job_id: int, kind: str, data: Any) -> None:
        self._inbox.append((job_id, kind, data))

    def take(self) -> list[tuple[int, str, Any]]:
        out, self._inbox = self._inbox, []
        return out

    def answer(self, job_id: int, seq: int, ok: bool, value: Any) -> None:
        self._answers[(job_id, seq)] = (ok, value)

    def answered(self, job_id: int, seq: int) -> tuple[bool, Any] | None:
        return self._answers.pop((job_id, seq), None)


# ---- the task's side ------------------------------------------------------------------------------


class _ChannelLog(io.TextIOBase):
    """A job's log file as seen from its task: each write goes to the head, which appends it."""

    def __init__(self, post: Callable[[str, Any], None]) -> None:
        self._post = post

    def write(self, text: str) -> int:
        self._post("log", text)
        return len(text)


@dataclass
class RemoteJobContext(JobContext):
    """A job's context in a Ray task: reads from a copy of the database, writes through the head."""

    channel: Any = None
    db_copy: Path | None = None
    _seq: int = 0
    _kept: dict[int, int] = field(default_factory=dict)
    interrupted: threading.Event = field(default_factory=threading.Event)  # set when Ray cancels the task

    def _post(self, kind: str, data: Any) -> None:
        self.channel.post.remote(self.job.id, kind, data)

    def _ask(self, ref: Any) -> Any:
        try:
            return wait_for(ref)
        except (ray.exceptions.RayActorError, ray.exceptions.GetTimeoutError) as exc:
            gone = f"interrupted: the program that started job {self.job.id} is gone ({type(exc).__name__}); start it again"
            raise JobInterrupted(gone) from exc

    def _record_event(self, fraction: float, epoch: int | None, loss: float | None, message: str) -> None:
        self._post("event", (fraction, epoch, loss, message))

    def check_cancelled(self) -> None:
        if self.interrupted.is_set():
            raise JobCancelled(f"job {self.job.id} cancelled")

    def commit(self, write: Callable[..., T], *args: Any) -> T:
        self._seq += 1
        # Nested in a list, the reference reaches the head as a reference: the channel never holds the data.
        self._post("commit", (self._seq, [ray.put((write, args))]))
        while (reply := self._ask(self.channel.answered.remote(self.job.id, self._seq))) is None:
            time.sleep(ANSWER_POLL_S)
        ok, value = reply
        if not ok:
            raise value
        result, db_copy = value
        self.store.follow_copy(db_copy)
        self.db_copy = Path(db_copy)
        return result

    @contextlib.contextmanager
    def recorder(self) -> Iterator[ProjectStore]:
        """A private, writable copy of the database in a temporary folder of this machine; what was
        recorded into it is committed to the project when the block ends without an error."""
        assert self.db_copy is not None
        folder = Path(tempfile.mkdtemp(prefix=f"tng-job{self.job.id}-"))
        try:
            (folder / self.store.name).mkdir()
            shutil.copyfile(self.db_copy, folder / self.store.name / DB_NAME)
            with ProjectStore.open(folder / self.store.name) as scratch:
                after = scratch.high_water()
                yield scratch
                recording = scratch.pack_recording(after)
            if not recording.empty:
                self._kept = self.commit(import_recording, recording)
        finally:
            shutil.rmtree(folder, ignore_errors=True)

    def kept_pass(self, pass_id: int) -> int:
        return self._kept.get(pass_id, pass_id)


@ray.remote(max_retries=0)
def run_task(root: str, job_id: int, db_copy: str, kind: str, fn: JobFunction, channel: Any) -> JobOutcome:
    """The body of a job's Ray task: the job's function with a :class:`RemoteJobContext`."""

    def post(what: str, data: Any) -> None:
        channel.post.remote(job_id, what, data)

    where = f"Ray node {ray.util.get_node_ip_address()}, worker process {os.getpid()}"
    post("started", where)
    # ray.cancel interrupts the task as Ctrl+C would, anywhere in its code: the job is told instead,
    # and stops at its next progress report, as a local job does.
    interrupted = threading.Event()
    previous = signal.signal(signal.SIGINT, lambda signum, frame: interrupted.set())
    try:
        with ProjectStore.open_copy(root, db_copy) as store:
            log_file = cast(TextIO, _ChannelLog(post))
            ctx = RemoteJobContext(store, store.job(job_id), log_file, channel=channel, db_copy=Path(db_copy), interrupted=interrupted)
            outcome = call_job(ctx, {kind: fn}, where)
            if outcome.status == "done":
                # Done wins over a cancel asked meanwhile: its model is published.
                with contextlib.suppress(JobCancelled):
                    ctx.progress(1.0, message="done", force=True)
    except Exception as exc:  # before the job's function ran: the database copy or the project unreadable here
        post("log", traceback.format_exc())
        outcome = JobOutcome("failed", error=f"{type(exc).__name__}: {exc}")
    finally:
        wait_for(channel.post.remote(job_id, "end", None))
        signal.signal(signal.SIGINT, previous)
    return outcome


def wait_for(ref: Any, timeout: float = HEAD_TIMEOUT_S) -> Any:
    """The value of ``ref`` once it is there, waited for as a Python future. A task that waits in
    ``ray.get`` (even for a value already there) lends its CPU to the next task in Ray's queue, so
    more tasks would run than the cluster has CPUs."""
    try:
        return ref.future().result(timeout=timeout)
    except concurrent.futures.TimeoutError:
        raise ray.exceptions.GetTimeoutError(f"no answer from the head within {timeout} s") from None


# ---- the head's side ------------------------------------------------------------------------------


@dataclass
class _Task:
    job_id: int
    ref: Any
    db_copy: Path
    where: str = ""
    log: TextIO | None = None
    killed: bool = False


class RayJobRunner(JobRunner):
    """A :class:`~tng_studio.jobs.JobRunner` whose ``remote_kinds`` run as Ray tasks (the program has
    joined a cluster: :func:`tng_studio.ray_cluster.connect`); ``max_parallel`` bounds only the local
    processes of the other kinds. A thread takes the tasks' messages every :data:`POLL_S`."""

    def __init__(
        self, project_root: Path | str, kinds: Mapping[str, JobFunction], remote_kinds: Collection[str], max_parallel: int = 1
    ) -> None:
        super().__init__(project_root, kinds, max_parallel)
        self.remote_kinds = frozenset(remote_kinds)
        self._tasks: dict[int, _Task] = {}
        self._channel: Any = None
        self._copies: dict[Path, int] = {}  # database copy -> tasks reading it
        self._latest: tuple[int, Path] | None = None  # (revision, database copy) made last
        self._name = f"{os.getpid()}-{next(_runner_ids)}"
        self._env = worker_env()
        self._pump: threading.Thread | None = None
        self._closing = threading.Event()

    def _runs_here(self, job: Job) -> bool:
        return job.kind not in self.remote_kinds

    def running(self) -> list[int]:
        return [*super().running(), *self._tasks]

    def poll(self) -> None:
        with self._lock:
            super().poll()
            with self._store() as store:
                if self._tasks:
                    self._apply(store, self._take())
                    self._reap(store)
                    self._kill_overdue()
                self._start(store)

    def cancel(self, job_id: int) -> Job:
        with self._lock:
            task = self._tasks.get(job_id)
            job = super().cancel(job_id)
            if task is not None and job.status in ("cancelled", "cancelling"):
                ray.cancel(task.ref)  # in Ray's queue, it never runs; running, the job is told (run_task)
                self._cancel_at.setdefault(job_id, time.monotonic())  # and killed if it does not stop
            return job

    def close(self) -> None:
        self._closing.set()
        pump = self._pump
        if pump is not None and pump is not threading.current_thread():
            pump.join(timeout=5)
        with self._lock:
            if self._tasks:
                with self._store() as store:
                    for task in list(self._tasks.values()):
                        with contextlib.suppress(Exception):
                            ray.cancel(task.ref, force=True)
                        store.set_job_status_if(task.job_id, ["cancelling"], "cancelled", ended=time.time())
                        store.set_job_status_if(
                            task.job_id,
                            ["queued", "running"],
                            "failed",
                            ended=time.time(),
                            error="interrupted: the program that started it stopped before it finished; start it again",
                        )
                        self._finish(task)
            for path in list(self._copies):
                path.unlink(missing_ok=True)
            self._copies.clear()
            if self._channel is not None:
                with contextlib.suppress(Exception):
                    ray.kill(self._channel)
                self._channel = None
        super().close()

    # ---- starting ---------------------------------------------------------------------------

    def _start(self, store: ProjectStore) -> None:
        todo = [j for j in store.jobs("queued") if j.id in self._submitted and not self._runs_here(j) and j.id not in self._tasks]
        if not todo or self._closing.is_set():
            return
        if self._channel is None:
            here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)
            self._channel = cast(Any, Channel).options(scheduling_strategy=here).remote()
        for job in todo:
            db_copy = self._db_copy(store)
            ref = run_task.options(name=f"tng-studio job {job.id} {job.kind}", runtime_env=self._env).remote(
                str(self.root.resolve()), job.id, str(db_copy), job.kind, self.kinds[job.kind], self._channel
            )
            self._retain(db_copy)
            self._tasks[job.id] = _Task(job.id, ref, db_copy)
        if self._pump is None:
            self._pump = threading.Thread(target=self._pump_loop, name="tng-ray-jobs", daemon=True)
            self._pump.start()

    def _pump_loop(self) -> None:
        while not self._closing.wait(POLL_S):
            with self._lock:
                if not self._tasks:
                    self._pump = None
                    return
            try:
                self.poll()
            except Exception:  # the next round tries again; the log says what failed
                log.exception("taking the Ray tasks' messages failed")

    # ---- the tasks' messages ----------------------------------------------------------------

    def _take(self) -> list[tuple[int, str, Any]]:
        return ray.get(self._channel.take.remote(), timeout=HEAD_TIMEOUT_S)

    def _apply(self, store: ProjectStore, messages: list[tuple[int, str, Any]]) -> None:
        for job_id, kind, data in messages:
            task = self._tasks.get(job_id)
            if task is None:
                continue
            if kind == "started":
                task.where = str(data)
                store.set_job_status_if(job_id, ["queued"], "running", started=time.time(), pid=os.getpid())
                self._open_log(store, task)
            elif kind == "log":
                self._open_log(store, task).write(str(data))
            elif kind == "event":
                store.add_job_event(job_id, *data)
            elif kind == "commit":
                self._commit(store, task, *data)
        for task in self._tasks.values():
            if task.log is not None:
                task.log.flush()

    def _open_log(self, store: ProjectStore, task: _Task) -> TextIO:
        if task.log is None:
            (self.root / "runs" / "jobs").mkdir(parents=True, exist_ok=True)
            rel = log_path(task.job_id)
            store.update_job(task.job_id, log=rel)
            task.log = open(self.root / rel, "a", encoding="utf-8")  # noqa: SIM115 (closed when the task ends)
        return task.log

    def _commit(self, store: ProjectStore, task: _Task, seq: int, refs: list[Any]) -> None:
        try:
            write, args = ray.get(refs[0], timeout=HEAD_TIMEOUT_S)
            result = write(store, *args)
            db_copy = self._db_copy(store)
            self._retain(db_copy)
            self._release(task.db_copy)
            task.db_copy = db_copy
            self._channel.answer.remote(task.job_id, seq, True, (result, str(db_copy)))
        except Exception as exc:  # the task raises it: the job fails with this error
            try:
                self._channel.answer.remote(task.job_id, seq, False, exc)
            except Exception:  # an error Ray cannot send: its message, then
                self._channel.answer.remote(task.job_id, seq, False, TngError(f"{type(exc).__name__}: {exc}"))

    # ---- ending -----------------------------------------------------------------------------

    def _reap(self, store: ProjectStore) -> None:
        ready, _ = ray.wait([t.ref for t in self._tasks.values()], num_returns=len(self._tasks), timeout=0)
        if not ready:
            return
        self._apply(store, self._take())  # a task sends its last messages before it returns
        for task in [t for t in self._tasks.values() if t.ref in ready]:
            now = time.time()
            try:
                outcome: JobOutcome = ray.get(task.ref)
            except ray.exceptions.TaskCancelledError:
                outcome = JobOutcome("cancelled")
            except ray.exceptions.RayError as exc:
                if task.killed or store.job(task.job_id).status == "cancelling":
                    outcome = JobOutcome("cancelled")
                else:
                    who = f"its Ray worker ({task.where})" if task.where else "its Ray worker"
                    outcome = JobOutcome(
                        "failed",
                        error=f"interrupted: {who} died before it finished ({type(exc).__name__}: killed, out of memory, "
                        "or its node stopped); start it again",
                    )
                    self._open_log(store, task).write(f"{time.strftime('%H:%M:%S')} {outcome.error}\n")
            if outcome.status == "done":
                store.set_job_status_if(task.job_id, ["running", "cancelling"], "done", ended=now, model_id=outcome.model_id)
            elif outcome.status == "cancelled":
                store.set_job_status_if(task.job_id, ["queued", "running", "cancelling"], "cancelled", ended=now)
            else:
                store.set_job_status_if(task.job_id, ["queued", "running", "cancelling"], "failed", ended=now, error=outcome.error)
            self._finish(task)

    def _kill_overdue(self) -> None:
        """Tasks that ignored a cancel for longer than the grace are killed with their worker."""
        for task in self._tasks.values():
            asked = self._cancel_at.get(task.job_id)
            if asked is not None and not task.killed and time.monotonic() - asked > CANCEL_GRACE_S:
                ray.cancel(task.ref, force=True)
                task.killed = True

    def _finish(self, task: _Task) -> None:
        if task.log is not None:
            task.log.close()
        self._release(task.db_copy)
        self._cancel_at.pop(task.job_id, None)
        del self._tasks[task.job_id]

    # ---- copies of the database ----------------------------------------------------------------------

    def _db_copy(self, store: ProjectStore) -> Path:
        """A copy of the project's database as it is now: the last one made if nothing changed since."""
        revision = store.revision()
        if self._latest is not None and self._latest[0] == revision:
            return self._latest[1]
        path = store.copy_database(self.root.resolve() / "cache" / "ray" / f"project-{self._name}-{revision}.db")
        old, self._latest = self._latest, (revision, path)
        self._copies.setdefault(path, 0)
        if old is not None and self._copies.get(old[1]) == 0:
            self._drop(old[1])
        return path

    def _retain(self, path: Path) -> None:
        self._copies[path] = self._copies.get(path, 0) + 1

    def _release(self, path: Path) -> None:
        self._copies[path] = self._copies.get(path, 1) - 1
        if self._copies[path] <= 0 and (self._latest is None or self._latest[1] != path):
            self._drop(path)

    def _drop(self, path: Path) -> None:
        self._copies.pop(path, None)
        path.unlink(missing_ok=True)
