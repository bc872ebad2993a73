"""Teaching: passes, marks, undo and discard through the one service that drives the sim; a real
SIGKILL in the middle of recording loses at most the frame in flight; a write error stops
recording with a clear message and keeps what was recorded."""

from __future__ import annotations

import itertools
import math
import os
import resource
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import cv2
import pytest

from sim.robot import Command
from sim.sim import Sim, SimConfig
from sim.world import World
from tng_studio.store import ProjectStore
from tng_studio.teach import KEEP_MOVE_M, KEEP_TURN, TeachError, TeachingService, route_meetings


def cli(*args: str, projects: Path, **kw) -> subprocess.Popen:  # type: ignore[no-untyped-def, type-arg]
    env = {**os.environ, "TNG_PROJECTS": str(projects)}
    return subprocess.Popen(
        [sys.executable, "-m", "tng_studio", *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


def test_teach_a_pass_mark_undo_and_discard(office: World, tmp_path: Path) -> None:
    with ProjectStore.create(tmp_path / "teach", "office") as store, Sim(office) as sim:
        service = TeachingService(store, sim)
        service.last_observation = sim.reset(0, "T1")
        with pytest.raises(TeachError, match="no pass is being recorded"):
            service.mark_goal()
        store.add_trajectory("B")
        p = service.start_pass("A")
        for _ in range(12):
            service.step(Command(0.6, 0.0))
        inter = service.mark_intersection("B")
        goal = service.mark_goal("end of corridor")
        assert len(inter.images) == 3 and store.edge("A", "B").id == inter.edge_id
        undone = service.undo_last_mark()
        assert undone is not None and undone.snapshot == goal and undone.removed_edge is None
        assert [s.id for s in store.snapshots()] == [inter.id]
        done = service.stop_pass()
        assert done.frame_count == 12 and done.status == "complete" and done.distance > 0.5
        frames = store.frames(p.id)
        assert frames[0].odom_distance < frames[-1].odom_distance
        assert all(f.gt_x is not None for f in frames)
        service.start_pass("A")
        for _ in range(3):
            service.step(Command(0.6, 0.0))
        discarded = service.discard_pass()
        assert discarded.status == "discarded" and store.frames(discarded.id) == []
        with pytest.raises(TeachError, match="already recording"):
            service.start_pass("A")
            service.start_pass("A")


def test_undo_takes_the_whole_mark_back_and_redo_makes_it_again(office: World, tmp_path: Path) -> None:
    with ProjectStore.create(tmp_path / "undo", "office") as store, Sim(office) as sim:
        service = TeachingService(store, sim)
        service.last_observation = sim.reset(0, "T1")
        store.add_trajectory("B")
        service.start_pass("A")
        for _ in range(12):
            service.step(Command(0.6, 0.0))
        inter = service.mark_intersection("B", turn=math.pi / 2)
        assert store.edge("A", "B").turn == pytest.approx(math.pi / 2)
        undone = service.undo_last_mark()
        assert undone is not None and undone.snapshot == inter and undone.removed_edge == ("A", "B")
        assert store.edges() == [] and store.snapshots() == []  # no edge without a snapshot is left
        assert service.undo_last_mark() is None
        redone = service.redo_mark()
        assert redone is not None and redone.edge == ("A", "B")
        assert [i.frame_id for i in redone.snapshot.images] == [i.frame_id for i in inter.images]
        assert store.edge("A", "B").turn == pytest.approx(math.pi / 2) and service.redo_mark() is None
        service.undo_last_mark()
        service.mark_goal("here")  # a new mark: what was undone before it cannot be redone
        assert service.redo_mark() is None and [s.kind for s in store.snapshots()] == ["goal"]
        service.stop_pass()


def test_standing_still_records_no_frames_and_driving_slowly_records_every_one(office: World, tmp_path: Path) -> None:
    with ProjectStore.create(tmp_path / "still", "office") as store, Sim(office) as sim:
        service = TeachingService(store, sim)
        service.last_observation = sim.reset(0, "T1")
        p = service.start_pass("A")
        for _ in range(20):  # the operator looks around before driving
            service.step(Command(0.0, 0.0))
        assert store.get_pass(p.id).frame_count == 1  # the view at the start, once
        for _ in range(10):  # the slowest settings: 0.1 m/s, then 0.2 rad/s in place
            service.step(Command(0.1, 0.0))
        for _ in range(10):
            service.step(Command(0.0, 0.2))
        # Every step's view but the first, which was still the view at rest (a frame records the view a command was chosen on).
        assert store.get_pass(p.id).frame_count == 1 + 19
        for _ in range(30):  # stopped (the robot brakes within a few steps), then stands still
            service.step(Command(0.0, 0.0))
        stopped = store.get_pass(p.id).frame_count
        assert stopped <= 20 + 4
        service.step(Command(0.0, 0.0))
        assert store.get_pass(p.id).frame_count == stopped
        done = service.stop_pass()
        frames = store.frames(done.id)
        moved = [
            max(b.odom_distance - a.odom_distance, abs(math.remainder(b.odom_theta - a.odom_theta, math.tau)))
            for a, b in itertools.pairwise(frames)
        ]
        assert min(moved) >= min(KEEP_MOVE_M, KEEP_TURN)


def test_office_routes_meet_in_a_strongly_connected_graph(office: World) -> None:
    import networkx as nx

    meetings = route_meetings(office)
    g = nx.DiGraph([(m.src, m.dst) for m in meetings])
    assert set(g.nodes) == {"T1", "T2", "T3", "T4", "T5"} and nx.is_strongly_connected(g)
    turns = {round(abs(m.turn), 1) for m in meetings}
    assert 0.0 in turns and 1.6 in turns  # straight-on switches and perpendicular ones


def _frame_rows(db: Path) -> int:
    conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5)
    try:
        return int(conn.execute("SELECT COUNT(*) FROM frames").fetchone()[0])
    except sqlite3.OperationalError:
        return 0
    finally:
        conn.close()


@pytest.mark.slow
def test_sigkill_mid_recording_loses_at_most_the_frame_in_flight(office: World, tmp_path: Path) -> None:
    proc = cli("record", "--project", "killed", "--world", "office", "--route", "T1", "--passes", "1", projects=tmp_path)
    db = tmp_path / "killed" / "project.db"
    deadline = time.time() + 120
    while time.time() < deadline and (not db.exists() or _frame_rows(db) < 60):
        time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    with ProjectStore.open(tmp_path / "killed") as store:
        assert store.integrity_check() == "ok"
        (p,) = store.passes("T1")
        assert p.status == "recording"  # interrupted, not lost
        frames = store.frames(p.id)
        assert len(frames) >= 60 and [f.seq for f in frames] == list(range(len(frames)))
        for f in frames:  # no row points at a missing or partial image
            assert cv2.imread(str(store.root / f.image)) is not None, f.image
        # Continue the same pass ...
        with Sim(office, SimConfig()) as sim:
            service = TeachingService(store, sim)
            service.last_observation = sim.reset(0, "T1")
            service.resume_pass(p.id)
            for _ in range(5):
                service.step(Command(0.5, 0.0))
            resumed = service.stop_pass()
        assert resumed.status == "complete" and resumed.frame_count == len(frames) + 5
        after = store.frames(p.id)
        assert [f.seq for f in after] == list(range(len(frames) + 5))
        assert after[-1].odom_distance > frames[-1].odom_distance
    # ... or record a new one.
    again = cli("record", "--project", "killed", "--world", "office", "--route", "T4", "--passes", "1", projects=tmp_path)
    _out, err = again.communicate(timeout=300)
    assert again.returncode == 0, err
    with ProjectStore.open(tmp_path / "killed") as store:
        assert [t.name for t in store.trajectories()] == ["T1", "T4"]


def _limit_file_size() -> None:
    resource.setrlimit(resource.RLIMIT_FSIZE, (2_500_000, 2_500_000))
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)


@pytest.mark.slow
def test_write_error_stops_recording_clearly_and_keeps_what_was_recorded(tmp_path: Path) -> None:
    # A real write failure: files may not grow past 2.5 MB (the database log reaches that first).
    proc = cli(
        "record",
        "--project",
        "full",
        "--world",
        "office",
        "--route",
        "T2",
        "--passes",
        "1",
        projects=tmp_path,
        preexec_fn=_limit_file_size,
    )
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 2, (out, err)
    assert "error:" in err and "what was saved before is kept" in err
    assert "free disk space" in err
    with ProjectStore.open(tmp_path / "full") as store:
        assert store.integrity_check() == "ok"
        frames = store.frames(store.passes("T2")[0].id)
        assert len(frames) > 10
        assert all(cv2.imread(str(store.root / f.image)) is not None for f in frames)
