"""End to end, as a user runs it: the expert records a loop (the shared ``taught_loops`` project, made
with the CLI's ``record`` and ``train``), its regression controller is trained in a background job,
and the controller drives one full lap with nobody intervening."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from tng_studio.store import ProjectStore


def test_regression_controller_drives_a_lap_of_L1_closed_loop(taught_loops: tuple[Path, str], cli: Any) -> None:
    projects, name = taught_loops
    with ProjectStore.open(projects / name) as store:
        l1 = store.trajectory("L1").id
        (model,) = [m for m in store.models("regression") if m.trajectory_id == l1]
        held = model.metrics["held_out"]
        assert held["w_mae_rad_s"] < 0.2 and held["v_mae_m_s"] < 0.15, held
        # The simulator's offset views (rendered off the route, labelled by the expert) joined training.
        from tng_studio.learning.features import load_views

        views = [load_views(store, model.encoder or "", p.id) for p in store.passes("L1")[:2]]
        assert all(v is not None and len(v.frame_ids) > 100 for v in views)
        assert any(abs(w) > 0.2 for v in views if v is not None for w in v.w)  # corrections back to the route
    drive = cli("drive", "--project", name, "--trajectory", "L1", projects=projects)
    assert drive.returncode == 0 and "lap completed" in drive.stdout, drive.stdout + drive.stderr
    assert ", 0 collision steps" in drive.stdout


def test_the_controller_reads_column_features_and_is_benchmarked_from_starts_off_its_lane(taught_loops: tuple[Path, str], cli: Any) -> None:
    import json

    from tng_studio.benchmarks.recovery import LEVELS

    projects, name = taught_loops
    with ProjectStore.open(projects / name) as store:
        (model,) = [m for m in store.models("regression") if m.trajectory_id == store.trajectory("L1").id]
        assert model.meta["input"] == "columns"  # which side of the lane things are on: see encoder.column_features
    run = cli("bench", "recovery", "--project", name, "--trajectory", "L1", "--starts", "1", "--json", projects=projects)
    assert run.returncode == 0, run.stdout + run.stderr
    figures = json.loads(run.stdout)
    trials = figures["trials_detail"]
    # One start per offset level, where one is clear of the walls (the loops' corridors leave no room 0.9 m aside).
    offsets = [abs(t["lateral_m"]) for t in trials]
    assert offsets == sorted(set(offsets)) and set(offsets) <= {lat for lat, _ in LEVELS} and offsets[0] == LEVELS[0][0], offsets
    assert figures["trials"] == len(trials) and figures["recovered"] == sum(t["recovered"] for t in trials)
    for t in trials:
        assert t["outcome"] in ("recovered", "off", "lost", "stuck", "time"), t
        assert t["max_offset_m"] > 0.0 and (t["outcome"] == "recovered") == t["recovered"], t
    assert trials[0]["recovered"], trials[0]  # 0.3 m and 10 degrees off: back on its lane within 10 m
