"""No input corrupts a project: bad input is refused with the project's own error, naming the
field, the value and the fix, and a refusal leaves the database and the files byte-identical."""

from __future__ import annotations

import copy
import hashlib
import json
import sqlite3
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tng_studio import graph_file
from tng_studio.errors import StoreError
from tng_studio.project_check import check_project, repair
from tng_studio.projects import open_or_create
from tng_studio.store import ProjectStore, temp_name


def image(seed: int) -> np.ndarray:
    ys, xs = np.mgrid[0:48, 0:64]
    return np.clip(np.stack([xs * 3 + seed * 20, ys * 4, (xs + ys) % 255], axis=-1), 0, 255).astype(np.uint8)


def record(store: ProjectStore, name: str, frames: int = 3) -> int:
    store.add_trajectory(name)
    p = store.start_pass(name, "operator")
    for k in range(frames):
        store.add_frame(p.id, image(k), 0.1 * k, 0.5, 0.0, (0.5 * k, 0.0, 0.0, 0.5 * k), "operator")
    store.finish_pass(p.id)
    return p.id


def taught(root: Path) -> ProjectStore:
    """Three trajectories, edges T1->T2, T2->T3, T3->T1, each with a live-captured intersection
    snapshot (its own JPEGs), and a goal snapshot: 3 edges, 4 snapshots."""
    store = ProjectStore.create(root, world="office")
    for name in ("T1", "T2", "T3"):
        record(store, name)
    for k, (a, b) in enumerate((("T1", "T2"), ("T2", "T3"), ("T3", "T1"))):
        store.add_snapshot("intersection", a, images=[(image(10 + k), None), (image(20 + k), None)], edge_to=b, at_m=0.5)
    store.add_snapshot("goal", "T1", frames=store.frames(1)[:1], label="desk")
    return store


def digest(root: Path) -> str:
    """A hash of every file of the project folder (SQLite's shared-memory index aside, which readers rewrite)."""
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file() and not p.name.endswith("-shm"):
            h.update(p.relative_to(root).as_posix().encode() + b"\0" + p.read_bytes())
    return h.hexdigest()


def counts(store: ProjectStore) -> tuple[int, int, int]:
    snaps = store.snapshots()
    return len(store.edges()), len(snaps), sum(len(s.images) for s in snaps)


@pytest.fixture
def store(tmp_path: Path) -> Any:
    s = taught(tmp_path / "proj")
    yield s
    s.close()


def exported(store: ProjectStore) -> dict[str, Any]:
    return json.loads(json.dumps(store.export_graph()))


def with_last_edge(data: dict[str, Any], **fields: Any) -> dict[str, Any]:
    out = copy.deepcopy(data)
    out["edges"][-1].update(fields)
    return out


BAD_LAST_EDGES = [
    ({"target": "T3", "source": "T3"}, r"edges\[2\]: T3 -> T3 is a self-loop; an edge joins two different trajectories"),
    ({"at_m": 10**400}, r"edges\[2\]\.at_m: expected a finite number of metres ≥ 0 .*, got an integer of 401 digits"),
    ({"at_m": "abc"}, r'edges\[2\]\.at_m: expected a finite number of metres ≥ 0 and ≤ 100000 \(or null\), got "abc"'),
    ({"weight": "heavy"}, r'edges\[2\]\.weight: expected a finite number of metres > 0 .*, got "heavy"'),
    ({"entry_m": [1, 2]}, r"edges\[2\]\.entry_m: expected a finite number of metres .*, got \[1, 2\]"),
    ({"turn": "left!"}, r'edges\[2\]\.turn: expected a number of radians between -π and π \(or null\), got "left!"'),
    ({"at_m": float("inf")}, r"edges\[2\]\.at_m: expected a finite number .*, got inf"),
    ({"at_m": 1e308}, r"edges\[2\]\.at_m: expected a finite number of metres ≥ 0 and ≤ 100000 .*, got 1e\+308"),
    ({"source": ["T1"]}, r"edges\[2\]\.source: \[\"T1\"\] is not a trajectory of project 'proj' \(its trajectories: T1, T2, T3\)"),
    ({"source": "T9"}, r"edges\[2\]\.source: \"T9\" is not a trajectory of project 'proj'"),
    ({"source": "T1", "target": "T2"}, r"edges\[2\]: T1 -> T2 is already edges\[0\]; list each edge once"),
]


@pytest.mark.parametrize(("fields", "message"), BAD_LAST_EDGES, ids=[json.dumps(f, default=str)[:40] for f, _ in BAD_LAST_EDGES])
def test_a_graph_refused_by_its_last_edge_changes_nothing(store: ProjectStore, fields: dict[str, Any], message: str) -> None:
    data = exported(store)
    assert [(e["source"], e["target"]) for e in data["edges"]] == [("T1", "T2"), ("T2", "T3"), ("T3", "T1")]
    before, files = counts(store), digest(store.root)
    assert before == (3, 4, 7)
    with pytest.raises(StoreError, match=message):
        graph_file.import_graph(store, with_last_edge(data, **fields))
    assert counts(store) == before and digest(store.root) == files


def test_bad_node_values_are_refused_before_any_change(store: ProjectStore) -> None:
    data = exported(store)
    files = digest(store.root)
    for display, message in (
        (["a", "b"], r'nodes\[0\]\.display\[0\]: expected a number between 0 and 1 .*, got "a"'),
        ([0.5], r"nodes\[0\]\.display: expected \[x, y\]"),
    ):
        bad = copy.deepcopy(data)
        bad["nodes"][0]["display"] = display
        bad["edges"] = bad["edges"][:1]  # the file would also remove two edges: nothing may go
        with pytest.raises(StoreError, match=message):
            graph_file.import_graph(store, bad)
    twice = copy.deepcopy(data)
    twice["nodes"].append(twice["nodes"][0])
    with pytest.raises(StoreError, match=r"nodes\[3\]\.id: 'T1' is listed twice"):
        graph_file.import_graph(store, twice)
    assert digest(store.root) == files


def test_a_good_import_removes_edges_in_one_transaction_and_their_files_after(store: ProjectStore) -> None:
    data = exported(store)
    own = {i.image for s in store.snapshots(kind="intersection") for i in s.images}
    data["edges"] = data["edges"][:1]
    changes = graph_file.import_graph(store, data)
    assert changes == ["removed T2 -> T3", "removed T3 -> T1"]
    assert counts(store) == (1, 2, 3)
    kept = {i.image for s in store.snapshots(kind="intersection") for i in s.images}
    assert all((store.root / rel).is_file() == (rel in kept) for rel in own)


def test_every_edit_path_checks_its_values(store: ProjectStore) -> None:
    files = digest(store.root)
    with pytest.raises(StoreError, match=r'edge T1 -> T3: at_m: expected a finite number of metres ≥ 0 .*, got "abc"'):
        store.add_edge("T1", "T3", at_m="abc")  # type: ignore[arg-type]
    with pytest.raises(StoreError, match=r"edge T1 -> T3: weight: expected a finite number of metres > 0"):
        store.add_edge("T1", "T3", weight=float("nan"))
    with pytest.raises(StoreError, match=r"edge T1 -> T3: turn: expected a number of radians"):
        store.add_edge("T1", "T3", turn=7.0)
    with pytest.raises(StoreError, match=r"marker x: expected a number between 0 and 1"):
        store.set_display("T1", float("inf"), 0.5)
    with pytest.raises(StoreError, match=r"trajectory name 'nl\\n': use 1-40 letters"):
        store.rename_trajectory("T1", "nl\n")
    with pytest.raises(StoreError, match=r"trajectory name 'T4\\n'"):
        store.add_trajectory("T4\n")
    with pytest.raises(StoreError, match=r'colour \'#aabbcc\\n\': expected "#rrggbb"'):
        store.add_trajectory("T4", color="#aabbcc\n")
    with pytest.raises(StoreError, match=r"snapshot at_m: expected a finite number of metres ≥ 0 .*, got -1"):
        store.add_snapshot("intersection", "T1", images=[(image(1), None)], edge_to="T3", at_m=-1)
    with pytest.raises(StoreError, match=r"snapshot image 1: expected an RGB uint8 array"):
        store.add_snapshot("intersection", "T1", images=[(image(1), None), (image(2)[:, :, 0], None)], edge_to="T3")
    assert digest(store.root) == files
    assert counts(store) == (3, 4, 7)


@pytest.mark.parametrize("name", ["nl\n", "ok\n", "a\nb", "T1\r"])
def test_project_names_with_line_breaks_are_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str) -> None:
    monkeypatch.setenv("TNG_PROJECTS", str(tmp_path))
    with pytest.raises(StoreError, match=r"project name .*no line breaks"):
        open_or_create(name, "office")
    assert list(tmp_path.iterdir()) == []


def test_a_zero_byte_database_is_refused_not_reinitialised(store: ProjectStore) -> None:
    store.close()
    (store.root / "project.db").write_bytes(b"")
    images = sorted(p.name for p in store.root.rglob("*.jpg"))
    with pytest.raises(StoreError, match=r"project\.db: the project database is empty \(0 bytes\); restore project\.db from a backup"):
        ProjectStore.open(store.root)
    with pytest.raises(StoreError, match="empty"):
        ProjectStore.create(store.root, world="office", exist_ok=True)
    assert (store.root / "project.db").stat().st_size == 0
    assert sorted(p.name for p in store.root.rglob("*.jpg")) == images


def test_damaged_pages_give_the_projects_error_naming_the_file(store: ProjectStore) -> None:
    store.close()
    db = store.root / "project.db"
    data = bytearray(db.read_bytes())
    page = 4096
    assert len(data) > 4 * page
    data[2 * page : 4 * page] = b"\xa5" * (2 * page)  # two pages of garbage after the header page
    db.write_bytes(bytes(data))
    with pytest.raises(StoreError, match=r"project\.db: the project database is damaged .*project check"):
        ProjectStore.open(store.root)


@pytest.mark.parametrize("version", [-5, 0])
def test_an_unknown_schema_version_is_refused(store: ProjectStore, version: int) -> None:
    store.close()
    conn = sqlite3.connect(store.root / "project.db")
    conn.execute(f"PRAGMA user_version = {version}")
    conn.close()
    with pytest.raises(StoreError, match=rf"schema version {version} is not one TNG Studio writes \(1 to \d+\)"):
        ProjectStore.open(store.root)


def test_a_pass_that_did_not_move_is_not_complete(store: ProjectStore) -> None:
    p = store.start_pass("T1", "operator")
    with pytest.raises(StoreError, match=r"pass 2 of T1: 0 frame\(s\) over 0\.0 m; a complete pass has at least 2 frames and moves"):
        store.finish_pass(p.id)
    for k in range(3):
        store.add_frame(p.id, image(k), 0.1 * k, 0.0, 0.0, (0.0, 0.0, 0.0, 0.0), "operator")
    with pytest.raises(StoreError, match=r"3 frame\(s\) over 0\.0 m"):
        store.finish_pass(p.id)
    assert store.get_pass(p.id).status == "recording"


def _dead_pid() -> int:
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True, check=True)
    return int(proc.stdout)


def test_check_finds_interrupted_passes_temp_files_and_missing_images_and_repairs_the_safe_ones(store: ProjectStore) -> None:
    dead = _dead_pid()
    p = store.start_pass("T2", "operator")
    store.add_frame(p.id, image(1), 0.0, 0.5, 0.0, (0.0, 0.0, 0.0, 0.0), "operator")
    store.db.execute("UPDATE passes SET pid = ? WHERE id = ?", [dead, p.id])  # as if its recorder was killed
    store.db.conn.commit()
    live = store.start_pass("T3", "operator")  # recorded by this process: not interrupted
    stale = store.root / "models" / f".regression-T1-20260101-000000-{dead}.pt.tmp"
    stale.write_bytes(b"\0" * 1000)
    running = store.root / "models" / temp_name("regression-T1-x.pt")  # this process's: being written
    running.write_bytes(b"\0")
    (store.root / store.frames(1)[0].image).unlink()
    orphan = store.root / "images" / "000001" / "000099.jpg"
    orphan.write_bytes(b"jpeg")

    report = check_project(store)
    assert not report.ok and report.database == "ok"
    assert [x.id for x in report.interrupted] == [p.id] and live.id not in [x.id for x in report.interrupted]
    assert report.stale_temps == (f"models/{stale.name}",)
    assert report.missing_images == ("images/000001/000000.jpg",)
    assert report.orphaned_images == ("images/000001/000099.jpg",)
    done = repair(store, report)
    assert done == ["marked 1 pass(es) interrupted (frames kept; resume or discard them in the studio)", f"removed models/{stale.name}"]
    assert store.get_pass(p.id).status == "interrupted" and store.get_pass(live.id).status == "recording"
    assert not stale.exists() and running.exists() and orphan.exists()
    again = check_project(store)
    assert again.stale_temps == () and again.interrupted == () and [x.id for x in again.marked] == [p.id]
    assert again.lines() == [
        "1 image(s) the database refers to are missing, e.g. images/000001/000000.jpg",
        "1 image file(s) no row refers to, e.g. images/000001/000099.jpg (kept)",
    ]


def test_a_killed_publishers_temp_model_is_removed_when_a_job_runner_starts(store: ProjectStore) -> None:
    from tng_studio.job_kinds import StudioJobRunner

    stale = store.root / "models" / f".regression-T1-20260101-000000-{_dead_pid()}.pt.tmp"
    stale.write_bytes(b"\0" * 1000)
    mine = store.root / "models" / temp_name("detection-T1-x.pt")
    mine.write_bytes(b"\0")
    runner = StudioJobRunner(store.root)
    try:
        runner.poll()
    finally:
        runner.close()
    assert not stale.exists() and mine.exists()


def test_a_project_being_created_is_never_seen_half_made(tmp_path: Path) -> None:
    """A reader polling a project folder while it is created sees no project, or the whole one."""
    import threading

    seen: list[str] = []
    done = threading.Event()

    def poll(root: Path) -> None:
        while not done.is_set():
            try:
                with ProjectStore.open(root) as store:
                    seen.append(f"ok {store.world}")
            except StoreError as exc:
                seen.append(str(exc))

    for k in range(20):
        root = tmp_path / f"p{k}"
        done.clear()
        reader = threading.Thread(target=poll, args=(root,))
        reader.start()
        ProjectStore.create(root, "office").close()
        done.set()
        reader.join()
        assert not [p for p in root.iterdir() if p.name.startswith(".")], "a temporary file was left behind"
    refused = {s for s in seen if not s.startswith("ok")}
    assert all("no such project folder" in s or "not a TNG Studio project" in s for s in refused), refused
    assert "ok office" in seen
