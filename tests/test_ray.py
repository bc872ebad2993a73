"""Jobs and experiment episodes on a local Ray instance of two CPUs, as on a cluster: a training job
publishes its model through the head, a cancelled job stops promptly and publishes nothing, a job
whose worker dies fails saying so, a DAgger job's pass reaches the project through the head, and
the navigation experiment's episodes in parallel give the serial run's results. Skipped when Ray
(the ``ray`` extra) is not installed.

The workloads are real and small: a copy of the taught loops project (its features cached), a few
epochs, a fifth of a lap of DAgger, episodes cut short by their time limit."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import time
from pathlib import Path
from typing import Any

import pytest

from tng_studio.job_kinds import studio_runner
from tng_studio.jobs import JobRunner
from tng_studio.store import ProjectStore

ray = pytest.importorskip("ray")

# Wall-clock measurements of the machine, not of the episode: they differ between any two runs.
TIMINGS = ("wall_s", "goal_s", "real_time_factor", "loop_real_time_factor")
FEW_EPOCHS = {"epochs": 2, "samples_per_epoch": 512}
MANY_EPOCHS = {"epochs": 5000, "samples_per_epoch": 256}  # minutes of training: it only ends if stopped


@pytest.fixture(scope="module")
def local_ray():  # type: ignore[no-untyped-def]
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def project(taught_loops: tuple[Path, str], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A copy of the taught loops project (L1 three passes, L2 two; regression controllers and the
    classifier trained, their features cached): the jobs below add models and passes to it."""
    projects, name = taught_loops
    root = tmp_path_factory.mktemp("ray") / name
    shutil.copytree(Path(str(projects)) / name, root)
    return root


@pytest.fixture
def runner(project: Path, local_ray: None):  # type: ignore[no-untyped-def]
    r = studio_runner(project, "auto")
    yield r
    r.close()
    assert not list((project / "cache" / "ray").glob("*.db")), "the runner leaves no database copies behind"


def _models(project: Path) -> list[int]:
    with ProjectStore.open(project) as store:
        return [m.id for m in store.models(current_only=False)]


def _wait_for(runner: JobRunner, job_id: int, until: float, timeout: float = 120.0) -> None:
    """Until the job is running and past ``until`` of its progress (training, the caches done)."""
    deadline = time.monotonic() + timeout
    while (job := runner.status(job_id)).status in ("queued", "running") and job.progress < until:
        assert time.monotonic() < deadline, f"job {job_id} still at {job.progress:.2f} after {timeout} s"
        time.sleep(0.1)
    assert job.status == "running", (job.status, job.error)


def test_a_training_job_on_ray_publishes_its_model_through_the_head(runner: JobRunner, project: Path) -> None:
    job_id = runner.submit("regression", {"trajectory": "L2", "config": FEW_EPOCHS})
    job = runner.wait(job_id, timeout=180)
    assert job.status == "done", job.error
    # The head writes the project: its pid is the job's, its log and the model file are the project's.
    assert job.pid == os.getpid() and job.model_id is not None
    log = (project / str(job.log)).read_text()
    assert re.search(rf"job {job_id}: regression .* on Ray node \S+, worker process \d+", log.splitlines()[0]), log
    assert "training on" in log and log.rstrip().endswith("done")
    events = runner.events(job_id)
    assert events[-1].progress == 1.0 and any(e.loss is not None for e in events)
    with ProjectStore.open(project) as store:
        model = store.model(job.model_id)
        assert (model.kind, model.trajectory_id) == ("regression", store.trajectory("L2").id)
        assert (project / model.path).is_file() and model.meta["sha256"]
    assert not list((project / "models").glob(".*.tmp"))


def test_a_cancelled_job_on_ray_stops_promptly_and_publishes_nothing(runner: JobRunner, project: Path) -> None:
    models = _models(project)
    job_id = runner.submit("regression", {"trajectory": "L1", "config": MANY_EPOCHS})
    _wait_for(runner, job_id, 0.26)
    asked = time.monotonic()
    runner.cancel(job_id)
    job = runner.wait(job_id, timeout=60)
    took = time.monotonic() - asked
    # It stops at its next progress report, between batches; the cap is wide for a busy machine.
    assert job.status == "cancelled" and took < 30.0, (job.status, took)
    assert runner.running() == []
    assert (project / str(job.log)).read_text().rstrip().endswith("cancelled")
    assert job.model_id is None and _models(project) == models


def test_a_dagger_job_on_ray_adds_its_pass_through_the_head(runner: JobRunner, project: Path) -> None:
    with ProjectStore.open(project) as store:
        before = {p.id for p in store.passes("L2", include_discarded=True)}
    settings = {"iterations": 1, "laps_per_iteration": 0.2}
    job_id = runner.submit("dagger", {"trajectory": "L2", "settings": settings, "sim_views": False, "config": FEW_EPOCHS})
    job = runner.wait(job_id, timeout=300)
    assert job.status == "done", job.error
    with ProjectStore.open(project) as store:
        new = [p for p in store.passes("L2", include_discarded=True) if p.id not in before]
        assert [(p.driver, p.status) for p in new] == [("dagger", "complete")], new
        frames = store.frames(new[0].id)
        assert len(frames) == new[0].frame_count > 10
        assert all((project / f.image).is_file() and f.image.startswith(f"images/{new[0].id:06d}/") for f in frames)
        # The controller was trained again on it, by the same job.
        assert job.model_id is not None and store.model(job.model_id).trajectory_id == store.trajectory("L2").id
    assert "DAgger iteration 1:" in (project / str(job.log)).read_text()


def test_a_job_whose_ray_worker_dies_fails_saying_so(runner: JobRunner, project: Path) -> None:
    models = _models(project)
    job_id = runner.submit("regression", {"trajectory": "L1", "config": MANY_EPOCHS})
    _wait_for(runner, job_id, 0.26)
    log = (project / str(runner.status(job_id).log)).read_text()
    pid = int(re.search(r"worker process (\d+)", log).group(1))  # type: ignore[union-attr]
    os.kill(pid, signal.SIGKILL)  # as the kernel's out-of-memory killer would
    job = runner.wait(job_id, timeout=60)
    assert job.status == "failed" and job.error is not None, job
    assert f"worker process {pid}" in job.error and "died before it finished" in job.error and "start it again" in job.error
    assert runner.running() == [] and _models(project) == models


def test_experiment_episodes_in_parallel_on_ray_give_the_serial_results(project: Path, local_ray: None) -> None:
    """Each episode's spec is drawn first, from the seed; in parallel they drive the same."""
    from tng_studio.navigation.episode import EpisodeSettings
    from tng_studio.navigation.episodes_ray import RayEpisodes
    from tng_studio.navigation.experiments import NavigationExperiment, run_navigation

    # Episodes cut short by their time limit (real driving, a few seconds each); L1->L2 has no path.
    short = EpisodeSettings(time_factor=0.1, time_margin_s=3.0)
    experiment = NavigationExperiment(seed=3, pairs=(("L1", "L1"), ("L2", "L2"), ("L1", "L2")))
    runs = []
    with ProjectStore.open(project) as store:
        for episodes in (None, RayEpisodes()):
            lines: list[str] = []
            folder, _ = run_navigation(store, experiment, lines.append, settings=short, episodes=episodes)
            runs.append(json.loads((folder / "results.json").read_text()))
            assert len(lines) == 3
    serial, parallel = ([{k: v for k, v in e.items() if k not in TIMINGS} for e in run["episodes"]] for run in runs)
    assert [e["steps"] for e in serial][:2] != [0, 0] and serial[2]["reason"].startswith("the taught graph has no path")
    assert json.dumps(parallel, indent=1) == json.dumps(serial, indent=1)
    assert runs[0]["settings"] == runs[1]["settings"]
    assert not list((project / "cache" / "ray").glob("*.db"))


def test_the_studio_on_ray_runs_jobs_there_and_its_experiments_join_its_cluster(project: Path, local_ray: None, cli: Any) -> None:
    """The Train tab's runner is the Ray one; the Evaluate tab's command joins the studio's cluster by
    its address (here run as the tab runs it: the CLI in a process of its own)."""
    from tng_studio.jobs_ray import RayJobRunner
    from tng_studio.ray_cluster import cluster
    from tng_studio.studio import Studio, StudioConfig
    from tng_studio.studio.evaluate_panel import EXPERIMENTS, experiment_command

    studio = Studio.start(StudioConfig(root=project, host="127.0.0.1", port=0, ray="auto"))
    try:
        assert isinstance(studio.runner, RayJobRunner)
        navigation = next(e for e in EXPERIMENTS if e.name == "navigation")
        args, _ = experiment_command(studio.store, navigation, quick=True, ray=cluster().address)
    finally:
        studio.close()
    assert args[-2:] == ["--ray", cluster().address]
    # L1 -> L2 has no path in this graph: the episode ends at once, after the actor loaded the models.
    done = cli(*args[3:-2], "--pairs", "L1-L2", "--ray", cluster().address, projects=project.parent, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    assert f"episodes in parallel on the Ray cluster at {cluster().address}" in done.stdout
    assert "[1/1] L1->L2: FAILED" in done.stdout and "no path" in done.stdout
