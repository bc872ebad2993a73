"""``tng-studio experiment navigation --worlds``: which project each world runs on, the refusals
(each names the option, the value and the fix, before any episode), and the table across worlds.
No models are trained here: the episodes of the last test are stand-ins."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from tng_studio.cli import main
from tng_studio.navigation import experiments
from tng_studio.store import ProjectStore


def refused(capsys: pytest.CaptureFixture[str], *args: str) -> str:
    assert main(["experiment", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: "), err
    return err


def project(root: Path, name: str, world: str, trajectories: tuple[str, ...] = ()) -> None:
    with ProjectStore.create(root / name, world) as store:
        for t in trajectories:
            store.add_trajectory(t, world=world)


def test_bad_worlds_and_projects_are_refused_naming_option_value_and_fix(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("TNG_PROJECTS", str(tmp_path))
    err = refused(capsys, "navigation", "--worlds", "office,wrad")
    assert "--worlds: 'wrad' is not a bundled world; choose from lab, loops, office, ward" in err, err
    assert "twice" in refused(capsys, "navigation", "--worlds", "ward,ward")
    assert "expected bundled world names separated by commas" in refused(capsys, "navigation", "--worlds", "ward,")
    err = refused(capsys, "navigation", "--worlds", "office,ward", "--projects", "office3q")
    assert "--projects='office3q': expected 2 project names, one per world of --worlds (office, ward)" in err, err
    assert "e.g. --projects office3q,ward3q" in err
    assert "--projects: no project 'lab3q'" in refused(capsys, "navigation", "--worlds", "lab", "--projects", "lab3q")
    project(tmp_path, "w", "ward")
    err = refused(capsys, "navigation", "--worlds", "lab", "--projects", "w")
    assert "--projects: project 'w' was taught in world 'ward', not 'lab'" in err, err
    # Without --projects each world's one project is found by the world its database names.
    assert "--worlds: no project of world 'lab' in " in refused(capsys, "navigation", "--worlds", "ward,lab")
    project(tmp_path, "o1", "office")
    project(tmp_path, "o2", "office")
    err = refused(capsys, "navigation", "--worlds", "office")
    assert "--worlds: 2 projects of world 'office' in " in err and "(o1, o2)" in err and "--projects" in err, err
    # The options that do not go together.
    assert "not both" in refused(capsys, "navigation", "--worlds", "ward", "--project", "w")
    assert "--pairs names the trajectories of one project" in refused(capsys, "navigation", "--worlds", "ward", "--pairs", "W1-W2")
    assert "--worlds runs the navigation experiment" in refused(capsys, "controllers", "--worlds", "ward")
    assert "give --worlds too" in refused(capsys, "navigation", "--projects", "w")
    assert "give --project NAME (a trained project) or --worlds" in refused(capsys, "navigation")


def test_a_trajectory_that_is_no_route_of_its_world_is_refused_before_any_episode(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("TNG_PROJECTS", str(tmp_path))
    project(tmp_path, "w", "ward", ("W1", "corner"))
    err = refused(capsys, "navigation", "--worlds", "ward")
    assert "project 'w': trajectories corner are not routes of world 'ward' (its routes: W1, W2, W3, W4)" in err, err


def _episode(src: str, dst: str, pa: float, error: float, success: bool = True, causes: tuple[str, ...] = ()) -> Any:
    return SimpleNamespace(
        spec=SimpleNamespace(start_route=src, goal_route=dst),
        takeovers=[{"t": 1.0, "reason": "...", "cause": c} for c in causes],
        pa=pa,
        goal_error_m=error,
        success=success,
        steps=10,
        real_time_factor=5.0,
        loop_real_time_factor=8.0,
        goal_s=4.0,
    )


def test_the_table_across_worlds_has_each_world_and_all_episodes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    project(tmp_path, "wq", "ward", ("W1", "W2"))
    project(tmp_path, "lq", "lab", ("B1", "B2"))
    fake = {
        "ward": [_episode("W1", "W2", 90.0, 0.1, causes=("path", "person")), _episode("W2", "W1", 70.0, 0.3, success=False)],
        "lab": [_episode("B1", "B2", 100.0, 0.2), _episode("B2", "B1", 80.0, 0.4, causes=("person out of view", "path"))],
    }

    def run(
        store: ProjectStore, experiment: Any, progress: Any, settings: Any, safety: Any, runner: Any = None
    ) -> tuple[Path, dict[str, Any], list[Any]]:
        assert set(experiment.pairs) == {(a.spec.start_route, a.spec.goal_route) for a in fake[store.world]}
        episodes = fake[store.world]
        return store.root / "runs" / "x", experiments._navigation_summary(episodes), episodes

    monkeypatch.setattr(experiments, "_run_navigation", run)
    monkeypatch.setattr(experiments.NavigationModels, "load", lambda store, controller: None)
    pairs = experiments.world_projects("ward,lab", None, tmp_path)
    assert pairs == [("ward", "wq"), ("lab", "lq")]
    folder, data = experiments.run_navigation_worlds(pairs, tmp_path, experiments.NavigationExperiment(), progress=lambda m: None)
    assert folder.parent == tmp_path / "runs" and folder.name.startswith("navigation-worlds-seed0-")
    assert json.loads((folder / "results.json").read_text())["overall"]["episodes"] == 4
    ward, lab = data["worlds"]
    assert (ward["summary"]["mean_pa"], ward["summary"]["success"], ward["worst_pair"]) == (80.0, 1, "W2->W1")
    assert (lab["summary"]["worst_pa"], lab["summary"]["median_goal_error_m"]) == (80.0, 0.3)
    overall = data["overall"]
    assert (overall["success"], overall["mean_pa"], overall["worst_pair"], overall["median_goal_error_m"]) == (3, 85.0, "ward W2->W1", 0.25)
    report = (folder / "report.md").read_text()
    assert "| ward | wq | 1 / 2 | 80.0 | 70.0 (W2->W1) | 0.2 m | 1 path, 1 person |" in report, report
    assert "| lab | lq | 2 / 2 | 90.0 | 80.0 (B2->B1) | 0.3 m | 1 path, 1 person out of view |" in report, report
    assert "| **overall** |  | 3 / 4 | 85.0 | 70.0 (ward W2->W1) | 0.25 m | 2 path, 1 person, 1 person out of view |" in report, report
    assert overall["takeovers"] == {"path": 2, "person": 1, "person out of view": 1}  # in the order of safety.CAUSES
