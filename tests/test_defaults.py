"""The commands as a new user runs them, with their defaults: ``tng-studio serve`` with no options
(the demo project: the expert records every office route, three passes each) and ``record --all``
with its default passes, each written to a log file as a redirected run would be. Each runs until
its first pass is stored and its progress has moved, then is stopped as a person stops it (Ctrl+C)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tng_studio.store import ProjectStore

pytestmark = pytest.mark.slow
FIRST_PASS_S = 900  # a cap: one expert pass of an office route on a busy two-core machine


def _start(args: list[str], projects: Path, log: Path) -> subprocess.Popen[bytes]:
    env = {**os.environ, "TNG_PROJECTS": str(projects)}
    with open(log, "wb") as out:
        # Ctrl+C as in a terminal: a test run started in the background inherits SIGINT ignored, and
        # a Python started so never turns it into KeyboardInterrupt.
        return subprocess.Popen(
            [sys.executable, "-m", "tng_studio", *args],
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )


def _wait(predicate, proc: subprocess.Popen[bytes], log: Path, what: str, cap: float = FIRST_PASS_S) -> None:  # type: ignore[no-untyped-def]
    start = time.monotonic()
    while not predicate():
        assert proc.poll() is None, f"the command ended ({proc.returncode}) before {what}:\n{log.read_text()[-3000:]}"
        assert time.monotonic() - start < cap, f"no {what} after {cap} s:\n{log.read_text()[-3000:]}"
        time.sleep(0.5)


def _complete_passes(root: Path) -> int:
    if not (root / "project.db").is_file():
        return 0
    with ProjectStore.open(root) as store:
        return sum(p.status == "complete" for p in store.passes())


def _stop(proc: subprocess.Popen[bytes]) -> int:
    proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()


def test_serve_with_no_options_records_the_demo_of_every_office_route(tmp_path: Path) -> None:
    log = tmp_path / "serve.log"
    proc = _start(["serve", "--port", "0"], tmp_path, log)
    root = tmp_path / "demo"
    try:
        _wait(lambda: _complete_passes(root) >= 1, proc, log, "first stored pass of the demo")
        with ProjectStore.open(root) as store:
            (job,) = [j for j in store.jobs() if j.kind == "record"]
            assert job.status == "running" and job.error is None, job
            assert job.params.get("routes") is None and job.params.get("passes") == 3  # every route, three passes: the default
            _wait(lambda: store.job(job.id).progress > 1 / 15, proc, log, "record job progress past its first pass")
            assert store.world == "office" and [t.name for t in store.trajectories()] == ["T1", "T2", "T3", "T4", "T5"]
        url = re.search(r"http://127\.0\.0\.1:(\d+)", log.read_text())
        assert url and url.group(1) != "0", log.read_text()
    finally:
        code = _stop(proc)
    assert code == 0, log.read_text()[-3000:]


def test_record_all_with_default_passes_writes_progress_lines_to_a_log(tmp_path: Path) -> None:
    log = tmp_path / "record.log"
    proc = _start(["record", "--project", "office", "--all"], tmp_path, log)
    try:
        _wait(lambda: _complete_passes(tmp_path / "office") >= 1, proc, log, "first stored pass")
        _wait(lambda: "T1 pass 1: " in log.read_text(), proc, log, "the pass summary in the log", cap=60)
    finally:
        _stop(proc)
    text = log.read_text()
    assert "\r" not in text, "a redirected run writes progress as lines, not carriage-return redraws"
    assert re.search(r"^T1 pass 1/3: started, \d+ s$", text, re.M), text[:2000]
    assert re.search(r"^T1 pass 1/3: 100%, ended, \d+ s$", text, re.M), text[:2000]
