"""The project store keeps what the operator teaches: safely, inspectable, ready for training."""

from __future__ import annotations

import json
import shutil
import sqlite3
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

from tng_studio import graph_file
from tng_studio.errors import StoreError
from tng_studio.projects import open_or_create
from tng_studio.store import SCHEMA_VERSION, ProjectStore


def image(seed: int) -> np.ndarray:
    """A smooth picture (JPEG keeps it within a few grey levels), different for each seed."""
    ys, xs = np.mgrid[0:120, 0:160]
    rgb = np.stack([xs * 1.5 + seed * 10, ys * 2.0, (xs + ys + seed * 30) % 255], axis=-1)
    return np.clip(rgb, 0, 255).astype(np.uint8)


def record(store: ProjectStore, trajectory: str, frames: int = 5, complete: bool = True) -> int:
    if trajectory not in {t.name for t in store.trajectories()}:
        store.add_trajectory(trajectory, world="office")
    p = store.start_pass(trajectory, "operator")
    for k in range(frames):
        store.add_frame(p.id, image(k), 0.1 * k, 0.5, 0.0, (0.05 * k, 0.0, 0.0, 0.05 * k), "operator", (1.0 + k, 2.0, 0.0))
    if complete:
        store.finish_pass(p.id)
    return p.id


@pytest.fixture
def store(tmp_path: Path) -> ProjectStore:
    s = ProjectStore.create(tmp_path / "proj", world="office")
    yield s
    s.close()


def test_a_new_project_is_a_folder_with_a_wal_database(store: ProjectStore) -> None:
    assert (store.root / "project.db").is_file()
    assert store.db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert store.db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    assert {
        "trajectories",
        "passes",
        "frames",
        "snapshots",
        "snapshot_images",
        "edges",
        "models",
        "jobs",
        "runs",
    } <= set(store.db.table_names())


def test_frames_keep_image_command_odometry_driver_and_truth_apart(store: ProjectStore) -> None:
    pid = record(store, "T1", frames=3)
    frames = store.frames(pid)
    assert [f.seq for f in frames] == [0, 1, 2]
    f = frames[2]
    assert (f.v, f.w, f.odom_distance, f.driver) == (0.5, 0.0, pytest.approx(0.1), "operator")
    assert (f.gt_x, f.gt_y) == (3.0, 2.0)
    decoded = store.load_image(f.image)
    assert decoded.shape == (120, 160, 3) and np.abs(decoded.astype(int) - image(2)).mean() < 3
    p = store.get_pass(pid)
    assert p.status == "complete" and p.frame_count == 3 and p.number == 1


def test_passes_are_numbered_per_trajectory_and_discarding_deletes_their_images(store: ProjectStore) -> None:
    a, b = record(store, "T1"), record(store, "T1")
    assert [p.number for p in store.passes("T1")] == [1, 2]
    files = [store.root / f.image for f in store.frames(b)]
    store.discard_pass(b)
    assert not any(f.exists() for f in files)
    assert [p.id for p in store.passes("T1")] == [a]
    assert store.get_pass(b).status == "discarded"


def test_intersection_snapshot_creates_its_edge_and_goal_belongs_to_trajectory(store: ProjectStore) -> None:
    pid = record(store, "T1")
    record(store, "T2")
    frames = store.frames(pid)[-3:]
    snap = store.add_snapshot("intersection", "T1", frames=frames, edge_to="T2")
    assert snap.edge_id == store.edge("T1", "T2").id and len(snap.images) == 3
    assert store.edge("T1", "T2").at_m == pytest.approx(0.15)
    live = store.add_snapshot("goal", "T2", images=[(image(9), (5.0, 5.0, 0.0))], label="kitchen")
    assert live.kind == "goal" and (store.root / live.images[0].image).is_file()
    store.delete_snapshot(live.id)
    assert not (store.root / live.images[0].image).exists()
    assert [s.id for s in store.snapshots(kind="intersection")] == [snap.id]


def test_removing_an_edge_or_a_trajectory_keeps_the_recorded_frames_its_snapshots_picked(store: ProjectStore) -> None:
    pid = record(store, "T1")
    record(store, "T2")
    frames = store.frames(pid)[-3:]
    store.add_snapshot("intersection", "T1", frames=frames, edge_to="T2")
    live = store.add_snapshot("intersection", "T1", images=[(image(7), None)], edge_to="T2")
    store.remove_edge("T1", "T2")
    assert all((store.root / f.image).is_file() for f in frames)  # still T1's pass: it trains T1's models
    assert not (store.root / live.images[0].image).exists()  # captured for the snapshot: gone with it
    store.add_snapshot("intersection", "T1", frames=frames, edge_to="T2")
    store.delete_trajectory("T2")
    assert all((store.root / f.image).is_file() for f in frames) and store.edges() == []


def test_validation_names_unreachable_pairs_missing_snapshots_and_few_passes(store: ProjectStore) -> None:
    record(store, "A")
    record(store, "B")
    store.add_edge("A", "B")
    report = store.validate()
    assert ("B", "A") in report.unreachable and ("A", "B") not in report.unreachable
    assert report.edges_without_snapshots == (("A", "B"),)
    assert ("A", 1) in report.few_passes
    assert set(report.untrained) == {"A", "B"} and not report.ok
    assert "cannot reach A from B" in report.lines()


def test_graph_json_round_trip_gives_the_same_graph(store: ProjectStore, tmp_path: Path) -> None:
    for name in ("A", "B", "C"):
        record(store, name)
    store.add_edge("A", "B", at_m=3.0)
    store.add_edge("B", "C", turn=1.57)
    store.add_edge("C", "A")
    store.set_display("A", 0.2, 0.4)
    exported = store.export_graph()
    text = json.dumps(exported)
    other = ProjectStore.create(tmp_path / "other", world="office")
    for name in ("A", "B", "C"):
        record(other, name)
    other.add_edge("B", "A")  # to be replaced
    changes = graph_file.import_graph(other, json.loads(text))
    assert "removed B -> A" in changes and "added A -> B" in changes
    g1 = nx.node_link_graph(exported, edges="edges")
    g2 = nx.node_link_graph(other.export_graph(), edges="edges")
    assert set(g1.edges) == set(g2.edges) == {("A", "B"), ("B", "C"), ("C", "A")}
    assert g2.edges["A", "B"]["at_m"] == 3.0 and g2.edges["B", "C"]["turn"] == 1.57
    assert g2.nodes["A"]["display"] == [0.2, 0.4]
    other.close()


def test_a_copied_project_opens_in_its_new_folder(store: ProjectStore, tmp_path: Path) -> None:
    pid = record(store, "T1")
    store.close()
    copy = tmp_path / "elsewhere" / "copied"
    shutil.copytree(store.root, copy)
    with ProjectStore.open(copy) as moved:
        frame = moved.frames(pid)[0]
        assert moved.load_image(frame.image).shape == (120, 160, 3)
        assert moved.name == "copied" and moved.trajectories()[0].name == "T1"


@pytest.mark.parametrize("name", ["../evil", "a/b", ".hidden", "", "x" * 65, "sp ace", "..", "a\\b"])
def test_bad_project_names_are_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str) -> None:
    monkeypatch.setenv("TNG_PROJECTS", str(tmp_path))
    with pytest.raises(StoreError, match=r"project name .*no path separators, no '\.\.', no hidden names"):
        open_or_create(name, "office")
    assert list(tmp_path.iterdir()) == []


def test_not_a_project_newer_schema_and_missing_image_say_what_to_do(store: ProjectStore, tmp_path: Path) -> None:
    plain = tmp_path / "plain"
    plain.mkdir()
    with pytest.raises(StoreError, match=r"plain: not a TNG Studio project \(no project.db\)"):
        ProjectStore.open(plain)
    with pytest.raises(StoreError, match="no such project folder"):
        ProjectStore.open(tmp_path / "nowhere")
    pid = record(store, "T1")
    frame = store.frames(pid)[0]
    (store.root / frame.image).unlink()
    with pytest.raises(StoreError, match=r"000000\.jpg: image missing or unreadable; restore it"):
        store.load_image(frame.image)
    store.close()
    conn = sqlite3.connect(store.root / "project.db")
    conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    conn.close()
    with pytest.raises(StoreError, match=rf"schema version {SCHEMA_VERSION + 1} is newer .* upgrade TNG Studio"):
        ProjectStore.open(store.root)


def test_trajectory_names_and_colours_are_validated(store: ProjectStore) -> None:
    store.add_trajectory("T1")
    with pytest.raises(StoreError, match="already used"):
        store.add_trajectory("T1")
    with pytest.raises(StoreError, match="trajectory name"):
        store.add_trajectory("bad/name")
    with pytest.raises(StoreError, match="colour"):
        store.add_trajectory("T2", color="blue")
    with pytest.raises(StoreError, match=r"trajectory 'T9': not in project 'proj' \(its trajectories: T1\)"):
        store.trajectory("T9")


def test_rename_and_delete_a_trajectory(store: ProjectStore) -> None:
    pid = record(store, "T1")
    store.discard_pass(record(store, "T1"))  # a discarded pass's row remains: deleting must not trip on it
    record(store, "T2")
    store.add_snapshot("intersection", "T1", frames=store.frames(pid)[-2:], edge_to="T2")
    store.rename_trajectory("T1", "Corridor A")
    assert store.edge("Corridor A", "T2")
    files = [store.root / f.image for f in store.frames(pid)]
    store.delete_trajectory("Corridor A")
    assert [t.name for t in store.trajectories()] == ["T2"]
    assert store.edges() == [] and store.snapshots() == [] and not any(f.exists() for f in files)
    assert store.integrity_check() == "ok"


def test_manifest_describes_the_data_for_other_tools(store: ProjectStore) -> None:
    pid = record(store, "T1")
    record(store, "T2")
    store.add_snapshot("intersection", "T1", frames=store.frames(pid)[-1:], edge_to="T2")
    m = store.manifest()
    assert m["format"] == "tng-project" and m["database"] == "project.db"
    assert m["trajectories"][0]["passes"][0]["frames"] == 5
    assert m["snapshots"][0]["edge"] == ["T1", "T2"]
    assert m["graph"]["edges"][0]["source"] == "T1"


def test_a_version_1_project_is_migrated_forward_keeping_its_data(tmp_path: Path) -> None:
    import sqlite_utils

    from tng_studio.store.schema import _migrate_to_1

    root = tmp_path / "old"
    (root / "images").mkdir(parents=True)
    db = sqlite_utils.Database(root / "project.db")
    _migrate_to_1(db)
    db.execute("PRAGMA user_version = 1")
    db.table("meta").insert_all([{"key": "name", "value": "old"}, {"key": "world", "value": "office"}])
    db.table("trajectories").insert({"name": "T1", "color": "#ff0000", "world": "office"})
    db.conn.commit()
    db.conn.close()
    with ProjectStore.open(root) as store:
        assert store.db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
        assert [t.name for t in store.trajectories()] == ["T1"]
        job = store.add_job("classifier", {})
        store.add_job_event(job.id, 0.5, 1, 0.25)
        assert store.job(job.id).progress == 0.5 and store.job_events(job.id)[0].loss == 0.25


def test_a_version_3_project_gains_pass_odometry_origins_and_the_track(tmp_path: Path) -> None:
    import sqlite_utils

    from tng_studio.store.schema import MIGRATIONS

    root = tmp_path / "v3"
    (root / "images").mkdir(parents=True)
    db = sqlite_utils.Database(root / "project.db")
    for version in (1, 2, 3):
        MIGRATIONS[version](db)
    db.execute("PRAGMA user_version = 3")
    db.table("meta").insert_all([{"key": "name", "value": "v3"}, {"key": "world", "value": "office"}])
    tid = db.table("trajectories").insert({"name": "T1", "color": "#ff0000", "world": "office"}).last_pk
    row = {"trajectory_id": tid, "number": 1, "status": "complete", "driver": "expert", "frame_count": 0, "distance": 5.0}
    db.table("passes").insert(row)
    db.conn.commit()
    db.conn.close()
    with ProjectStore.open(root) as store:
        old = store.passes()[0]
        assert old.odom_frame is None and old.odom0 is None  # recorded before: its own frame of reference
        new = store.start_pass("T1", "operator", odometry=("0123abcd0123abcd", 1.0, 2.0, 0.5, 7.0))
        assert new.odom_frame == "0123abcd0123abcd" and new.odom0 == (1.0, 2.0, 0.5, 7.0)
        image = np.zeros((120, 160, 3), np.uint8)
        store.add_track_point("0123abcd0123abcd", (0.0, 0.0, 0.0, 1.0), image, (3.0, 4.0, 0.1))
        store.add_track_point("0123abcd0123abcd", (0.1, 0.0, 0.0, 1.1))
        track = store.track("0123abcd0123abcd")
        assert [t.distance for t in track] == [1.0, 1.1] and track[0].gt == (3.0, 4.0, 0.1) and track[1].image is None
        assert track[0].image and store.load_image(track[0].image).shape == (120, 160, 3)
        assert store.track("0123abcd0123abcd", lo=1.05) == track[1:]


def test_a_mark_is_undone_whole_in_one_transaction_and_made_again(store: ProjectStore) -> None:
    a, b = record(store, "A", frames=12), record(store, "B", frames=12)
    # B marks the crossing toward A first: the edge B -> A, with its turn.
    snap_b, _ = store.add_mark("intersection", "B", store.frames(b)[-3:], edge_to="A", turn=-1.57)
    # Then A marks it toward B: its edge A -> B is created and enters B where B marked it; B -> A
    # learns where it enters A (here). That is the whole mark: three rows and a field of another edge.
    before = store.revision()
    snap, change = store.add_mark("intersection", "A", store.frames(a)[4:7], edge_to="B", turn=1.57)
    assert store.revision() == before + 1  # one transaction
    ab, ba = store.edge("A", "B"), store.edge("B", "A")
    assert change.edge_created and change.edge_id == ab.id == snap.edge_id
    assert (ab.at_m, ab.entry_m, ab.turn) == (pytest.approx(0.25), pytest.approx(snap_b.at_m), pytest.approx(1.57))
    assert ba.entry_m == pytest.approx(0.25)

    assert store.undo_mark(change)
    assert store.revision() == before + 2  # one transaction again
    assert [s.id for s in store.snapshots()] == [snap_b.id]
    with pytest.raises(StoreError, match="edge A -> B: not in the graph"):
        store.edge("A", "B")  # gone with the mark that created it: no edge without a snapshot is left behind
    assert store.edge("B", "A").entry_m is None and store.edge("B", "A").turn == pytest.approx(-1.57)
    assert store.validate().edges_without_snapshots == ()
    assert not store.undo_mark(change)  # twice: nothing left to take back

    again, _ = store.add_mark("intersection", "A", store.frames(a)[4:7], edge_to="B", turn=1.57)  # redo: the same request
    assert [i.frame_id for i in again.images] == [i.frame_id for i in snap.images]
    assert (store.edge("A", "B").at_m, store.edge("B", "A").entry_m) == (pytest.approx(0.25), pytest.approx(0.25))


def test_undoing_a_second_mark_keeps_the_edge_and_what_the_first_told_it(store: ProjectStore) -> None:
    a1, a2 = record(store, "A", frames=12), record(store, "A", frames=12)
    record(store, "B")
    first, _ = store.add_mark("intersection", "A", store.frames(a1)[4:7], edge_to="B", turn=1.57)
    _, second = store.add_mark("intersection", "A", store.frames(a2)[6:9], edge_to="B", turn=0.0)
    assert not second.edge_created and second.filled == ()  # the edge knew its place and turn already
    store.undo_mark(second)
    e = store.edge("A", "B")
    assert [s.id for s in store.snapshots()] == [first.id] and (e.at_m, e.turn) == (pytest.approx(0.25), pytest.approx(1.57))
    # An edge the mark created, that another snapshot joined since, stays with what it knows.
    record(store, "C")
    _, made = store.add_mark("intersection", "A", store.frames(a1)[4:7], edge_to="C", turn=1.57)
    store.add_snapshot("intersection", "A", frames=store.frames(a2)[:2], edge_to="C")
    store.undo_mark(made)
    assert store.edge("A", "C").turn == pytest.approx(1.57) and len(store.snapshots(edge=("A", "C"))) == 1


def test_a_mark_on_frames_of_a_discarded_pass_is_refused_and_changes_nothing(store: ProjectStore) -> None:
    a = record(store, "A", frames=6)
    record(store, "B")
    frames = store.frames(a)[-3:]
    store.discard_pass(a)
    before = store.revision()
    with pytest.raises(StoreError, match="no longer in the project"):
        store.add_mark("intersection", "A", frames, edge_to="B", turn=0.0)
    assert store.revision() == before and store.edges() == [] and store.snapshots() == []


def test_the_revision_counts_changes_readers_show_in_any_connection_not_streamed_frames(store: ProjectStore) -> None:
    with ProjectStore.open(store.root) as other:  # a job's own connection, say
        r0 = other.revision()
        store.add_trajectory("A")
        assert other.revision() == r0 + 1
        p = store.start_pass("A", "operator")
        r1 = other.revision()
        for k in range(4):  # frames stream in at 10 Hz while recording: read live, not as a change
            store.add_frame(p.id, image(k), 0.1 * k, 0.5, 0.0, (0.05 * k, 0.0, 0.0, 0.05 * k), "operator")
        job = store.add_job("regression", {"trajectory": "A"})
        store.add_job_event(job.id, 0.5, 1, 0.1)
        store.update_job(job.id, pid=123)
        assert other.revision() == r1 + 1  # the job queued; its progress and pid are not changes
        store.finish_pass(p.id)
        assert store.set_job_status_if(job.id, ["queued"], "running") and not store.set_job_status_if(job.id, ["queued"], "done")
        assert other.revision() == r1 + 3


def test_the_current_model_of_a_kind_is_the_newest_per_trajectory_and_none_before_any(store: ProjectStore) -> None:
    record(store, "T1")
    record(store, "T2")
    t1, t2 = store.trajectory("T1").id, store.trajectory("T2").id
    assert store.current_model("regression", t1) is None and store.current_model("classifier") is None
    first = store.add_model("regression", "models/r1.pt", t1, {})
    other = store.add_model("regression", "models/r2.pt", t2, {})
    newer = store.add_model("regression", "models/r3.pt", t1, {})
    project_wide = store.add_model("classifier", "models/c.pt", None, {})
    assert store.current_model("regression", t1) == newer  # the older one of T1 is superseded
    assert store.current_model("regression", t2) == other  # T1's newer model leaves T2's alone
    assert store.current_model("classifier") == project_wide
    assert store.current_model("regression") is None  # regression models belong to trajectories
    assert store.model(first.id).status == "superseded"
