"""The command line refuses bad input with an error (exit 2), never a traceback, and says what it found."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from test_integrity import _dead_pid, image, taught

from tng_studio.store import ProjectStore


def run(*args: str, projects: Path | None = None, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    if projects is not None:
        env["TNG_PROJECTS"] = str(projects)
    return subprocess.run([sys.executable, "-m", "tng_studio", *args], env=env, capture_output=True, text=True, timeout=timeout)


def refused(out: subprocess.CompletedProcess[str], message: str) -> None:
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr and message in out.stderr, out.stderr


def test_record_refuses_zero_or_negative_passes_and_names_with_line_breaks(tmp_path: Path) -> None:
    refused(
        run("record", "--project", "p", "--route", "T1", "--passes", "-3", projects=tmp_path),
        "argument --passes: -3 is fewer than 1; give 1 or more",
    )
    refused(run("record", "--project", "p", "--route", "T1", "--passes", "0", projects=tmp_path), "give 1 or more")
    refused(run("record", "--project", "nl\n", "--route", "T1", "--passes", "1", projects=tmp_path), "project name 'nl\\n'")
    assert list(tmp_path.iterdir()) == []


def test_export_to_a_missing_folder_and_deeply_nested_imports_are_errors(tmp_path: Path) -> None:
    taught(tmp_path / "proj").close()
    refused(run("project", "export", "proj", "--graph", "/missing/x.json", projects=tmp_path), "/missing/x.json: cannot write the graph")
    deep = tmp_path / "deep.json"
    deep.write_text('{"format": "tng-graph", "nodes": [], "edges": ' + "[" * 100_000 + "]" * 100_000 + "}")
    refused(run("project", "import", "proj", "--graph", str(deep), projects=tmp_path), "JSON nested too deeply to be a graph file")
    refused(run("project", "import", "proj", "--graph", str(tmp_path / "none.json"), projects=tmp_path), "cannot read the graph file")


def test_worlds_nested_too_deeply_or_too_large_are_refused_by_check_before_map(tmp_path: Path) -> None:
    office = json.loads(Path("sim/worlds/office.json").read_text())
    huge = tmp_path / "huge.json"
    huge.write_text(json.dumps({**office, "size": [1e308, 1e308]}))
    refused(
        run("world", "check", str(huge)), "size: expected [width, depth] in metres, both positive and at most 1000, got [1e+308, 1e+308]"
    )
    deep = tmp_path / "deep.json"
    deep.write_text(json.dumps({**office, "description": "@"}).replace('"@"', "[" * 100_000 + "]" * 100_000))
    refused(run("world", "check", str(deep)), "JSON nested too deeply to be a world file")
    refused(run("world", "map", str(deep), "--out", str(tmp_path)), "nested too deeply")
    refused(run("world", "map", "office", "--scale", "5000", "--out", str(tmp_path)), "map scale 5000.0 pixels per metre")
    refused(run("world", "map", "office", "--scale", "400", "--out", str(tmp_path)), "lower the scale")


@pytest.mark.slow
def test_show_names_interrupted_passes_and_check_repairs_them(tmp_path: Path) -> None:
    store = taught(tmp_path / "proj")
    p = store.start_pass("T2", "operator")
    for k in range(4):
        store.add_frame(p.id, image(k), 0.1 * k, 0.5, 0.0, (0.5 * k, 0.0, 0.0, 0.5 * k), "operator")
    store.db.execute("UPDATE passes SET pid = ? WHERE id = ?", [_dead_pid(), p.id])
    store.db.conn.commit()
    store.close()
    show = run("project", "show", "proj", projects=tmp_path)
    assert show.returncode == 0, show.stderr
    assert "interrupted passes: 1 (4 frames), cut off by a recorder that stopped: T2 pass 2" in show.stdout
    check = run("project", "check", "proj", projects=tmp_path)
    assert check.returncode == 1 and f"pass {p.id} (number 2 of trajectory id 2) was interrupted: 4 frames, 1.5 m" in check.stdout
    fixed = run("project", "check", "proj", "--repair", projects=tmp_path)
    assert fixed.returncode == 0, fixed.stdout
    assert "repaired: marked 1 pass(es) interrupted" in fixed.stdout and "project proj: no problems" in fixed.stdout
    assert run("project", "check", "proj", projects=tmp_path).returncode == 0


@pytest.mark.slow
def test_models_lists_missing_and_corrupt_model_files(tmp_path: Path) -> None:
    store = taught(tmp_path / "proj")
    store.add_model("regression", "models/gone.pt", 1, {"metrics": {}})
    (store.root / "models" / "bad.pt").write_bytes(b"not a model")
    store.add_model("detection", "models/bad.pt", 2, {"metrics": {}})
    store.close()
    out = run("models", "--project", "proj", projects=tmp_path)
    assert out.returncode == 1
    assert "FILE MISSING (models/gone.pt): retrain it" in out.stdout and "FILE CORRUPT (models/bad.pt): retrain it" in out.stdout
    check = run("project", "check", "proj", projects=tmp_path)
    assert check.returncode == 1 and "model 1 (regression) models/gone.pt: missing; retrain it" in check.stdout
    with ProjectStore.open(tmp_path / "proj") as reopened:
        assert len(reopened.models()) == 2  # reported, never deleted
