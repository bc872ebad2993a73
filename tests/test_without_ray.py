"""Ray is an optional extra: without ``--ray`` or ``$TNG_RAY_ADDRESS`` nothing changes (jobs are local
processes) and Ray is never imported; asked for without the extra, the error names the fix."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tng_studio.errors import UsageError
from tng_studio.ray_cluster import RAY_ENV, connect, ray_address

NO_RAY = """
import sys
from tng_studio.cli import main
from tng_studio.store import ProjectStore

with ProjectStore.create(sys.argv[1] + "/p", "office") as store:
    store.add_trajectory("T1", world="office")
assert main(["models", "--project", "p"]) == 0
# A real job through the runner, in a process of its own: it fails, saying the trajectory has no pass.
assert main(["train", "--project", "p", "--kind", "regression", "--trajectory", "T1"]) == 1
with ProjectStore.open(sys.argv[1] + "/p") as store:
    (job,) = store.jobs()
assert job.status == "failed" and "has no complete pass" in job.error, job
assert "ray" not in sys.modules, sorted(m for m in sys.modules if m.startswith("ray"))
print("ok")
"""


def test_a_job_and_commands_without_ray_never_import_it(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in (RAY_ENV, "RAY_ADDRESS")} | {"TNG_PROJECTS": str(tmp_path)}
    done = subprocess.run([sys.executable, "-c", NO_RAY, str(tmp_path)], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and done.stdout.strip().endswith("ok"), done.stdout + done.stderr


def test_the_ray_option_falls_back_to_the_environment_and_refuses_a_blank(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(RAY_ENV, raising=False)
    assert ray_address(None) is None
    monkeypatch.setenv(RAY_ENV, "10.0.0.5:6379")
    assert ray_address(None) == "10.0.0.5:6379" and ray_address("auto") == "auto"
    with pytest.raises(UsageError, match="give auto or HOST:PORT"):
        ray_address(" ")


def test_ray_asked_for_without_the_extra_names_the_fix(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # as if it were not installed
    with pytest.raises(UsageError, match=r"pip install -e '\.\[ray\]'"):
        connect("auto")
