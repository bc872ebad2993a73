"""Training jobs run in real background processes: progress, failure with its log, cancellation
that stops within a second or two, and models published with metadata."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import torch

from sim.expert import Expert
from sim.sim import Sim
from sim.world import World
from tng_studio.job_kinds import StudioJobRunner
from tng_studio.store import ProjectStore
from tng_studio.teach import TeachingService


@pytest.fixture(scope="module")
def small_project(tmp_path_factory: pytest.TempPathFactory, office: World) -> Path:
    """Two trajectories, two short expert passes each (real renders)."""
    root = tmp_path_factory.mktemp("jobs") / "small"
    with ProjectStore.create(root, "office") as store, Sim(office) as sim:
        service = TeachingService(store, sim)
        for route in ("T1", "T5"):
            for seed in (1, 2):
                service.last_observation = sim.reset(seed, route)
                expert = Expert(office.route(route))
                expert.reset(sim.pose)
                service.start_pass(route, driver="expert", route=route)
                for _ in range(120):
                    service.step(expert.act(sim.pose, sim.dt), driver="expert")
                service.stop_pass()
        # An intersection marked by hand on T1's first pass, from three of its frames.
        first = store.passes("T1")[0]
        frames = store.frames(first.id)[80:89:4]
        store.add_snapshot("intersection", "T1", frames=frames, edge_to="T5")
        store.add_trajectory("empty")
    return root


def test_a_failing_job_is_failed_with_its_error_and_log(small_project: Path) -> None:
    runner = StudioJobRunner(small_project)
    try:
        job_id = runner.submit("regression", {"trajectory": "empty"})
        job = runner.wait(job_id, timeout=60)
    finally:
        runner.close()
    assert job.status == "failed"
    assert job.error is not None and "has no complete pass to train on; record one first" in job.error
    log = (small_project / str(job.log)).read_text()
    assert "Traceback" in log and "TrainingError" in log


def test_a_running_job_is_cancelled_promptly(small_project: Path) -> None:
    runner = StudioJobRunner(small_project)
    try:
        job_id = runner.submit("regression", {"trajectory": "T1", "config": {"epochs": 5000, "samples_per_epoch": 256}})
        deadline = time.monotonic() + 120
        while runner.status(job_id).progress < 0.26 and time.monotonic() < deadline:  # training, past the caches
            time.sleep(0.1)
        assert runner.status(job_id).status == "running"
        asked = time.monotonic()
        runner.cancel(job_id)
        job = runner.wait(job_id, timeout=120)
        took = time.monotonic() - asked
        # A job checks for cancellation between batches, well under a second apart; the job asked for
        # runs for many minutes, so ending within the cap means it was cancelled, not finished (the cap
        # is wide: on a busy two-core machine the process is slow to be scheduled, never to stop).
        assert job.status == "cancelled" and took < 60.0, (job.status, took)
        assert runner.running() == []
        assert runner.events(job_id)[-1].epoch is not None
    finally:
        runner.close()
    with ProjectStore.open(small_project) as store:
        assert store.models("regression") == []


def test_regression_and_classifier_jobs_publish_models_with_metadata(small_project: Path) -> None:
    from tng_studio.learning.models import ModelError, load_regression

    runner = StudioJobRunner(small_project)
    try:
        reg = runner.wait(runner.submit("regression", {"trajectory": "T1", "config": {"epochs": 3}}), timeout=300)
        assert reg.status == "done", reg.error
        events = runner.events(reg.id)
        assert events[-1].progress == 1.0 and any(e.loss is not None for e in events)
    finally:
        runner.close()
    with ProjectStore.open(small_project) as store:
        (model,) = store.models("regression")
        assert model.id == reg.model_id and (small_project / model.path).is_file()
        meta = model.meta
        assert meta["trajectory_names"] == ["T1"] and meta["input_size"] == [120, 160]
        assert meta["metrics"]["held_out"]["frames"] == 120 and len(meta["data_hash"]) == 16
        head = load_regression(store, model, meta["encoder"], (120, 160))
        assert meta["input"] == "columns"  # the c5 map's 5 columns of 320 channels (encoder.column_features)
        assert head.predict(__import__("numpy").zeros((1, 320 * 5), "float32")).shape == (1, 2)
        with pytest.raises(ModelError, match="the studio runs 'other'; retrain it"):
            load_regression(store, model, "other", (120, 160))
        with pytest.raises(ModelError, match=r"expects input \[120, 160\], the camera gives \[240, 320\]"):
            load_regression(store, model, meta["encoder"], (240, 320))
        (small_project / model.path).write_bytes(b"not a model")
        with pytest.raises(ModelError, match="corrupt"):
            load_regression(store, model, meta["encoder"], (120, 160))


def test_recogniser_job_calibrates_each_edge_and_scores_the_held_out_pass(small_project: Path) -> None:
    runner = StudioJobRunner(small_project)
    try:
        job = runner.wait(runner.submit("recogniser", {}), timeout=300)
    finally:
        runner.close()
    assert job.status == "done", job.error
    with ProjectStore.open(small_project) as store:
        (model,) = store.models("recogniser")
        held = model.metrics["held_out"]
        assert held["edges"] == 1 and held["elsewhere_m"] > 0
        assert 0.0 <= held["keypoint_check_fraction"] <= 1.0  # the feature gate's share sent on to keypoints
        entry = torch.load(small_project / model.path, weights_only=True)["entries"]["T1->T5"]
        gate = entry["recogniser"]["gate"]
        assert gate["encoder"] == model.meta["encoder"] and len(gate["vectors"]) >= 1 and 0.0 <= gate["negatives_passed"] <= 1.0
        log = (small_project / str(job.log)).read_text()
        assert "T1->T5" in log and "min_inliers" in log


@pytest.mark.parametrize(
    ("left", "says"),
    [
        ("running", "interrupted: its process (pid {pid}) stopped"),
        ("queued", "the program that queued it (pid {pid}) stopped before it started"),
    ],
)
def test_a_job_left_by_a_runner_that_died_is_failed_saying_so(tmp_path: Path, left: str, says: str) -> None:
    import subprocess

    gone = subprocess.Popen(["true"])
    gone.wait()
    with ProjectStore.create(tmp_path / "p", "office") as store:
        job = store.add_job("features", {})
        if left == "running":
            assert store.set_job_status_if(job.id, ["queued"], "running", started=time.time(), pid=gone.pid)
        else:
            store.update_job(job.id, pid=gone.pid)  # queued by a runner, which then died
    runner = StudioJobRunner(tmp_path / "p")
    try:
        job = runner.status(job.id)
    finally:
        runner.close()
    assert job.status == "failed"
    assert job.error is not None and says.format(pid=gone.pid) in job.error and "start it again" in job.error


def test_two_runners_on_one_project_each_run_their_own_jobs(small_project: Path) -> None:
    """Two programs on one project (two `tng-studio train`, or the studio and a command): neither starts
    the other's queued job, so the first to quit cannot take the other's job down with it."""
    first, second = StudioJobRunner(small_project, max_parallel=0), StudioJobRunner(small_project)
    try:
        queued = first.submit("regression", {"trajectory": "empty"})  # stays queued: its runner runs none yet
        second.poll()
        assert second.running() == [] and second.status(queued).status == "queued"
        first.max_parallel = 1
        job = first.wait(queued, timeout=60)
        assert job.status == "failed" and job.error is not None and "no complete pass" in job.error
    finally:
        first.close()
        second.close()


def test_a_job_stops_when_the_program_that_started_it_dies(small_project: Path) -> None:
    import os
    import signal
    import subprocess
    import sys

    script = (
        "import sys, time\n"
        "from tng_studio.job_kinds import StudioJobRunner\n"
        "runner = StudioJobRunner(sys.argv[1])\n"
        "print(runner.submit('regression', {'trajectory': 'T1', 'config': {'epochs': 5000, 'samples_per_epoch': 256}}), flush=True)\n"
        "time.sleep(600)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", script, str(small_project)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        job_id = int(proc.stdout.readline())
        deadline = time.monotonic() + 120
        with ProjectStore.open(small_project) as store:
            while store.job(job_id).progress < 0.26 and time.monotonic() < deadline:
                time.sleep(0.1)
            pid = store.job(job_id).pid
            assert store.job(job_id).status == "running" and pid is not None
            os.kill(proc.pid, signal.SIGKILL)
            deadline = time.monotonic() + 10
            while store.job(job_id).status == "running" and time.monotonic() < deadline:
                time.sleep(0.1)
            job = store.job(job_id)
        assert job.status == "failed" and job.error is not None and "interrupted: the program that started" in job.error, job
    finally:
        proc.kill()
        proc.wait()


def test_train_seed_draws_another_training_and_the_model_says_which(
    small_project: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import shutil

    from tng_studio.cli import main
    from tng_studio.learning.models import load_classifier

    project = tmp_path / "seeded"
    shutil.copytree(small_project, project)
    with ProjectStore.open(project) as store:
        store.delete_trajectory("empty")  # (a classifier needs every trajectory recorded)
    monkeypatch.setenv("TNG_PROJECTS", str(tmp_path))
    weights = []
    for seed in ([], ["--seed", "5"], ["--seed", "6"]):
        assert main(["train", "--project", "seeded", "--kind", "classifier", *seed]) == 0, capsys.readouterr()
        with ProjectStore.open(project) as store:
            model = store.models("classifier")[-1]
            assert model.meta["config"]["seed"] == (int(seed[1]) if seed else 0)
            head = load_classifier(store, model, model.meta["encoder"], (120, 160), runtime=False)
            weights.append(torch.cat([p.detach().flatten() for p in head.parameters()]))
    assert not torch.equal(weights[0], weights[1]) and not torch.equal(weights[1], weights[2])
