"""The command line, run as a user runs it: real subprocesses, real files."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import networkx as nx
import pytest

from tng_studio.store import ProjectStore


def run(*args: str, projects: Path | None = None, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    if projects is not None:
        env["TNG_PROJECTS"] = str(projects)
    return subprocess.run([sys.executable, "-m", "tng_studio", *args], env=env, capture_output=True, text=True, timeout=timeout)


def test_world_check_names_the_field_and_exits_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(
        json.dumps(
            {
                "format": "tng-world",
                "version": 1,
                "name": "x",
                "size": [10, 10],
                "walls": [{"name": "a", "from": [1, 1], "to": "a"}],
                "routes": [],
                "lighting": {"direction": [0, 0, 1]},
            }
        )
    )
    out = run("world", "check", str(bad))
    assert out.returncode == 2
    assert out.stderr.strip().endswith('walls[0].to: expected [x, y] in metres, got "a"')
    assert run("world", "check", "sim/worlds/office.json").returncode == 0


def test_world_map_writes_a_png_per_world(tmp_path: Path) -> None:
    out = run("world", "map", "--all", "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    assert {p.name for p in tmp_path.glob("*.png")} >= {"office.png", "loops.png"}
    assert (tmp_path / "office.png").stat().st_size > 50_000


@pytest.mark.slow
def test_bench_sim_quick_prints_json_figures() -> None:
    out = run("bench", "sim", "--quick", "--json")
    assert out.returncode == 0, out.stderr
    figures = json.loads(out.stdout)
    # Figures, not speeds: how the loop compares with the render-only floor is the benchmark's to
    # print (on a busy machine the two, timed one after the other, can come out either way round).
    assert figures["camera"] == "160x120" and figures["real_time_factor"] > 0 and figures["render_floor_rtf"] > 0
    assert set(figures["render_ms"]) == {"160x120", "320x240"}


@pytest.mark.slow
def test_record_all_marks_every_edge_of_a_strongly_connected_graph(tmp_path: Path) -> None:
    out = run("record", "--project", "demo", "--world", "office", "--all", "--passes", "1", projects=tmp_path, timeout=900)
    assert out.returncode == 0, out.stderr
    with ProjectStore.open(tmp_path / "demo") as store:
        g = store.graph()
        assert set(g.nodes) == {"T1", "T2", "T3", "T4", "T5"} and nx.is_strongly_connected(g)
        assert all(d["snapshots"] > 0 for _, _, d in g.edges(data=True))
        assert len(store.snapshots(kind="goal")) == 5
        assert all(s.marked_by.startswith("auto") for s in store.snapshots())
        report = store.validate()
        assert not report.unreachable and not report.edges_without_snapshots and not report.without_goal
        assert {t for t, _ in report.few_passes} == set(g.nodes)  # one pass each here; three recommended
    shown = run("project", "show", "demo", projects=tmp_path)
    assert shown.returncode == 0 and "graph: 5 vertices, 20 edges" in shown.stdout
    graph_file = tmp_path / "graph.json"
    assert run("project", "export", "demo", "--graph", str(graph_file), projects=tmp_path).returncode == 0
    data = json.loads(graph_file.read_text())
    assert len(data["edges"]) == 20 and nx.is_strongly_connected(nx.node_link_graph(data, edges="edges"))
    again = run("project", "import", "demo", "--graph", str(graph_file), projects=tmp_path)
    assert again.returncode == 0 and again.stdout.strip() == "graph unchanged"


def test_record_refuses_bad_project_names_and_unknown_routes(tmp_path: Path) -> None:
    out = run("record", "--project", "../escape", "--route", "T1", projects=tmp_path)
    assert out.returncode == 2 and "project name '../escape'" in out.stderr
    out = run("record", "--project", "ok", "--route", "T9", projects=tmp_path)
    assert out.returncode == 2 and "no route 'T9'; its routes are: T1, T2, T3, T4, T5" in out.stderr
    out = run("project", "show", "missing", projects=tmp_path)
    assert out.returncode == 2 and "no such project folder" in out.stderr


def test_bench_recovery_says_what_it_needs_before_it_measures(tmp_path: Path) -> None:
    with ProjectStore.create(tmp_path / "fresh", world="loops") as store:
        store.add_trajectory("L1", world="loops", route="L1")
    out = run("bench", "recovery", "--project", "fresh", projects=tmp_path)
    assert out.returncode == 2 and "no trajectory has a regression controller" in out.stderr, out.stderr
    assert "tng-studio train --project fresh --kind regression" in out.stderr
    out = run("bench", "recovery", "--project", "fresh", "--trajectory", "X9", projects=tmp_path)
    assert out.returncode == 2 and "--trajectory X9: not all are trajectories of 'fresh' (known: L1)" in out.stderr, out.stderr
