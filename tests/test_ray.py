"""Jobs and experiment episodes on a local Ray instance of two CPUs, as on a cluster: a training job
publishes its model through the head, a DAgger job's pass reaches the project through the head, a
cancelled job stops promptly and a job whose worker dies fails saying so (neither publishing
anything), the navigation experiment's episodes in parallel give the serial run's results, and
another program joins the cluster by its address. Skipped when Ray (the ``ray`` extra) is not
installed.

The workloads are real and small: a copy of the taught loops project (its features cached), a few
epochs, a tenth of a lap of DAgger, episodes cut short by their time limit."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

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
    source = Path(str(projects)) / name
    root = tmp_path_factory.mktemp("ray") / name
    # Images, models and caches hard-linked (jobs add such files, never write into one); the database copied.
    shutil.copytree(source, root, copy_function=os.link, ignore=shutil.ignore_patterns("project.db*", "runs"))
    with ProjectStore.open(source) as store:
        store.copy_database(root / "project.db")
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


def _training(runner: JobRunner, job_id: int, timeout: float = 120.0) -> None:
    """Until the job is running and has reported an epoch (training, its caches read)."""
    deadline = time.monotonic() + timeout
    while (job := runner.status(job_id)).status in ("queued", "running") and job.epoch is None:
        assert time.monotonic() < deadline, f"job {job_id} still {job.status} at {job.progress:.2f} after {timeout} s"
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


def test_a_dagger_job_on_ray_adds_its_pass_through_the_head(runner: JobRunner, project: Path) -> None:
    with ProjectStore.open(project) as store:
        before = {p.id for p in store.passes("L2", include_discarded=True)}
    settings = {"iterations": 1, "laps_per_iteration": 0.1}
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


def test_a_cancelled_job_stops_promptly_and_a_job_whose_worker_dies_fails_saying_so(runner: JobRunner, project: Path) -> None:
    """Two jobs side by side, each training for minutes: one is cancelled, the other loses its
    worker (killed, as the kernel's out-of-memory killer would). Neither publishes anything."""
    models = _models(project)
    params = {"config": MANY_EPOCHS, "sim_views": False}
    cancelled, killed = (runner.submit("regression", {**params, "trajectory": t}) for t in ("L1", "L2"))
    for job_id in (cancelled, killed):
        _training(runner, job_id)
    log = (project / str(runner.status(killed).log)).read_text()
    pid = int(re.search(r"worker process (\d+)", log).group(1))  # type: ignore[union-attr]
    asked = time.monotonic()
    runner.cancel(cancelled)
    os.kill(pid, signal.SIGKILL)
    job = runner.wait(cancelled, timeout=60)
    # It stops at its next progress report, between batches; the cap is wide for a busy machine.
    assert job.status == "cancelled" and time.monotonic() - asked < 30.0, job
    assert (project / str(job.log)).read_text().rstrip().endswith("cancelled")
    job = runner.wait(killed, timeout=60)
    assert job.status == "failed" and job.error is not None, job
    assert f"worker process {pid}" in job.error and "died before it finished" in job.error and "start it again" in job.error
    assert runner.running() == [] and _models(project) == models


def test_experiment_episodes_in_parallel_on_ray_give_the_serial_results(project: Path, local_ray: None) -> None:
    """Each episode's spec is drawn first, from the seed; in parallel they drive the same."""
    from tng_studio.navigation.episode import EpisodeSettings
    from tng_studio.navigation.episodes_ray import RayEpisodes
    from tng_studio.navigation.experiments import NavigationExperiment, run_navigation

    # Episodes cut short by their time limit (a few seconds of real driving); L1->L2 has no path.
    short = EpisodeSettings(time_factor=0.1, time_margin_s=3.0)
    experiment = NavigationExperiment(seed=3, pairs=(("L2", "L2"), ("L1", "L2")))
    runs = []
    with ProjectStore.open(project) as store:
        for episodes in (None, RayEpisodes()):
            lines: list[str] = []
            folder, _ = run_navigation(store, experiment, lines.append, short, episodes=episodes)
            runs.append(json.loads((folder / "results.json").read_text()))
            assert len(lines) == 2, lines
    serial, parallel = ([{k: v for k, v in e.items() if k not in TIMINGS} for e in run["episodes"]] for run in runs)
    assert serial[0]["steps"] > 0 and serial[1]["reason"].startswith("the taught graph has no path")
    assert json.dumps(parallel, indent=1) == json.dumps(serial, indent=1)
    assert runs[0]["settings"] == runs[1]["settings"]
    assert not list((project / "cache" / "ray").glob("*.db"))


def test_episodes_are_handed_out_longest_planned_path_first(project: Path, loops: object) -> None:
    """So that the short ones are left for the end, when the other actors have nothing to do; a
    pair the graph cannot plan fails at once and goes last; equal lengths keep the specs' order."""
    from tng_studio.navigation.episode import EpisodeSpec
    from tng_studio.navigation.episodes_ray import longest_first

    specs = [
        EpisodeSpec("L1", 5.0, "L1", 10.0),  # 5 m
        EpisodeSpec("L1", 2.0, "L2", 8.0),  # no edge L1->L2: no plan
        EpisodeSpec("L2", 1.0, "L2", 31.0),  # 30 m
        EpisodeSpec("L1", 10.0, "L1", 5.0),  # round the loop: its length less 5 m
        EpisodeSpec("L2", 3.0, "L2", 33.0),  # 30 m
    ]
    with ProjectStore.open(project) as store:
        assert longest_first(store, loops, specs) == [3, 2, 4, 0, 1]  # type: ignore[arg-type]


def test_another_program_joins_the_cluster_by_its_address(local_ray: None) -> None:
    """As the studio's Evaluate tab runs the CLI: ``experiment --ray ADDRESS``, ADDRESS the studio's
    cluster (Ray checks a token there, which the joining program presents)."""
    from tng_studio.ray_cluster import cluster

    address = cluster().address
    join = "import sys; from tng_studio.ray_cluster import connect; print(connect(sys.argv[1]).describe())"
    env = {k: v for k, v in os.environ.items() if k != "RAY_AUTH_MODE"}
    done = subprocess.run([sys.executable, "-c", join, address], capture_output=True, text=True, timeout=120, env=env)
    assert done.returncode == 0 and done.stdout.strip() == f"Ray cluster at {address}: 1 node, 2 CPUs", done.stdout + done.stderr
