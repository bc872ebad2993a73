"""The built-in demo on first run: ``tng-studio serve`` with no ``--project`` opens the project
``demo``; when it has nothing recorded yet, the studio fills it in the background so that the first
command lands in a studio where a goal can be clicked.

Two stages, both ordinary jobs (they show in the Train tab with progress bars, and can be cancelled
there): a ``record`` job — the scripted expert drives three passes of every route of the office,
marking intersections and goals where the routes meet, as ``tng-studio record --all`` does — and then
the training jobs navigation needs, as the Train tab's *Train what navigation needs* queues them
(classifier, regression controllers, recognisers; the detection controller and DAgger are one click
away in the Train tab). Each finished pass reaches the map and the lists through the store's revision. Meanwhile the
operator can look around and drive; a banner above the tabs says what is happening.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from tng_studio.store import ProjectStore
from tng_studio.training_plan import navigation_plan

if TYPE_CHECKING:
    from tng_studio.studio.server import Studio

POLL_S = 1.0


class DemoBuilder:
    """Fills an empty demo project (see the module docstring); a panel of the studio."""

    def __init__(self, studio: Studio) -> None:
        self.studio = studio
        self.runner = studio.runner
        self._reader = ProjectStore.open(studio.store.root)
        self._polled = 0.0
        self.record_job: int | None = None
        self.train_jobs: list[int] = []
        self.stage = "idle"
        self.banner = studio.server.gui.add_markdown("")
        if not self._reader.trajectories() and not self._reader.jobs():
            cfg = studio.config
            params: dict[str, object] = {"passes": cfg.demo_passes}
            if cfg.demo_routes:
                params["routes"] = list(cfg.demo_routes)
            self.record_job = self.runner.submit("record", params)
            self.stage = "recording"
            self._show(
                f"**Preparing the demo** (first run): the expert is recording {cfg.demo_passes} passes of "
                f"{'the routes ' + ', '.join(cfg.demo_routes) if cfg.demo_routes else 'every route'} of the "
                f"{studio.world.name} world (job {self.record_job}), then the models train. You can look around and "
                "drive meanwhile; progress is in the Train tab."
            )

    def _show(self, text: str) -> None:
        if self.banner.content != text:  # each assignment is a message to every browser
            self.banner.content = text

    def refresh(self, select: str | None = None) -> None:
        pass

    def tick(self) -> None:
        now = time.monotonic()
        if self.stage in ("idle", "ready", "stopped") or now - self._polled < POLL_S:
            return
        self._polled = now  # only the UI ticker thread calls tick: no lock needed
        if self.stage == "recording":
            self._tick_recording()
        elif self.stage == "training":
            self._tick_training()

    def _tick_recording(self) -> None:
        assert self.record_job is not None
        job = self.runner.status(self.record_job)
        passes = len([p for p in self._reader.passes() if p.status == "complete"])
        if job.status == "done":
            plan = navigation_plan(self._reader).jobs  # what the Train tab's "Train what navigation needs" queues
            self.train_jobs = [self.runner.submit(p.kind, p.params) for p in plan]
            self.stage = "training"
            self._show(
                f"**Preparing the demo**: {passes} passes recorded; training {len(self.train_jobs)} models "
                f"(jobs {', '.join(map(str, self.train_jobs))}, progress in the Train tab)."
            )
        elif job.status in ("failed", "cancelled"):
            self.stage = "stopped"
            self._show(f"**Demo recording {job.status}** (job {job.id}): {job.error or 'see its log in the Train tab'}.")
        else:
            self._show(
                f"**Preparing the demo** (first run): the expert is recording the routes, "
                f"{100 * job.progress:.0f}% ({passes} passes done; job {job.id}). You can look around and drive meanwhile."
            )

    def _tick_training(self) -> None:
        jobs = [self.runner.status(j) for j in self.train_jobs]
        ended = [j for j in jobs if j.status in ("done", "failed", "cancelled")]
        bad = [j for j in jobs if j.status in ("failed", "cancelled")]
        if len(ended) < len(jobs):
            running = next((j for j in jobs if j.status == "running"), None)
            now = f"; now {running.kind} {running.params.get('trajectory', '')}".rstrip() if running else ""
            self._show(f"**Preparing the demo**: training, {len(ended)} of {len(jobs)} models done{now}. Progress in the Train tab.")
            return
        if bad:
            self.stage = "stopped"
            names = ", ".join(f"job {j.id} ({j.kind}) {j.status}" for j in bad)
            self._show(f"**Demo training incomplete**: {names}; see the logs in the Train tab and start them again there.")
        else:
            self.stage = "ready"
            self._show(
                "**The demo is ready**: open the Navigate tab and click a goal image to send the robot there. "
                "(Teach your own routes in the Teach tab.)"
            )

    def close(self) -> None:
        self._reader.close()
