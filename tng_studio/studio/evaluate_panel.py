"""The Evaluate tab: the paper's two experiments run from the browser as background processes of the
CLI (``python -m tng_studio experiment navigation|controllers --project P [--quick]``), with their
progress lines, then the report's tables (``report.md`` as markdown) and the PA heatmap and the map
of driven paths (``pa.png``, ``map.png``). Earlier runs of the project can be shown again.

The experiment is refused before it starts, naming the fix, when the project's world does not fit
it (Table 1, controllers: the ``loops`` world; navigation: a project whose trajectories are its
world's routes, as ``record --all`` makes them) or models are missing.
"""

from __future__ import annotations

import collections
import html
import os
import re
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
import viser

from tng_studio.errors import UsageError
from tng_studio.store import ProjectStore
from tng_studio.studio.callbacks import guarded, notify, set_value

if TYPE_CHECKING:
    from tng_studio.studio.server import Studio

NONE = "(no runs yet)"
LOG_LINES = 40
RESCAN_S = 2.0  # how often the project's runs/ folder is listed for new reports


@dataclass(frozen=True)
class Experiment:
    name: str  # the CLI's experiment name
    label: str
    world: str | None  # the world it runs in; None: any world whose trajectories are its routes
    what: str


EXPERIMENTS = (
    Experiment("navigation", "navigation — from every trajectory to every other", None, "every ordered pair, under pedestrians"),
    Experiment(
        "controllers", "controllers — laps of each loop (loops world)", "loops", "laps of every loop, before and after 'four weeks later'"
    ),
)
CONTROLLER_KINDS = ("regression", "detection")
# The paper's names for them, in the dropdown's tooltip (the UI says what they do).
EXPERIMENTS_HINT = "navigation: the paper's Table 2 (navigation between trajectories); controllers: its Table 1 (trajectory following)"


def experiment_command(store: ProjectStore, experiment: Experiment, quick: bool, ray: str | None = None) -> tuple[list[str], str]:
    """The CLI command for ``experiment`` on ``store``'s project, and a note of what it will run;
    with ``ray`` (the address of the studio's Ray cluster) its navigation episodes run there.

    Raises:
        UsageError: the project's world does not fit the experiment, or a model it needs is missing
            (naming the train command).
    """
    project = store.name
    if experiment.world is None:
        from sim.world import load_world
        from tng_studio.navigation.bundle import NavigationError
        from tng_studio.navigation.experiments import check_trajectories_are_routes

        try:
            check_trajectories_are_routes(store, load_world(store.world))
        except NavigationError as exc:
            raise UsageError(f"Experiment {experiment.name}: {exc}") from exc
    elif store.world != experiment.world:
        raise UsageError(
            f"Experiment {experiment.name}: project {project!r} is of world {store.world!r}, and this experiment runs in "
            f"the {experiment.world!r} world; open a project of {experiment.world!r} "
            f"(tng-studio serve --project NAME --world {experiment.world}) or pick the other experiment"
        )
    trajectories = [t for t in store.trajectories() if any(p.status == "complete" for p in store.passes(t.id))]
    if not trajectories:
        raise UsageError(f"Experiment {experiment.name}: project {project!r} has no recorded trajectory; teach and train first")
    models = store.models()

    def untrained(kind: str) -> list[str]:
        ids = {m.trajectory_id for m in models if m.kind == kind}
        return [t.name for t in trajectories if t.id not in ids]

    args = [sys.executable, "-m", "tng_studio", "experiment", experiment.name, "--project", project]
    if quick:
        args.append("--quick")
    if ray is not None:
        args += ["--ray", ray]
    if experiment.name == "controllers":
        kinds = [k for k in CONTROLLER_KINDS if not untrained(k)]
        if not kinds:
            missing = ", ".join(untrained("regression"))
            raise UsageError(
                f"Experiment controllers: no trajectory has a controller of every loop ({missing} without a regression "
                f"controller); train them (Train tab, or tng-studio train --project {project} --kind regression)"
            )
        args += ["--controllers", ",".join(kinds)]
        skipped = [k for k in CONTROLLER_KINDS if k not in kinds]
        note = f"controllers {', '.join(kinds)}" + (f" ({', '.join(skipped)} not trained for every loop: skipped)" if skipped else "")
        return args, note
    if len(trajectories) < 2:
        raise UsageError(f"Experiment navigation: project {project!r} has one recorded trajectory; it needs two or more (pairs)")
    if not any(m.kind == "classifier" for m in models):
        raise UsageError(
            f"Experiment navigation: no trajectory classifier; train it (tng-studio train --project {project} --kind classifier)"
        )
    no_controller = untrained("regression")
    if no_controller:
        raise UsageError(
            f"Experiment navigation: no regression controller for {', '.join(no_controller)}; "
            f"train them (tng-studio train --project {project} --kind regression)"
        )
    if store.edges() and not any(m.kind == "recogniser" for m in models):
        raise UsageError(
            f"Experiment navigation: the graph's edges have no trained recognisers; "
            f"train them (tng-studio train --project {project} --kind recogniser)"
        )
    return args, f"{len(trajectories)} trajectories, {len(store.edges())} edges"


def report_markdown(folder: Path) -> tuple[str, list[Path]]:
    """``report.md`` without its image lines (the images are shown as GUI images), and the images."""
    text = (folder / "report.md").read_text(encoding="utf-8")
    images = [folder / m for m in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)]
    body = re.sub(r"^!\[[^\]]*\]\([^)]+\)\s*$", "", text, flags=re.MULTILINE).strip()
    # A narrow panel: the report's title and section headings two levels smaller.
    body = re.sub(r"^(#{1,4}) ", lambda m: "#" * (len(m.group(1)) + 2) + " ", body, flags=re.MULTILINE)
    return body, [p for p in images if p.is_file() and p.parent == folder]


class EvaluatePanel:
    def __init__(self, studio: Studio) -> None:
        self.studio = studio
        self.root = studio.store.root
        gui = studio.server.gui
        self._lock = threading.Lock()
        self._reader = ProjectStore.open(self.root)
        self._proc: subprocess.Popen[str] | None = None
        self._lines: collections.deque[str] = collections.deque(maxlen=LOG_LINES)
        self._state = "idle"  # idle, running, done, failed, cancelled
        self._started = 0.0
        self._ended: float | None = None
        self._what = ""
        self._client: viser.ClientHandle | None = None
        self._last_log = ""
        self._finished_folder: Path | None = None
        self._shown: Path | None = None
        self._scanned = time.monotonic()

        labels = tuple(e.label for e in EXPERIMENTS)
        default = next((e.label for e in EXPERIMENTS if e.world == studio.store.world), labels[0])  # else navigation
        self.experiment = gui.add_dropdown("Experiment", labels, initial_value=default, hint=EXPERIMENTS_HINT)
        self.quick = gui.add_checkbox("Quick (a few episodes: minutes)", initial_value=True)
        self.run_btn = gui.add_button("Run experiment", icon=viser.Icon.PLAYER_PLAY, color="green")
        self.cancel_btn = gui.add_button("Cancel experiment", icon=viser.Icon.X, color="red", disabled=True)
        self.progress = gui.add_html(self._progress_html())
        self.run = gui.add_dropdown("Run", (NONE,), initial_value=NONE)
        self.report = gui.add_markdown("")
        self.pa_image = gui.add_image(np.full((4, 4, 3), 255, np.uint8), label="PA", format="png", visible=False)
        self.map_image = gui.add_image(np.full((4, 4, 3), 255, np.uint8), label="Map", format="png", visible=False)

        self.run_btn.on_click(guarded("Run experiment")(self._run))
        self.cancel_btn.on_click(guarded("Cancel experiment")(self._cancel))
        self.run.on_update(guarded("Run")(lambda e: self._show_run()))
        self.refresh()

    # ---- running ----------------------------------------------------------------------------

    def _selected(self) -> Experiment:
        return next(e for e in EXPERIMENTS if e.label == self.experiment.value)

    def _run(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        with self._lock:
            if self._proc is not None and self._proc.poll() is None:
                raise UsageError(f"Run experiment: {self._what} is running; wait for it or press Cancel experiment")
        experiment = self._selected()
        quick = bool(self.quick.value)
        ray = None
        if self.studio.config.ray is not None:
            from tng_studio.ray_cluster import cluster

            ray = cluster().address  # the studio's own cluster, whichever way it was found
        with self._lock:
            args, note = experiment_command(self._reader, experiment, quick, ray)
        env = {**os.environ, "TNG_PROJECTS": str(self.root.resolve().parent), "PYTHONUNBUFFERED": "1"}
        proc = subprocess.Popen(
            args, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1, stdin=subprocess.DEVNULL
        )
        what = f"{experiment.name}{' --quick' if quick else ''}"
        with self._lock:
            self._proc, self._state, self._started, self._what = proc, "running", time.monotonic(), what
            self._ended = None
            self._client, self._finished_folder = event.client, None
            self._lines.clear()
            self._lines.append(f"$ tng-studio experiment {what} --project {self.studio.store.name}   ({note})")
        threading.Thread(target=self._read, args=(proc,), name="tng-experiment", daemon=True).start()
        notify(event.client, "Experiment started", f"{what}: {experiment.what}; {note}", "blue", 5)
        self.tick()

    def _read(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stdout is not None
        folder = None
        for line in proc.stdout:
            line = line.rstrip()
            if not line or "pybullet build time" in line:
                continue
            for part in line.split("\r"):
                if part.strip():
                    with self._lock:
                        self._lines.append(part.strip())
            m = re.match(r"report: (.+report\.md)$", line.strip())
            if m:
                folder = Path(m.group(1)).parent
        rc = proc.wait()
        with self._lock:
            if self._proc is not proc:
                return
            self._ended = time.monotonic()
            if self._state == "cancelled":
                pass
            elif rc == 0:
                self._state = "done"
                self._finished_folder = self.root / "runs" / folder.name if folder is not None else None
            else:
                self._state = "failed"
                self._lines.append(f"(exit status {rc})")
            client, state = self._client, self._state
        if state == "done":
            notify(client, "Experiment finished", f"{self._what}: report below", "green", 6)
        elif state == "failed":
            tail = next(
                (ln for ln in reversed(self._lines) if "Error" in ln or "error" in ln), self._lines[-2] if len(self._lines) > 1 else ""
            )
            notify(client, "Experiment failed", f"{self._what}: {tail}", "red", 20)
        self.refresh()

    def _cancel(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        with self._lock:
            proc = self._proc
            if proc is None or proc.poll() is not None:
                raise UsageError("Cancel experiment: no experiment is running")
            self._state = "cancelled"
            self._lines.append("(cancelled)")
        proc.terminate()
        notify(event.client, "Experiment cancelled", self._what, "gray", 4)

    # ---- showing ----------------------------------------------------------------------------

    def _runs(self) -> list[Path]:
        runs = self.root / "runs"
        if not runs.is_dir():
            return []
        found = [p for p in runs.iterdir() if (p / "report.md").is_file()]
        return sorted(found, key=lambda p: p.stat().st_mtime, reverse=True)

    def refresh(self, select: str | None = None) -> None:
        runs = [p.name for p in self._runs()]
        with self._lock:
            finished, self._finished_folder = self._finished_folder, None
        options = tuple(runs) or (NONE,)
        new = [r for r in runs if r not in self.run.options]
        self.run.options = options
        if finished is not None and finished.name in runs:
            set_value(self.run, finished.name)
        elif new and NONE not in new:  # a run finished (here or from a terminal): show the newest
            set_value(self.run, new[0])
        elif self.run.value not in options:
            set_value(self.run, options[0])
        self._show_run()
        self.tick()

    def _show_run(self) -> None:
        name = self.run.value
        folder = self.root / "runs" / name
        if name == NONE or not (folder / "report.md").is_file():
            self.report.content = "*No experiment run yet: choose one above and press* **Run experiment**."
            self.pa_image.visible = self.map_image.visible = False
            self._shown = None
            return
        if folder == self._shown:
            return
        self._shown = folder
        body, images = report_markdown(folder)
        self.report.content = body
        for handle, stem in ((self.pa_image, "pa"), (self.map_image, "map")):
            path = next((p for p in images if p.stem == stem), folder / f"{stem}.png")
            data = cv2.imread(str(path), cv2.IMREAD_COLOR) if path.is_file() else None
            if data is None:
                handle.visible = False
                continue
            handle.image = np.ascontiguousarray(data[:, :, ::-1])
            handle.label = f"{'PA heatmap' if stem == 'pa' else 'Driven paths (blue autonomous, red safety driver)'} — {name}"
            handle.visible = True

    def _progress_html(self) -> str:
        with self._lock:
            state, lines, started, what, ended = self._state, list(self._lines), self._started, self._what, self._ended
        if state == "idle":
            return '<div class="tng-status" id="tng-eval" data-state="idle">No experiment running.</div>'
        took = (ended or time.monotonic()) - started
        pill = {"running": "tng-drive", "done": "tng-drive", "failed": "tng-rec", "cancelled": "tng-idle"}[state]
        head = f'<span class="tng-pill {pill}">{state}</span> {html.escape(what)} · {int(took // 60)}:{int(took % 60):02d}'
        log = html.escape("\n".join(lines))
        return f'<div id="tng-eval" data-state="{state}"><div class="tng-status">{head}</div><div class="tng-log">{log}</div></div>'

    def tick(self) -> None:
        now = time.monotonic()
        if now - self._scanned > RESCAN_S:  # runs written by the CLI in a terminal appear too
            self._scanned = now
            names = tuple(p.name for p in self._runs()) or (NONE,)
            if names != tuple(self.run.options):
                self.refresh()
                return
        with self._lock:
            running = self._proc is not None and self._proc.poll() is None
        if self.cancel_btn.disabled == running:  # assign only a change: each is a message to every browser
            self.cancel_btn.disabled = not running
            self.run_btn.disabled = running
        text = self._progress_html()  # its clock changes once a second: sent only when it changed
        if text != self._last_log:
            self._last_log = text
            self.progress.content = text

    def close(self) -> None:
        with self._lock:
            proc = self._proc
            if proc is not None and proc.poll() is None:
                self._state = "cancelled"
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
        with self._lock:
            self._reader.close()
