"""End to end, as a user runs it: record a loop with the expert, train its regression controller
in a background job, and let the controller drive one full lap with nobody intervening."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from tng_studio.store import ProjectStore


def run(*args: str, projects: Path, timeout: float = 900) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "TNG_PROJECTS": str(projects)}
    return subprocess.run([sys.executable, "-m", "tng_studio", *args], env=env, capture_output=True, text=True, timeout=timeout)


def test_regression_controller_drives_a_lap_of_L1_closed_loop(tmp_path: Path) -> None:
    recorded = run("record", "--project", "l1", "--world", "loops", "--route", "L1", "--passes", "3", projects=tmp_path)
    assert recorded.returncode == 0, recorded.stderr
    trained = run("train", "--project", "l1", "--kind", "regression", projects=tmp_path)
    assert trained.returncode == 0, trained.stdout + trained.stderr
    with ProjectStore.open(tmp_path / "l1") as store:
        (model,) = store.models("regression")
        held = model.metrics["held_out"]
        assert held["w_mae_rad_s"] < 0.2 and held["v_mae_m_s"] < 0.15, held
        # The simulator's offset views (rendered off the route, labelled by the expert) joined training.
        from tng_studio.learning.sim_views import load_views

        views = [load_views(store, model.encoder or "", p.id) for p in store.passes("L1")[:2]]
        assert all(v is not None and len(v.frame_ids) > 100 for v in views)
        assert any(abs(w) > 0.2 for v in views if v is not None for w in v.w)  # corrections back to the route
    drive = run("drive", "--project", "l1", "--trajectory", "L1", projects=tmp_path)
    assert drive.returncode == 0 and "lap completed" in drive.stdout, drive.stdout + drive.stderr
    assert ", 0 collision steps" in drive.stdout
