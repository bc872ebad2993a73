"""The Train tab: train what navigation needs with one button (:mod:`tng_studio.training_plan`), or one
model or one trajectory's controllers, as background jobs through :class:`~tng_studio.jobs.JobRunner`;
see them queued / running / done with progress bars and live loss plots; cancel one or all; read a
failed job's log; each model's score on its trajectory's held-out pass."""

from __future__ import annotations

import html
import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np
import viser
import viser.uplot as uplot

from tng_studio.errors import UsageError
from tng_studio.learning.models import metrics_summary
from tng_studio.store import Job, ProjectStore
from tng_studio.studio.callbacks import guarded, notify, set_value
from tng_studio.training_plan import CONTROLLER_KINDS, Plan, navigation_plan

if TYPE_CHECKING:
    from tng_studio.studio.server import Studio

NONE = "(none)"
CHOOSE = "(choose a trajectory)"
# Job kinds that train one trajectory's model (params {"trajectory": name}); the others are
# project-wide.
PER_TRAJECTORY = ("regression", "detection", "dagger", "detection_dagger")
DAGGER_KINDS = ("dagger", "detection_dagger")
# What "train this trajectory" runs: its controllers (DAgger is an alternative to plain regression).
TRAJECTORY_KINDS = ("regression", "detection")
LOG_TAIL_CHARS = 6000
CHART_MIN_S = 0.2  # loss plot updates at most 5 times a second
KIND_HINT = (
    "regression / detection: a trajectory's controller, which steers along it from the camera image (detection follows a "
    "box drawn toward the way ahead); classifier: tells which trajectory the camera is on; recogniser: recognises the "
    "marked intersections; dagger: improves a controller by letting it drive while the expert corrects it; "
    "features: caches the camera features the others learn from"
)
CONTROLLER_HINT = "regression (the default) or detection: the kind of controller trained for each trajectory and used to navigate"


def job_kinds() -> list[str]:
    """The job names the learning package registers (``tng_studio.learning.train.JOBS``)."""
    from tng_studio.learning.train import JOBS

    return sorted(JOBS)


def plan_html(plan: Plan) -> str:
    """What *Train what navigation needs* would queue, what is up to date and what cannot be trained yet."""
    parts = []
    if plan.jobs:
        parts.append(f"<b>to train</b>, in this order: {html.escape(', '.join(p.label for p in plan.jobs))}")
    if plan.under_way:
        parts.append(f"queued or running: {html.escape(', '.join(plan.under_way))}")
    if plan.current:
        parts.append(f"up to date: {html.escape(', '.join(plan.current))}")
    if plan.done:
        parts.append("<span class='tng-ok'>✓ everything navigation needs is trained and up to date</span>")
    text = "<br>".join(parts)
    warn = "".join(f'<div class="tng-warn">⚠ {html.escape(b)}</div>' for b in plan.blocked)
    return f'<div id="tng-plan" data-jobs="{len(plan.jobs)}" data-done="{int(plan.done)}"><div class="tng-status">{text}</div>{warn}</div>'


def _job_label(job: Job) -> str:
    t = job.params.get("trajectory")
    return f"job {job.id}: {job.kind}{' ' + str(t) if t else ''} — {job.status}"


class TrainPanel:
    def __init__(self, studio: Studio) -> None:
        self.studio = studio
        self.loop = studio.loop
        self.runner = studio.runner
        gui = studio.server.gui
        self._lock = threading.RLock()
        # Its own connection for the 5 Hz job and model listing (used under self._lock), so the
        # refresh never waits for the simulator thread.
        self._reader = ProjectStore.open(studio.store.root)
        self._kinds = job_kinds()
        self._events: dict[int, list[tuple[float, float]]] = {}
        self._event_after: dict[int, int] = {}
        self._chart_at = 0.0
        self._last_table = ""
        self._last_models = ""
        self._last_log: tuple[int, str, float] | None = None

        with gui.add_folder("Train for navigation"):
            self.controller = gui.add_dropdown("Controller kind", CONTROLLER_KINDS, initial_value="regression", hint=CONTROLLER_HINT)
            self.needed_btn = gui.add_button(
                "Train what navigation needs",
                icon=viser.Icon.PLAYER_PLAY,
                color="green",
                hint="The classifier, a controller per trajectory, the intersection recognisers: what is missing or older than its data",
            )
            self.cancel_all_btn = gui.add_button("Cancel all jobs", icon=viser.Icon.PLAYER_STOP, color="red")
            self.plan = gui.add_html("")
        with gui.add_folder("Train one model"):
            self.kind = gui.add_dropdown(
                "Model kind",
                tuple(self._kinds),
                initial_value="regression" if "regression" in self._kinds else self._kinds[0],
                hint=KIND_HINT,
            )
            self.trajectory = gui.add_dropdown("Trajectory to train", (CHOOSE,), initial_value=CHOOSE)
            self.one_btn = gui.add_button("Train this model", icon=viser.Icon.PLAYER_PLAY)
            self.traj_btn = gui.add_button("Train this trajectory's controllers", icon=viser.Icon.ROUTE)
        if studio.config.ray is not None:
            from tng_studio.ray_cluster import cluster

            where = f"Training and DAgger jobs run on the {cluster().describe()}; recording and proposing run here."
            gui.add_html(f'<div class="tng-status" id="tng-ray">{html.escape(where)}</div>')
        self.jobs_table = gui.add_html("")
        with gui.add_folder("Job"):
            self.job = gui.add_dropdown("Job", (NONE,), initial_value=NONE)
            self.progress = gui.add_progress_bar(0.0, animated=False, color="green")
            self.chart = gui.add_uplot(
                (np.zeros(1), np.zeros(1)),
                (uplot.Series(label="step"), uplot.Series(label="loss", stroke="#1f7a5a", width=2)),
                title="Training loss",
                scales={"x": uplot.Scale(time=False)},  # steps, not UNIX times (uPlot's default x axis is dates)
                aspect=2.0,
            )
            self.cancel_btn = gui.add_button("Cancel job", icon=viser.Icon.X, color="red")
            self.log = gui.add_html("")
        with gui.add_folder("Models"):
            self.models = gui.add_html("")

        self.needed_btn.on_click(guarded("Train what navigation needs")(self._train_needed))
        self.cancel_all_btn.on_click(guarded("Cancel all jobs")(self._cancel_all))
        self.controller.on_update(lambda e: self._show_plan())
        self.one_btn.on_click(guarded("Train")(self._train_one))
        self.traj_btn.on_click(guarded("Train")(self._train_trajectory))
        self.cancel_btn.on_click(guarded("Cancel job")(self._cancel))
        self.job.on_update(lambda e: self._select_job())
        self.refresh()

    # ---- starting -----------------------------------------------------------------------

    def _submit(self, kind: str, params: dict[str, Any]) -> int:
        job_id = self.runner.submit(kind, params)
        self._show_job(job_id)
        return job_id

    def _show_job(self, job_id: int) -> None:
        """Show ``job_id`` under *Job* (the operator just started it)."""
        self.tick()
        set_value(self.job, next((o for o in self.job.options if o.startswith(f"job {job_id}:")), self.job.value))
        self._select_job()

    def _train_one(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        kind = self.kind.value
        params: dict[str, Any] = {}
        if kind in PER_TRAJECTORY:
            if self.trajectory.value == CHOOSE:
                raise UsageError(
                    f"Trajectory to train: a {kind} model is trained per trajectory; choose one (record one first in the Teach tab)"
                )
            params["trajectory"] = self.trajectory.value
        if kind in DAGGER_KINDS:
            params["settings"] = {"iterations": 1}
        job_id = self._submit(kind, params)
        notify(event.client, "Training", f"job {job_id}: {kind} {params.get('trajectory', '')} queued", "green", 4)

    def _train_trajectory(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        name = self.trajectory.value
        if name == CHOOSE:
            raise UsageError("Trajectory to train: choose the trajectory whose controllers to train (record one first in the Teach tab)")
        kinds = [k for k in TRAJECTORY_KINDS if k in self._kinds]
        ids = [self._submit(k, {"trajectory": name}) for k in kinds]
        notify(event.client, "Training", f"{name}: jobs {', '.join(map(str, ids))} ({', '.join(kinds)}) queued", "green", 5)

    @property
    def controller_kind(self) -> str:
        return str(self.controller.value)

    def needed(self) -> Plan:
        """What navigation needs and is missing or stale, with the chosen controller kind."""
        with self._lock:
            return navigation_plan(self._reader, (self.controller_kind,))

    def train_needed(self, client: viser.ClientHandle | None) -> list[int]:
        """Queue the jobs of :meth:`needed` (after any still queued or running), telling ``client``
        what was queued and what cannot be trained yet; returns the job ids."""
        plan = self.needed()
        blocked = f" Not yet: {'; '.join(plan.blocked)}" if plan.blocked else ""
        if not plan.jobs:
            if plan.blocked:
                raise UsageError(f"Train what navigation needs: nothing can be trained yet.{blocked}")
            notify(client, "Training", "everything navigation needs is trained and up to date", "gray", 5)
            return []
        ids = [self.runner.submit(p.kind, p.params) for p in plan.jobs]
        self._show_job(ids[0])  # the first runs first
        self._show_plan()
        text = ", ".join(f"{p.label} ({p.why})" for p in plan.jobs)
        notify(client, "Training", f"jobs {', '.join(map(str, ids))} queued, in this order: {text}.{blocked}", "green", 10)
        return ids

    def _train_needed(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        self.train_needed(event.client)

    def _cancel_all(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        jobs = self.runner.cancel_all()
        self.tick()
        if not jobs:
            notify(event.client, "Cancel all jobs", "no job is queued or running", "gray", 4)
            return
        notify(event.client, "Cancel all jobs", f"jobs {', '.join(str(j.id) for j in jobs)} cancelled", "orange", 5)

    def _cancel(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        job_id = self._selected_id()
        if job_id is None:
            raise UsageError("Job: no job selected")
        job = self.runner.cancel(job_id)
        notify(event.client, "Cancel job", f"job {job_id}: {job.status}", "orange", 4)

    # ---- refresh ------------------------------------------------------------------------

    def refresh(self, select: str | None = None) -> None:
        """The project changed: the trajectories to choose from, the plan and the models (the
        dropdown keeps its value while it is an option, else shows the placeholder)."""
        with self._lock:
            names = [t.name for t in self._reader.trajectories()]
        opts = (CHOOSE, *names)
        keep = self.trajectory.value
        self.trajectory.options = opts
        set_value(self.trajectory, keep if keep in opts else CHOOSE)
        self._show_plan()
        with self._lock:
            self._update_models()
        self.tick()

    def _show_plan(self) -> None:
        content = plan_html(self.needed())
        if self.plan.content != content:
            self.plan.content = content

    def _selected_id(self) -> int | None:
        v = self.job.value
        if not v.startswith("job "):
            return None
        return int(v.split(":")[0].removeprefix("job "))

    def _select_job(self) -> None:
        self._chart_at = 0.0
        self._last_log = None
        self.tick()

    def tick(self) -> None:
        with self._lock:
            self.runner.poll()
            jobs = self.runner_jobs()
            self._update_table(jobs)
            job_id = self._selected_id()
            job = next((j for j in jobs if j.id == job_id), None)
            if job is not None:
                self._update_job(job)

    def runner_jobs(self) -> list[Job]:
        return self._reader.jobs()

    def close(self) -> None:
        with self._lock:
            self._reader.close()

    def _update_table(self, jobs: list[Job]) -> None:
        rows = []
        for j in reversed(jobs[-12:]):
            pct = round(j.progress * 100)
            bar = f'<div class="tng-bar"><div style="width:{pct}%"></div></div>'
            t = html.escape(str(j.params.get("trajectory", "")))
            rows.append(
                f'<tr data-job="{j.id}" data-status="{j.status}" data-progress="{pct}"><td>{j.id}</td>'
                f"<td>{html.escape(j.kind)}</td><td>{t}</td><td>{j.status}</td><td style='width:30%'>{bar}</td><td>{pct}%</td></tr>"
            )
        table = (
            '<table class="tng-table" id="tng-jobs"><tr><th>job</th><th>kind</th><th>trajectory</th><th>status</th>'
            "<th>progress</th><th></th></tr>" + ("".join(rows) or "<tr><td colspan=6>no jobs yet</td></tr>") + "</table>"
        )
        if table != self._last_table:
            self._last_table = table
            self.jobs_table.content = table
            options = (NONE, *(_job_label(j) for j in reversed(jobs)))
            selected = self._selected_id()
            self.job.options = options
            set_value(self.job, next((o for o in options if selected is not None and o.startswith(f"job {selected}:")), NONE))

    def _update_job(self, job: Job) -> None:
        set_value(self.progress, round(job.progress * 100, 1))
        self.progress.animated = job.status in ("running", "queued", "cancelling")
        self.progress.color = "red" if job.status == "failed" else "gray" if job.status == "cancelled" else "green"
        self.cancel_btn.disabled = job.status not in ("queued", "running")
        now = time.monotonic()
        if now - self._chart_at >= CHART_MIN_S:
            self._chart_at = now
            after = self._event_after.get(job.id, 0)
            new = self.runner.events(job.id, after)
            if new:
                self._event_after[job.id] = new[-1].id
                self._events.setdefault(job.id, []).extend((e.progress, e.loss) for e in new if e.loss is not None)
            points = self._events.get(job.id, [])
            if points:
                xs = np.arange(len(points), dtype=np.float64)
                self.chart.data = (xs, np.array([p[1] for p in points], np.float64))
            else:
                self.chart.data = (np.zeros(1), np.zeros(1))
        key = (job.id, job.status, job.progress)
        if key != self._last_log:
            self._last_log = key
            self.log.content = self._log_html(job)

    def _log_html(self, job: Job) -> str:
        head = f"<b>job {job.id}</b> {html.escape(job.kind)}: {job.status}, {job.progress * 100:.0f}%"
        if job.loss is not None:
            head += f", epoch {job.epoch}, loss {job.loss:.4f}"
        error = f'<div class="tng-warn" id="tng-job-error">{html.escape(job.error)}</div>' if job.error else ""
        text = ""
        if job.log:
            try:
                text = (self.studio.store.root / job.log).read_text(encoding="utf-8", errors="replace")[-LOG_TAIL_CHARS:]
            except OSError:
                text = ""
        return f'<div class="tng-status" id="tng-job">{head}</div>{error}<div class="tng-log" id="tng-job-log">{html.escape(text)}</div>'

    def _update_models(self) -> None:
        names = {t.id: t.name for t in self._reader.trajectories()}
        models = self._reader.models()
        rows = "".join(
            f"<tr><td>{m.id}</td><td>{html.escape(m.kind)}</td>"
            f"<td>{html.escape(names.get(m.trajectory_id, '-') if m.trajectory_id else 'all')}</td>"
            f"<td>{time.strftime('%H:%M:%S', time.localtime(m.created))}</td>"
            f"<td>{html.escape(metrics_summary(m.kind, m.metrics))}</td></tr>"
            for m in models
        )
        table = (
            '<table class="tng-table" id="tng-models"><tr><th>id</th><th>kind</th><th>trajectory</th><th>trained</th>'
            '<th title="each trajectory\'s last pass is held out from training and scores the model">score on the held-out pass</th></tr>'
            + (rows or "<tr><td colspan=5>no models yet</td></tr>")
            + "</table>"
        )
        if table != self._last_models:
            self._last_models = table
            self.models.content = table
