"""The project store: the one module that owns a project's SQLite database.

A project is a folder ``projects/<name>/`` holding ``project.db`` (SQLite through sqlite-utils,
WAL mode, a schema version in ``PRAGMA user_version`` with forward migrations), camera images as
JPEG files under ``images/``, model files under ``models/`` and run reports under ``runs/``. Paths
in the database are relative to the project folder, so a copied project opens where it lands.

The store hands out frozen dataclasses, never rows. Images are written to a temporary name and
renamed into place before their row is inserted, so a row never points at a missing or partial
image, even if the process is killed mid-write.
"""

from __future__ import annotations

import json
import math
import os
import re
import sqlite3
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import sqlite_utils

from tng_studio import checks
from tng_studio.errors import StoreError
from tng_studio.schema import MIGRATIONS, SCHEMA_VERSION

DB_NAME = "project.db"
JPEG_QUALITY = 90
RECOMMENDED_PASSES = 3
MIN_PASS_FRAMES = 2  # a pass completes with at least two frames: one frame shows no motion to learn
NAME_RE = checks.PROJECT_NAME_RE  # match with fullmatch
TRAJECTORY_NAME_RE = checks.TRAJECTORY_NAME_RE  # match with fullmatch
PALETTE = ("#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#42d4f4", "#f032e6", "#bfef45", "#469990", "#9a6324")

Driver = Literal["operator", "expert", "dagger"]
# "interrupted": left recording by a recorder that was killed (`project check --repair` marks it).
PassStatus = Literal["recording", "complete", "discarded", "interrupted"]
SnapshotKind = Literal["intersection", "goal"]
_IMREAD_RGB: int | None = getattr(cv2, "IMREAD_COLOR_RGB", None)  # OpenCV 4.10+ decodes to RGB itself


# ---- values handed out ---------------------------------------------------------------------


@dataclass(frozen=True)
class EdgeSpec:
    """One validated edge of a graph file (:mod:`tng_studio.graph_file`) (metres and radians; None where the file says null)."""

    src: str
    dst: str
    weight: float | None
    at_m: float | None
    entry_m: float | None
    turn: float | None


@dataclass(frozen=True)
class Trajectory:
    id: int
    name: str
    color: str
    world: str
    route: str | None  # the simulator route it was taught on, if any (metrics only)
    notes: str
    display: tuple[float, float] | None  # position of its marker in the graph diagram
    created: float


@dataclass(frozen=True)
class Pass:
    id: int
    trajectory_id: int
    number: int  # 1, 2, 3 ... within its trajectory
    status: PassStatus
    driver: Driver
    seed: int | None
    variation: str
    started: float
    ended: float | None
    frame_count: int
    distance: float  # odometry metres
    # Where the pass started in the robot's continuing odometry (x, y, theta, distance), and the
    # name of that odometry's frame: passes driven one after another, without the robot being
    # reset or carried, share it. None for passes recorded before schema version 4.
    odom_frame: str | None = None
    odom0: tuple[float, float, float, float] | None = None


@dataclass(frozen=True)
class TrackPoint:
    """The robot's continuing odometry between passes (see :meth:`ProjectStore.add_track_point`)."""

    id: int
    x: float
    y: float
    theta: float
    distance: float
    image: str | None  # a camera frame kept with the point (every few of them), relative to the project folder
    gt: tuple[float, float, float] | None = None  # the simulator's true pose: metrics only


@dataclass(frozen=True)
class Frame:
    id: int
    pass_id: int
    seq: int
    t: float  # seconds since the pass started
    image: str  # path relative to the project folder
    v: float  # commanded m/s
    w: float  # commanded rad/s
    odom_x: float
    odom_y: float
    odom_theta: float
    odom_distance: float  # odometry metres since the pass started
    driver: Driver
    gt_x: float | None  # simulator ground truth: metrics only, never a model input
    gt_y: float | None
    gt_theta: float | None


@dataclass(frozen=True)
class Edge:
    """A directed edge i -> j of the graph: an intersection where trajectory ``src`` can be left
    for trajectory ``dst``."""

    id: int
    src: int
    dst: int
    weight: float  # metres: set explicitly, or the expected odometry travel on the source before leaving it
    at_m: float | None  # odometry metres along the source trajectory where it was marked
    entry_m: float | None  # odometry metres along the target where it is entered, if known
    turn: float | None  # radians from leaving the source to heading along the target, if known
    display: dict[str, Any]


@dataclass(frozen=True)
class SnapshotImage:
    id: int
    image: str
    frame_id: int | None
    gt_x: float | None
    gt_y: float | None
    gt_theta: float | None


@dataclass(frozen=True)
class Snapshot:
    """A few images of a place: an intersection of an edge (taken on its source trajectory) or
    a goal on a trajectory."""

    id: int
    kind: SnapshotKind
    edge_id: int | None
    trajectory_id: int
    pass_id: int | None
    at_m: float | None
    marked_by: str
    label: str
    created: float
    images: tuple[SnapshotImage, ...]


@dataclass(frozen=True)
class MarkChange:
    """What one mark changed in the project (:meth:`ProjectStore.add_mark`), so that undoing it
    takes all of it back: the snapshot it added, the edge it belongs to and whether the mark
    created it, and the edge fields it filled in (they were unknown before)."""

    snapshot_id: int
    edge_id: int | None = None
    edge_created: bool = False
    filled: tuple[tuple[int, str, float], ...] = ()  # (edge id, column: at_m / entry_m / turn, value)


@dataclass(frozen=True)
class Job:
    id: int
    kind: str
    params: dict[str, Any]
    status: str  # queued, running, done, failed, cancelling, cancelled
    progress: float  # 0..1
    epoch: int | None
    loss: float | None
    created: float
    started: float | None
    ended: float | None
    log: str | None  # path relative to the project
    error: str | None
    model_id: int | None
    pid: int | None = None  # the process running it, while it runs


@dataclass(frozen=True)
class JobEvent:
    id: int
    t: float
    progress: float
    epoch: int | None
    loss: float | None
    message: str


@dataclass(frozen=True)
class ModelRecord:
    id: int
    kind: str  # regression, detection, classifier, recogniser
    trajectory_id: int | None
    path: str
    created: float
    encoder: str | None
    meta: dict[str, Any]
    metrics: dict[str, Any]
    status: str


@dataclass(frozen=True)
class ValidationReport:
    unreachable: tuple[tuple[str, str], ...]  # (from, to) trajectory names with no path
    edges_without_snapshots: tuple[tuple[str, str], ...]
    few_passes: tuple[tuple[str, int], ...]  # (trajectory, complete passes) below RECOMMENDED_PASSES
    untrained: tuple[str, ...]  # trajectories without a trained controller
    without_goal: tuple[str, ...]  # trajectories without a goal snapshot

    @property
    def ok(self) -> bool:
        return not (self.unreachable or self.edges_without_snapshots or self.few_passes)

    def lines(self, include_untrained: bool = True) -> list[str]:
        out = [f"cannot reach {b} from {a}" for a, b in self.unreachable]
        out += [f"edge {a} -> {b} has no intersection snapshot" for a, b in self.edges_without_snapshots]
        out += [f"{t} has {n} complete pass(es); {RECOMMENDED_PASSES} recommended" for t, n in self.few_passes]
        if include_untrained:
            out += [f"{t} has no trained controller" for t in self.untrained]
        out += [f"{t} has no goal snapshot" for t in self.without_goal]
        return out


# ---- the store -----------------------------------------------------------------------------


def validate_project_name(name: str) -> str:
    return checks.project_name(name)


class ProjectStore:
    """One open project. Use :meth:`create` or :meth:`open`; close it (or use ``with``)."""

    def __init__(self, root: Path, db: sqlite_utils.Database) -> None:
        self.root = root
        self.db = db

    # ---- opening ---------------------------------------------------------------------------

    @classmethod
    def create(cls, root: Path | str, world: str, exist_ok: bool = False) -> ProjectStore:
        """Create the project folder ``root`` (its last part is the project name)."""
        root = Path(root)
        validate_project_name(root.name)
        if (root / DB_NAME).exists():
            if exist_ok:
                return cls.open(root)
            raise StoreError(f"{root}: a project already exists there; open it, or choose another name")
        if root.exists() and any(root.iterdir()):
            raise StoreError(f"{root}: the folder exists and is not an empty project; choose another name")
        for sub in ("images", "snapshots", "models", "runs"):
            (root / sub).mkdir(parents=True, exist_ok=True)
        # The database is built under a temporary name and linked into place whole: a process that
        # opens the project meanwhile (a job, `project show`, a second studio) never sees a file
        # without its schema, and of two creating at once exactly one wins.
        building = root / f".{DB_NAME}.{os.getpid()}.tmp"
        building.unlink(missing_ok=True)
        store = cls(root, cls._connect(building))
        try:
            store._migrate()
            with store.db.conn:
                store.db.table("meta").insert_all(
                    [
                        {"key": "name", "value": root.name},
                        {"key": "world", "value": world},
                        {"key": "created", "value": repr(time.time())},
                    ],
                    replace=True,
                )
            store.db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        finally:
            store.db.conn.close()  # the last connection: SQLite folds the WAL into the file and removes it
        try:
            try:
                os.link(building, root / DB_NAME)
            except FileExistsError:
                raise
            except OSError:  # a filesystem without hard links: rename, unless one appeared meanwhile
                if (root / DB_NAME).exists():
                    raise FileExistsError(root / DB_NAME) from None
                os.replace(building, root / DB_NAME)
        except FileExistsError:
            if not exist_ok:
                raise StoreError(f"{root}: a project was created there meanwhile; open it, or choose another name") from None
        finally:
            for leftover in (building, building.with_name(building.name + "-wal"), building.with_name(building.name + "-shm")):
                leftover.unlink(missing_ok=True)
        return cls.open(root)

    @classmethod
    def open(cls, root: Path | str, verify: bool = True) -> ProjectStore:
        """Open an existing project, migrating its schema forward. An existing file is never
        re-initialised: an empty, damaged or unknown-version database is a StoreError naming the
        file and the fix. ``verify`` runs SQLite's quick_check (about 0.3 ms per 1000 frames);
        ``project check`` opens without it to report the damage itself."""
        root = Path(root)
        path = root / DB_NAME
        if not root.is_dir():
            raise StoreError(f"{root}: no such project folder; create it with `tng-studio record --project ...`")
        if not path.is_file():
            raise StoreError(f"{root}: not a TNG Studio project (no {DB_NAME}); point at a project folder")
        restore = f"restore {DB_NAME} from a backup (the images and models in {root} are kept)"
        if path.stat().st_size == 0 and not _nonempty(path.with_name(DB_NAME + "-wal")):
            raise StoreError(f"{path}: the project database is empty (0 bytes); {restore}")
        db = cls._connect(path)
        try:
            version = int(db.execute("PRAGMA user_version").fetchone()[0])
            if version > SCHEMA_VERSION:
                raise StoreError(
                    f"{path}: schema version {version} is newer than this TNG Studio understands ({SCHEMA_VERSION}); "
                    "upgrade TNG Studio to open it"
                )
            if version < 1:
                raise StoreError(
                    f"{path}: schema version {version} is not one TNG Studio writes (1 to {SCHEMA_VERSION}): "
                    f"the file is not an initialised project database or was altered; {restore}"
                )
            if verify and (result := db.execute("PRAGMA quick_check(1)").fetchone()[0]) != "ok":
                raise StoreError(
                    f"{path}: the project database is damaged ({' '.join(str(result).split())}); "
                    f"run `tng-studio project check` on it, or {restore}"
                )
            store = cls(root, db)
            store._migrate()
        except sqlite3.DatabaseError as exc:
            db.conn.close()
            raise StoreError(f"{path}: the project database is damaged or not SQLite ({exc}); {restore}") from exc
        except StoreError:
            db.conn.close()
            raise
        return store

    @staticmethod
    def _connect(path: Path) -> sqlite_utils.Database:
        conn: sqlite3.Connection | None = None
        try:
            conn = sqlite3.connect(str(path), timeout=10.0, check_same_thread=False)
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=NORMAL")
            conn.execute("PRAGMA foreign_keys=ON")
        except sqlite3.DatabaseError as exc:
            if conn is not None:
                conn.close()
            raise StoreError(
                f"{path}: not a readable project database ({exc}); restore {DB_NAME} from a backup, or point at a project folder"
            ) from exc
        return sqlite_utils.Database(conn)

    def _migrate(self) -> None:
        version = int(self.db.execute("PRAGMA user_version").fetchone()[0])
        for target in range(version + 1, SCHEMA_VERSION + 1):
            with self.db.conn:
                MIGRATIONS[target](self.db)
                self.db.execute(f"PRAGMA user_version = {target}")

    def close(self) -> None:
        self.db.conn.close()

    def __enter__(self) -> ProjectStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def name(self) -> str:
        return self.root.name

    def _bump(self) -> None:
        """Raise the revision, inside the caller's transaction."""
        self.db.execute(
            "INSERT INTO meta (key, value) VALUES ('revision', '1') ON CONFLICT(key) DO UPDATE SET value = CAST(value AS INTEGER) + 1"
        )

    def revision(self) -> int:
        """A counter that goes up with every change a reader shows (see :meth:`_writing`), in any
        process: one cheap query tells a watcher whether the project changed since it last looked."""
        row = self.db.execute("SELECT value FROM meta WHERE key = 'revision'").fetchone()
        return int(row[0]) if row else 0

    @property
    def world(self) -> str:
        row = self.db.execute("SELECT value FROM meta WHERE key = 'world'").fetchone()
        return str(row[0]) if row else "office"

    @contextmanager
    def _writing(self, what: str, bump: bool = True) -> Iterator[None]:
        """One transaction; storage failures become a StoreError naming what was being written.
        With ``bump`` the project's :meth:`revision` goes up in the same transaction: every change a
        reader shows (trajectories, passes started or ended, marks, edges, jobs queued or ended,
        models) bumps it; the frames and progress events that stream in while recording or
        training do not (their counters are read live)."""
        try:
            with self.db.conn:
                yield
                if bump:
                    self._bump()
        except sqlite3.OperationalError as exc:
            raise StoreError(
                f"{self.root}: could not save {what}: {exc}; free disk space and retry — what was saved before is kept"
            ) from exc

    # ---- trajectories ----------------------------------------------------------------------

    def trajectories(self) -> list[Trajectory]:
        rows = self.db.execute("SELECT * FROM trajectories ORDER BY id").fetchall()
        return [_trajectory(_row(self.db, "trajectories", r)) for r in rows]

    def trajectory(self, key: int | str) -> Trajectory:
        column = "id" if isinstance(key, int) else "name"
        row = self.db.execute(f"SELECT * FROM trajectories WHERE {column} = ?", [key]).fetchone()
        if row is None:
            names = ", ".join(t.name for t in self.trajectories()) or "none yet"
            raise StoreError(f"trajectory {key!r}: not in project {self.name!r} (its trajectories: {names})")
        return _trajectory(_row(self.db, "trajectories", row))

    def add_trajectory(
        self, name: str, world: str | None = None, color: str | None = None, route: str | None = None, notes: str = ""
    ) -> Trajectory:
        checks.trajectory_name(name)
        if any(t.name == name for t in self.trajectories()):
            raise StoreError(f"trajectory name {name!r}: already used in project {self.name!r}; pick another name")
        if color is not None:
            checks.color(color)
        checks.text(notes, "notes", 10_000)
        n = len(self.trajectories())
        with self._writing(f"trajectory {name!r}"):
            tid = (
                self.db.table("trajectories")
                .insert(
                    {
                        "name": name,
                        "color": color or PALETTE[n % len(PALETTE)],
                        "world": world or self.world,
                        "route": route,
                        "notes": notes,
                        "created": time.time(),
                    }
                )
                .last_pk
            )
        return self.trajectory(_pk(tid))

    def rename_trajectory(self, key: int | str, new_name: str) -> Trajectory:
        t = self.trajectory(key)
        checks.trajectory_name(new_name)
        if new_name != t.name and any(o.name == new_name for o in self.trajectories()):
            raise StoreError(f"trajectory name {new_name!r}: already used in project {self.name!r}")
        with self._writing("the new name"):
            self.db.execute("UPDATE trajectories SET name = ? WHERE id = ?", [new_name, t.id])
        return self.trajectory(t.id)

    def set_display(self, key: int | str, x: float, y: float) -> None:
        t = self.trajectory(key)
        x, y = checks.fraction(x, "marker x"), checks.fraction(y, "marker y")
        with self._writing("the marker position"):
            self.db.execute("UPDATE trajectories SET display_x = ?, display_y = ? WHERE id = ?", [x, y, t.id])

    def delete_trajectory(self, key: int | str) -> None:
        """Delete a trajectory with its passes, frames, snapshots and edges (files included)."""
        t = self.trajectory(key)
        files: list[str] = []
        with self._writing(f"the deletion of {t.name!r}"):
            snaps = [
                r[0]
                for r in self.db.execute(
                    "SELECT s.id FROM snapshots s LEFT JOIN edges e ON s.edge_id = e.id "
                    "WHERE s.trajectory_id = ? OR e.src_id = ? OR e.dst_id = ?",
                    [t.id, t.id, t.id],
                ).fetchall()
            ]
            for sid in snaps:
                files += self._own_images(sid)
                self.db.execute("DELETE FROM snapshot_images WHERE snapshot_id = ?", [sid])
                self.db.execute("DELETE FROM snapshots WHERE id = ?", [sid])
            self.db.execute("DELETE FROM edges WHERE src_id = ? OR dst_id = ?", [t.id, t.id])
            for p in self.passes(t.id, include_discarded=True):  # a discarded pass's row still names the trajectory
                files += [r[0] for r in self.db.execute("SELECT image FROM frames WHERE pass_id = ?", [p.id])]
                self.db.execute(
                    "UPDATE snapshot_images SET frame_id = NULL WHERE frame_id IN (SELECT id FROM frames WHERE pass_id = ?)",
                    [p.id],
                )
                self.db.execute("DELETE FROM frames WHERE pass_id = ?", [p.id])
                self.db.execute("DELETE FROM passes WHERE id = ?", [p.id])
            self.db.execute("UPDATE models SET trajectory_id = NULL WHERE trajectory_id = ?", [t.id])
            self.db.execute("DELETE FROM trajectories WHERE id = ?", [t.id])
        self._remove_files(files)

    # ---- passes and frames -----------------------------------------------------------------

    def passes(self, trajectory: int | str | None = None, include_discarded: bool = False) -> list[Pass]:
        sql, where = "SELECT * FROM passes", []
        args: list[Any] = []
        if trajectory is not None:
            where.append("trajectory_id = ?")
            args.append(self.trajectory(trajectory).id)
        if not include_discarded:
            where.append("status != 'discarded'")
        if where:
            sql += " WHERE " + " AND ".join(where)
        rows = self.db.execute(sql + " ORDER BY id", args).fetchall()
        return [_pass(_row(self.db, "passes", r)) for r in rows]

    def get_pass(self, pass_id: int) -> Pass:
        row = self.db.execute("SELECT * FROM passes WHERE id = ?", [pass_id]).fetchone()
        if row is None:
            raise StoreError(f"pass {pass_id}: not in project {self.name!r}")
        return _pass(_row(self.db, "passes", row))

    def start_pass(
        self,
        trajectory: int | str,
        driver: Driver,
        seed: int | None = None,
        variation: str = "none",
        odometry: tuple[str, float, float, float, float] | None = None,
    ) -> Pass:
        """A new pass, recording. ``odometry`` is (frame name, x, y, theta, distance): where the pass
        starts in the robot's continuing odometry."""
        t = self.trajectory(trajectory)
        where = dict(zip(("odom_frame", "odom0_x", "odom0_y", "odom0_theta", "odom0_distance"), odometry, strict=True)) if odometry else {}
        number = 1 + int(self.db.execute("SELECT COALESCE(MAX(number), 0) FROM passes WHERE trajectory_id = ?", [t.id]).fetchone()[0])
        with self._writing(f"a new pass of {t.name!r}"):
            pid = (
                self.db.table("passes")
                .insert(
                    {
                        "trajectory_id": t.id,
                        "number": number,
                        "status": "recording",
                        "driver": driver,
                        "seed": seed,
                        "variation": variation,
                        "started": time.time(),
                        "frame_count": 0,
                        "distance": 0.0,
                        "pid": os.getpid(),
                        **where,
                    }
                )
                .last_pk
            )
        (self.root / "images" / f"{_pk(pid):06d}").mkdir(parents=True, exist_ok=True)
        return self.get_pass(_pk(pid))

    def add_frame(
        self,
        pass_id: int,
        image: np.ndarray,
        t: float,
        v: float,
        w: float,
        odom: tuple[float, float, float, float],
        driver: Driver,
        gt: tuple[float, float, float] | None = None,
    ) -> Frame:
        """Write one camera frame (JPEG) and its row. ``odom`` is (x, y, theta, distance) since the
        pass started; ``gt`` the simulator's true pose, kept for metrics only."""
        seq = int(self.db.execute("SELECT COALESCE(MAX(seq), -1) + 1 FROM frames WHERE pass_id = ?", [pass_id]).fetchone()[0])
        rel = f"images/{pass_id:06d}/{seq:06d}.jpg"
        self._write_jpeg(rel, image)
        row = {
            "pass_id": pass_id,
            "seq": seq,
            "t": t,
            "image": rel,
            "v": v,
            "w": w,
            "odom_x": odom[0],
            "odom_y": odom[1],
            "odom_theta": odom[2],
            "odom_distance": odom[3],
            "driver": driver,
            "gt_x": gt[0] if gt else None,
            "gt_y": gt[1] if gt else None,
            "gt_theta": gt[2] if gt else None,
        }
        with self._writing(f"frame {seq} of pass {pass_id}", bump=False):
            cur = self.db.execute(
                _INSERT_FRAME,
                row,
            )
            self.db.execute("UPDATE passes SET frame_count = frame_count + 1, distance = ? WHERE id = ?", [odom[3], pass_id])
        return _frame({"id": int(cur.lastrowid or 0), **row})

    def add_track_point(
        self,
        odom_frame: str,
        odom: tuple[float, float, float, float],
        image: np.ndarray | None = None,
        gt: tuple[float, float, float] | None = None,
    ) -> None:
        """Keep where the robot's odometry (x, y, theta, distance) was while no pass was recording
        (the drive from one pass to the next, which relates their starts), with the camera's view
        when ``image`` is given; ``gt`` the simulator's true pose, for metrics only."""
        with self._writing("a point of the odometry track", bump=False):
            cur = self.db.execute(
                "INSERT INTO odometry_track (odom_frame, x, y, theta, distance, gt_x, gt_y, gt_theta) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                [odom_frame, *odom, *(gt or (None, None, None))],
            )
            if image is not None:
                rel = f"images/track/{validate_project_name(odom_frame)}/{int(cur.lastrowid or 0):07d}.jpg"
                self._write_jpeg(rel, image)
                self.db.execute("UPDATE odometry_track SET image = ? WHERE id = ?", [rel, cur.lastrowid])

    def track(self, odom_frame: str, lo: float = -math.inf, hi: float = math.inf) -> list[TrackPoint]:
        """The odometry track of ``odom_frame`` with distance in [lo, hi], in order."""
        rows = self.db.execute(
            "SELECT id, x, y, theta, distance, image, gt_x, gt_y, gt_theta FROM odometry_track "
            "WHERE odom_frame = ? AND distance BETWEEN ? AND ? ORDER BY distance, id",
            [odom_frame, lo if math.isfinite(lo) else -1e300, hi if math.isfinite(hi) else 1e300],
        ).fetchall()
        return [TrackPoint(r[0], r[1], r[2], r[3], r[4], r[5], None if r[6] is None else (r[6], r[7], r[8])) for r in rows]

    def finish_pass(self, pass_id: int) -> Pass:
        """Mark a recording pass complete. A pass that did not move is refused (it stays
        recording): a controller learns nothing from it and its length of 0 m would set edge weights."""
        p = self.get_pass(pass_id)
        if p.status == "recording" and (p.frame_count < MIN_PASS_FRAMES or not p.distance > 0):
            raise StoreError(
                f"pass {p.number} of {self.trajectory(p.trajectory_id).name}: {p.frame_count} frame(s) over {p.distance:.1f} m; "
                f"a complete pass has at least {MIN_PASS_FRAMES} frames and moves — drive the route before stopping, or discard the pass"
            )
        with self._writing(f"the end of pass {pass_id}"):
            self.db.execute(
                "UPDATE passes SET status = 'complete', ended = ? WHERE id = ? AND status = 'recording'",
                [time.time(), pass_id],
            )
        return self.get_pass(pass_id)

    def interrupted_passes(self) -> list[Pass]:
        """Passes cut off by a killed recorder: marked interrupted, or still 'recording' although
        the process recording them is gone (or unknown: recorded before schema version 5)."""
        rows = self.db.execute("SELECT * FROM passes WHERE status IN ('recording', 'interrupted') ORDER BY id").fetchall()
        out = []
        for r in rows:
            d = _row(self.db, "passes", r)
            if d["status"] == "interrupted" or d.get("pid") is None or not pid_alive(int(d["pid"])):
                out.append(_pass(d))
        return out

    def mark_interrupted(self, pass_ids: Sequence[int]) -> None:
        """Mark passes left 'recording' by a dead recorder as interrupted (they can still be resumed)."""
        with self._writing("the interrupted passes"):
            for pid in pass_ids:
                self.db.execute("UPDATE passes SET status = 'interrupted' WHERE id = ? AND status = 'recording'", [pid])

    def claim_pass(self, pass_id: int) -> Pass:
        """Resume an interrupted pass in this process: it is recording again, by this process."""
        with self._writing(f"the resumption of pass {pass_id}"):
            self.db.execute(
                "UPDATE passes SET status = 'recording', pid = ? WHERE id = ? AND status IN ('recording', 'interrupted')",
                [os.getpid(), pass_id],
            )
        return self.get_pass(pass_id)

    def discard_pass(self, pass_id: int) -> Pass:
        """Mark a pass discarded and delete its frames' images and the snapshots taken on it."""
        self.get_pass(pass_id)
        files = [r[0] for r in self.db.execute("SELECT image FROM frames WHERE pass_id = ?", [pass_id])]
        with self._writing(f"the discarding of pass {pass_id}"):
            for (sid,) in self.db.execute("SELECT id FROM snapshots WHERE pass_id = ?", [pass_id]).fetchall():
                files += self._own_images(sid)
                self.db.execute("DELETE FROM snapshot_images WHERE snapshot_id = ?", [sid])
                self.db.execute("DELETE FROM snapshots WHERE id = ?", [sid])
            self.db.execute(
                "UPDATE snapshot_images SET frame_id = NULL WHERE frame_id IN (SELECT id FROM frames WHERE pass_id = ?)",
                [pass_id],
            )
            self.db.execute("DELETE FROM frames WHERE pass_id = ?", [pass_id])
            self.db.execute(
                "UPDATE passes SET status = 'discarded', ended = ?, frame_count = 0 WHERE id = ?",
                [time.time(), pass_id],
            )
        self._remove_files(files)
        return self.get_pass(pass_id)

    def frames(self, pass_id: int) -> list[Frame]:
        rows = self.db.execute("SELECT * FROM frames WHERE pass_id = ? ORDER BY seq", [pass_id]).fetchall()
        return [_frame(_row(self.db, "frames", r)) for r in rows]

    def trajectory_frames(self, trajectory: int | str) -> list[Frame]:
        """All frames of a trajectory's complete passes, in recording order."""
        t = self.trajectory(trajectory)
        rows = self.db.execute(
            "SELECT f.* FROM frames f JOIN passes p ON f.pass_id = p.id "
            "WHERE p.trajectory_id = ? AND p.status = 'complete' ORDER BY p.number, f.seq",
            [t.id],
        ).fetchall()
        return [_frame(_row(self.db, "frames", r)) for r in rows]

    def frame(self, frame_id: int) -> Frame:
        row = self.db.execute("SELECT * FROM frames WHERE id = ?", [frame_id]).fetchone()
        if row is None:
            raise StoreError(f"frame {frame_id}: not in project {self.name!r}")
        return _frame(_row(self.db, "frames", row))

    def counts(self) -> dict[str, dict[str, int]]:
        """Per trajectory: complete passes, frames and snapshots (one query each, indexed)."""
        names = {t.id: t.name for t in self.trajectories()}
        out: dict[str, dict[str, int]] = {name: {"passes": 0, "frames": 0, "snapshots": 0} for name in names.values()}
        for tid, n, frames in self.db.execute(
            "SELECT trajectory_id, COUNT(*), SUM(frame_count) FROM passes WHERE status = 'complete' GROUP BY trajectory_id"
        ):
            out[names[tid]]["passes"], out[names[tid]]["frames"] = int(n), int(frames or 0)
        for tid, n in self.db.execute("SELECT trajectory_id, COUNT(*) FROM snapshots GROUP BY trajectory_id"):
            out[names[tid]]["snapshots"] = int(n)
        return out

    # ---- images ----------------------------------------------------------------------------

    def _write_jpeg(self, rel: str, image: np.ndarray) -> None:
        _check_rgb(image, f"image for {rel}")
        ok, data = cv2.imencode(".jpg", image[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise StoreError(f"image for {rel}: JPEG encoding failed")
        path = self.root / rel
        tmp = path.with_name(temp_name(path.name))
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(tmp, "wb") as f:
                f.write(data.tobytes())
            os.replace(tmp, path)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise StoreError(
                f"{path}: could not write the image ({exc.strerror or exc}); free disk space or fix permissions "
                "and record again — what was saved before is kept"
            ) from exc

    def load_image(self, rel: str) -> np.ndarray:
        """Decode a stored JPEG as RGB uint8."""
        path = self.root / rel
        data = cv2.imread(str(path), _IMREAD_RGB if _IMREAD_RGB is not None else cv2.IMREAD_COLOR)
        if data is None:
            raise StoreError(f"{path}: image missing or unreadable; restore it from a backup or discard its pass")
        # Decoded straight to RGB where OpenCV can (4.10+): a BGR flip copy would nearly double a frame's load.
        return data if _IMREAD_RGB is not None else cv2.cvtColor(data, cv2.COLOR_BGR2RGB)

    def image_paths(self) -> set[str]:
        """Every image file the database refers to (frames, snapshots, odometry track), relative to the project."""
        sql = (
            "SELECT image FROM frames UNION SELECT image FROM snapshot_images "
            "UNION SELECT image FROM odometry_track WHERE image IS NOT NULL"
        )
        return {r[0] for r in self.db.execute(sql)}

    def _own_images(self, snapshot_id: int) -> list[str]:
        """The image files a snapshot owns: those captured for it. A picked recorded frame is
        referenced, not copied, and stays with its pass."""
        rows = self.db.execute("SELECT image FROM snapshot_images WHERE snapshot_id = ? AND frame_id IS NULL", [snapshot_id])
        return [r[0] for r in rows]

    def _remove_files(self, rels: Sequence[str]) -> None:
        for rel in rels:
            (self.root / rel).unlink(missing_ok=True)

    # ---- graph -----------------------------------------------------------------------------

    def edges(self) -> list[Edge]:
        rows = self.db.execute("SELECT * FROM edges ORDER BY id").fetchall()
        travel = self._travel()
        return [_edge(_row(self.db, "edges", r), travel) for r in rows]

    def edge(self, src: int | str, dst: int | str) -> Edge:
        s, d = self.trajectory(src), self.trajectory(dst)
        row = self.db.execute("SELECT * FROM edges WHERE src_id = ? AND dst_id = ?", [s.id, d.id]).fetchone()
        if row is None:
            raise StoreError(f"edge {s.name} -> {d.name}: not in the graph; add it first")
        return _edge(_row(self.db, "edges", row), self._travel())

    def add_edge(
        self,
        src: int | str,
        dst: int | str,
        at_m: float | None = None,
        entry_m: float | None = None,
        turn: float | None = None,
        weight: float | None = None,
    ) -> Edge:
        """Add the edge src -> dst, or return the existing one (filling in what it lacked)."""
        s, d = self.trajectory(src), self.trajectory(dst)
        if s.id == d.id:
            raise StoreError(f"edge {s.name} -> {d.name}: an edge joins two different trajectories")
        where = f"edge {s.name} -> {d.name}"
        values = (
            checks.metres(at_m, f"{where}: at_m"),
            checks.metres(entry_m, f"{where}: entry_m"),
            checks.radians(turn, f"{where}: turn"),
            checks.metres(weight, f"{where}: weight", positive=True),
        )
        with self._writing(where):
            self._upsert_edge(s.id, d.id, *values)
        return self.edge(s.id, d.id)

    def _upsert_edge(self, src: int, dst: int, at_m: float | None, entry_m: float | None, turn: float | None, weight: float | None) -> bool:
        """Insert the edge, or fill in what the existing one lacks; True if it is new. Checked values only."""
        existing = self.db.execute("SELECT id FROM edges WHERE src_id = ? AND dst_id = ?", [src, dst]).fetchone()
        if existing:
            self.db.execute(
                "UPDATE edges SET at_m = COALESCE(at_m, ?), entry_m = COALESCE(entry_m, ?), turn = COALESCE(turn, ?) WHERE id = ?",
                [at_m, entry_m, turn, existing[0]],
            )
            return False
        self.db.execute(
            "INSERT INTO edges (src_id, dst_id, weight, at_m, entry_m, turn, display, created) VALUES (?, ?, ?, ?, ?, ?, '{}', ?)",
            [src, dst, weight, at_m, entry_m, turn, time.time()],
        )
        return True

    def remove_edge(self, src: int | str, dst: int | str) -> None:
        e = self.edge(src, dst)
        with self._writing("the edge removal"):
            files = self._delete_edge(e.id)
        self._remove_files(files)

    def _delete_edge(self, edge_id: int) -> list[str]:
        """Delete an edge with its snapshots, inside the caller's transaction; returns the image
        files to delete once it commits."""
        files: list[str] = []
        for (sid,) in self.db.execute("SELECT id FROM snapshots WHERE edge_id = ?", [edge_id]).fetchall():
            files += self._own_images(sid)
            self.db.execute("DELETE FROM snapshot_images WHERE snapshot_id = ?", [sid])
            self.db.execute("DELETE FROM snapshots WHERE id = ?", [sid])
        self.db.execute("DELETE FROM edges WHERE id = ?", [edge_id])
        return files

    def _travel(self) -> dict[int, float]:
        """Per trajectory id: mean odometry length of its complete passes (metres)."""
        return {
            tid: float(m or 0.0)
            for tid, m in self.db.execute(
                "SELECT trajectory_id, AVG(distance) FROM passes WHERE status = 'complete' GROUP BY trajectory_id"
            )
        }

    def graph(self) -> Any:
        """The TNG as a networkx DiGraph: nodes are trajectory names with plain-data attributes."""
        import networkx as nx

        g = nx.DiGraph(project=self.name)
        names = {}
        for t in self.trajectories():
            names[t.id] = t.name
            g.add_node(
                t.name,
                id=t.id,
                color=t.color,
                world=t.world,
                route=t.route,
                display=list(t.display) if t.display else None,
            )
        snaps = {
            eid: n for eid, n in self.db.execute("SELECT edge_id, COUNT(*) FROM snapshots WHERE kind = 'intersection' GROUP BY edge_id")
        }
        for e in self.edges():
            g.add_edge(
                names[e.src],
                names[e.dst],
                id=e.id,
                weight=e.weight,
                at_m=e.at_m,
                entry_m=e.entry_m,
                turn=e.turn,
                snapshots=int(snaps.get(e.id, 0)),
            )
        return g

    def export_graph(self) -> dict[str, Any]:
        """The graph in networkx node-link form (``nx.node_link_graph`` reads it back)."""
        import networkx as nx

        data: dict[str, Any] = nx.node_link_data(self.graph(), edges="edges")
        data["format"] = "tng-graph"
        data["version"] = 1
        return data

    def replace_graph(self, edges: Sequence[EdgeSpec], displays: Sequence[tuple[str, tuple[float, float]]] = ()) -> list[str]:
        """Make the graph's edges ``edges`` (checked by :mod:`tng_studio.graph_file`) and set vertex
        marker positions, in one transaction: an edge not listed is removed with its snapshots, a
        new one added, an existing one keeps what it has and gains what it lacked. Image files of
        removed snapshots are deleted after the commit. Returns what changed."""
        ids = {t.name: t.id for t in self.trajectories()}
        names = {v: k for k, v in ids.items()}
        wanted = {(e.src, e.dst) for e in edges}
        changes: list[str] = []
        with self._writing("the imported graph"):
            files: list[str] = []
            for eid, src, dst in self.db.execute("SELECT id, src_id, dst_id FROM edges ORDER BY id").fetchall():
                if (names[src], names[dst]) not in wanted:
                    files += self._delete_edge(eid)
                    changes.append(f"removed {names[src]} -> {names[dst]}")
            for e in edges:
                if self._upsert_edge(ids[e.src], ids[e.dst], e.at_m, e.entry_m, e.turn, e.weight):
                    changes.append(f"added {e.src} -> {e.dst}")
            for name, (x, y) in displays:
                self.db.execute("UPDATE trajectories SET display_x = ?, display_y = ? WHERE id = ?", [x, y, ids[name]])
        self._remove_files(files)
        return changes

    # ---- snapshots -------------------------------------------------------------------------

    def add_snapshot(
        self,
        kind: SnapshotKind,
        trajectory: int | str,
        frames: Sequence[Frame] = (),
        images: Sequence[tuple[np.ndarray, tuple[float, float, float] | None]] = (),
        edge_to: int | str | None = None,
        marked_by: str = "operator",
        label: str = "",
        at_m: float | None = None,
    ) -> Snapshot:
        """A snapshot of a few images: picked from recorded ``frames`` and/or captured live as
        ``images`` (RGB array, optional true pose). An intersection snapshot belongs to the edge
        ``trajectory -> edge_to`` (created if missing); a goal snapshot to ``trajectory``."""
        t, target, at_m = self._check_snapshot(kind, trajectory, frames, images, edge_to, marked_by, label, at_m)
        written: list[str] = []
        # One transaction: the edge, the snapshot, its image rows; the JPEGs are written inside it
        # and deleted again if it rolls back, so a failed snapshot leaves nothing behind.
        try:
            with self._writing("the snapshot"):
                edge_id = None
                if target is not None:
                    self._upsert_edge(t.id, target.id, at_m, None, None, None)
                    edge_id = self._edge_id(t.id, target.id)
                sid = self._insert_snapshot(kind, t.id, edge_id, frames, images, marked_by, label, at_m, written)
        except BaseException:
            self._remove_files(written)
            raise
        return self.snapshot(sid)

    def add_mark(
        self,
        kind: SnapshotKind,
        trajectory: int | str,
        frames: Sequence[Frame],
        edge_to: int | str | None = None,
        turn: float | None = None,
        entry_m: float | None = None,
        marked_by: str = "operator",
        label: str = "",
    ) -> tuple[Snapshot, MarkChange]:
        """A mark made while recording, in one transaction: a snapshot of recorded ``frames`` and,
        for an intersection, what it says about the edge ``trajectory -> edge_to`` (created if
        missing): where it was marked on the source (``at_m``), the ``turn`` onto the target, and
        where it enters the target — ``entry_m``, or when that is not given, where the reverse edge
        was marked on the target (a crossing is one place), the reverse edge then entering the
        source here. Only what an edge does not know yet is filled in. Returns the snapshot and
        what the mark changed, for :meth:`undo_mark`."""
        t, target, at_m = self._check_snapshot(kind, trajectory, frames, (), edge_to, marked_by, label, None)
        where = f"edge {t.name} -> {target.name}" if target is not None else "goal"
        turn = checks.radians(turn, f"{where}: turn")
        entry_m = checks.metres(entry_m, f"{where}: entry_m")
        with self._writing("the mark"):
            edge_id, created, filled = None, False, []
            if target is not None:
                reverse = self.db.execute(
                    "SELECT id, at_m, entry_m FROM edges WHERE src_id = ? AND dst_id = ?", [target.id, t.id]
                ).fetchone()
                one_place = entry_m is None and reverse is not None
                if one_place:
                    entry_m = reverse[1]
                row = self.db.execute(
                    "SELECT id, at_m, entry_m, turn FROM edges WHERE src_id = ? AND dst_id = ?", [t.id, target.id]
                ).fetchone()
                created = row is None
                self._upsert_edge(t.id, target.id, at_m, entry_m, turn, None)
                edge_id = self._edge_id(t.id, target.id)
                known = dict(zip(("at_m", "entry_m", "turn"), row[1:] if row else (None, None, None), strict=True))
                filled = [
                    (edge_id, col, value)
                    for col, value in (("at_m", at_m), ("entry_m", entry_m), ("turn", turn))
                    if value is not None and known[col] is None
                ]
                if one_place and at_m is not None and reverse[2] is None:
                    self.db.execute("UPDATE edges SET entry_m = ? WHERE id = ?", [at_m, reverse[0]])
                    filled.append((int(reverse[0]), "entry_m", at_m))
            sid = self._insert_snapshot(kind, t.id, edge_id, frames, (), marked_by, label, at_m, [])
        return self.snapshot(sid), MarkChange(sid, edge_id, created, tuple(filled))

    def undo_mark(self, change: MarkChange) -> bool:
        """Take back everything a mark changed (:meth:`add_mark`), in one transaction: its snapshot;
        the edge it created, unless another snapshot was added to that edge since; and what it
        filled in on edges, where it still holds the mark's value. False if its snapshot is gone
        already (its pass was discarded, or the edge removed)."""
        files: list[str] = []
        with self._writing("the undone mark"):
            if self.db.execute("SELECT 1 FROM snapshots WHERE id = ?", [change.snapshot_id]).fetchone() is None:
                return False
            files += self._own_images(change.snapshot_id)
            self.db.execute("DELETE FROM snapshot_images WHERE snapshot_id = ?", [change.snapshot_id])
            self.db.execute("DELETE FROM snapshots WHERE id = ?", [change.snapshot_id])
            others = change.edge_id is not None and bool(
                self.db.execute("SELECT 1 FROM snapshots WHERE edge_id = ?", [change.edge_id]).fetchone()
            )
            for edge_id, column, value in change.filled:
                if edge_id == change.edge_id and change.edge_created and others:
                    continue  # the edge lives on with the later snapshot, which relies on what it knows
                assert column in ("at_m", "entry_m", "turn"), column
                self.db.execute(f"UPDATE edges SET {column} = NULL WHERE id = ? AND {column} = ?", [edge_id, value])
            if change.edge_created and change.edge_id is not None and not others:
                files += self._delete_edge(change.edge_id)
        self._remove_files(files)
        return True

    def _check_snapshot(
        self,
        kind: SnapshotKind,
        trajectory: int | str,
        frames: Sequence[Frame],
        images: Sequence[tuple[np.ndarray, tuple[float, float, float] | None]],
        edge_to: int | str | None,
        marked_by: str,
        label: str,
        at_m: float | None,
    ) -> tuple[Trajectory, Trajectory | None, float | None]:
        """Check a snapshot's input before anything is written: (source, target or None, at_m)."""
        t = self.trajectory(trajectory)
        if kind not in ("intersection", "goal"):
            raise StoreError(f"snapshot kind {kind!r}: expected 'intersection' or 'goal'")
        if not frames and not images:
            raise StoreError("snapshot: give at least one image (recorded frames or live captures)")
        if at_m is None and frames:
            at_m = float(np.median([f.odom_distance for f in frames]))
        at_m = checks.metres(at_m, "snapshot at_m")
        checks.text(label, "snapshot label")
        checks.text(marked_by, "snapshot marked_by")
        for k, (img, _) in enumerate(images):
            _check_rgb(img, f"snapshot image {k}")
        ids = sorted({f.id for f in frames})
        if ids:
            found = self.db.execute(f"SELECT COUNT(*) FROM frames WHERE id IN ({', '.join('?' * len(ids))})", ids).fetchone()[0]
            if found != len(ids):
                raise StoreError(
                    f"snapshot: {len(ids) - found} of its {len(ids)} frames are no longer in the project (their pass was discarded)"
                )
        if kind == "intersection" and edge_to is None:
            raise StoreError("intersection snapshot: name the trajectory it leads to (edge_to)")
        target = self.trajectory(edge_to) if kind == "intersection" and edge_to is not None else None
        if target is not None and target.id == t.id:
            raise StoreError(f"edge {t.name} -> {target.name}: an edge joins two different trajectories")
        return t, target, at_m

    def _edge_id(self, src: int, dst: int) -> int:
        return int(self.db.execute("SELECT id FROM edges WHERE src_id = ? AND dst_id = ?", [src, dst]).fetchone()[0])

    def _insert_snapshot(
        self,
        kind: SnapshotKind,
        trajectory_id: int,
        edge_id: int | None,
        frames: Sequence[Frame],
        images: Sequence[tuple[np.ndarray, tuple[float, float, float] | None]],
        marked_by: str,
        label: str,
        at_m: float | None,
        written: list[str],
    ) -> int:
        """Insert a checked snapshot and its image rows inside the caller's transaction (captured
        images are written as JPEGs and listed in ``written``); returns its id."""
        pass_id = frames[0].pass_id if frames else None
        cur = self.db.execute(
            "INSERT INTO snapshots (kind, edge_id, trajectory_id, pass_id, at_m, marked_by, label, created) "
            "VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            [kind, edge_id, trajectory_id, pass_id, at_m, marked_by, label, time.time()],
        )
        sid = _pk(cur.lastrowid)
        rows: list[tuple[Any, ...]] = [(sid, f.image, f.id, f.gt_x, f.gt_y, f.gt_theta) for f in frames]
        for k, (img, gt) in enumerate(images):
            rel = f"snapshots/{sid:06d}-{k}.jpg"
            self._write_jpeg(rel, img)
            written.append(rel)
            rows.append((sid, rel, None, *(gt if gt else (None, None, None))))
        self.db.conn.executemany(
            "INSERT INTO snapshot_images (snapshot_id, image, frame_id, gt_x, gt_y, gt_theta) VALUES (?, ?, ?, ?, ?, ?)", rows
        )
        return sid

    def snapshot(self, snapshot_id: int) -> Snapshot:
        row = self.db.execute("SELECT * FROM snapshots WHERE id = ?", [snapshot_id]).fetchone()
        if row is None:
            raise StoreError(f"snapshot {snapshot_id}: not in project {self.name!r}")
        d = _row(self.db, "snapshots", row)
        imgs = [
            SnapshotImage(id=r[0], image=r[1], frame_id=r[2], gt_x=r[3], gt_y=r[4], gt_theta=r[5])
            for r in self.db.execute(
                "SELECT id, image, frame_id, gt_x, gt_y, gt_theta FROM snapshot_images WHERE snapshot_id = ? ORDER BY id",
                [snapshot_id],
            )
        ]
        return Snapshot(
            id=d["id"],
            kind=d["kind"],
            edge_id=d["edge_id"],
            trajectory_id=d["trajectory_id"],
            pass_id=d["pass_id"],
            at_m=d["at_m"],
            marked_by=d["marked_by"] or "",
            label=d["label"] or "",
            created=d["created"] or 0.0,
            images=tuple(imgs),
        )

    def snapshots(
        self,
        kind: SnapshotKind | None = None,
        edge: tuple[int | str, int | str] | None = None,
        trajectory: int | str | None = None,
    ) -> list[Snapshot]:
        sql, where = "SELECT id FROM snapshots", []
        args: list[Any] = []
        if kind:
            where.append("kind = ?")
            args.append(kind)
        if edge:
            where.append("edge_id = ?")
            args.append(self.edge(*edge).id)
        if trajectory is not None:
            where.append("trajectory_id = ?")
            args.append(self.trajectory(trajectory).id)
        if where:
            sql += " WHERE " + " AND ".join(where)
        return [self.snapshot(r[0]) for r in self.db.execute(sql + " ORDER BY id", args).fetchall()]

    def delete_snapshot(self, snapshot_id: int) -> None:
        snap = self.snapshot(snapshot_id)
        own = [i.image for i in snap.images if i.frame_id is None]
        with self._writing("the snapshot removal"):
            self.db.execute("DELETE FROM snapshot_images WHERE snapshot_id = ?", [snapshot_id])
            self.db.execute("DELETE FROM snapshots WHERE id = ?", [snapshot_id])
        self._remove_files(own)

    # ---- training jobs ---------------------------------------------------------------------

    def add_job(self, kind: str, params: dict[str, Any]) -> Job:
        with self._writing(f"a {kind} job"):
            jid = (
                self.db.table("jobs")
                .insert({"kind": kind, "params": json.dumps(params), "status": "queued", "progress": 0.0, "created": time.time()})
                .last_pk
            )
        return self.job(_pk(jid))

    def job(self, job_id: int) -> Job:
        row = self.db.execute("SELECT * FROM jobs WHERE id = ?", [job_id]).fetchone()
        if row is None:
            raise StoreError(f"job {job_id}: not in project {self.name!r}")
        return _job(_row(self.db, "jobs", row))

    def jobs(self, status: str | None = None) -> list[Job]:
        sql, args = "SELECT * FROM jobs", []
        if status:
            sql, args = sql + " WHERE status = ?", [status]
        return [_job(_row(self.db, "jobs", r)) for r in self.db.execute(sql + " ORDER BY id", args).fetchall()]

    def update_job(self, job_id: int, **fields: Any) -> None:
        allowed = {"status", "progress", "epoch", "loss", "started", "ended", "log", "error", "model_id", "pid"}
        unknown = set(fields) - allowed
        if unknown:
            raise StoreError(f"job fields {sorted(unknown)}: not updatable; allowed: {sorted(allowed)}")
        sets = ", ".join(f"{k} = ?" for k in fields)
        with self._writing(f"job {job_id}", bump="status" in fields):
            self.db.execute(f"UPDATE jobs SET {sets} WHERE id = ?", [*fields.values(), job_id])

    def set_job_status_if(self, job_id: int, expected: Sequence[str], status: str, **fields: Any) -> bool:
        """Compare-and-set the job status (so a cancel and a finish cannot both win)."""
        marks = ", ".join("?" * len(expected))
        sets = ", ".join(["status = ?", *(f"{k} = ?" for k in fields)])
        with self._writing(f"job {job_id}", bump=False):
            cur = self.db.execute(
                f"UPDATE jobs SET {sets} WHERE id = ? AND status IN ({marks})", [status, *fields.values(), job_id, *expected]
            )
            if cur.rowcount:
                self._bump()
        return bool(cur.rowcount)

    def add_job_event(self, job_id: int, progress: float, epoch: int | None, loss: float | None, message: str = "") -> None:
        with self._writing(f"job {job_id} progress", bump=False):
            self.db.execute(
                "INSERT INTO job_events (job_id, t, progress, epoch, loss, message) VALUES (?, ?, ?, ?, ?, ?)",
                [job_id, time.time(), progress, epoch, loss, message],
            )
            self.db.execute("UPDATE jobs SET progress = ?, epoch = ?, loss = ? WHERE id = ?", [progress, epoch, loss, job_id])

    def job_events(self, job_id: int, after: int = 0) -> list[JobEvent]:
        rows = self.db.execute(
            "SELECT id, t, progress, epoch, loss, message FROM job_events WHERE job_id = ? AND id > ? ORDER BY id", [job_id, after]
        ).fetchall()
        return [JobEvent(*r) for r in rows]

    # ---- models ----------------------------------------------------------------------------

    def add_model(self, kind: str, path: str, trajectory: int | None, meta: dict[str, Any], job_id: int | None = None) -> ModelRecord:
        """Register a published model file (``path`` relative to the project)."""
        with self._writing(f"the {kind} model"):
            mid = (
                self.db.table("models")
                .insert(
                    {
                        "kind": kind,
                        "trajectory_id": trajectory,
                        "path": path,
                        "created": time.time(),
                        "encoder": meta.get("encoder"),
                        "input_size": json.dumps(meta.get("input_size")),
                        "classes": json.dumps(meta.get("classes")),
                        "data_hash": meta.get("data_hash"),
                        "metrics": json.dumps(meta.get("metrics", {})),
                        "meta": json.dumps(meta),
                        "status": "current",
                        "job_id": job_id,
                    }
                )
                .last_pk
            )
            # The newest model of a kind for a trajectory is current; older ones are kept, superseded.
            self.db.execute(
                "UPDATE models SET status = 'superseded' WHERE kind = ? AND id != ? AND "
                "((trajectory_id IS NULL AND ? IS NULL) OR trajectory_id = ?)",
                [kind, mid, trajectory, trajectory],
            )
        return self.model(_pk(mid))

    def model(self, model_id: int) -> ModelRecord:
        row = self.db.execute("SELECT * FROM models WHERE id = ?", [model_id]).fetchone()
        if row is None:
            raise StoreError(f"model {model_id}: not in project {self.name!r}")
        return _model(_row(self.db, "models", row))

    def models(self, kind: str | None = None, current_only: bool = True) -> list[ModelRecord]:
        sql, where = "SELECT * FROM models", []
        args: list[Any] = []
        if kind:
            where.append("kind = ?")
            args.append(kind)
        if current_only:
            where.append("status = 'current'")
        if where:
            sql += " WHERE " + " AND ".join(where)
        return [_model(_row(self.db, "models", r)) for r in self.db.execute(sql + " ORDER BY id", args).fetchall()]

    # ---- validation ------------------------------------------------------------------------

    def validate(self) -> ValidationReport:
        import networkx as nx

        g = self.graph()
        names = [t.name for t in self.trajectories()]
        reach = {n: nx.descendants(g, n) for n in names}
        unreachable = tuple((a, b) for a in names for b in names if a != b and b not in reach[a])
        no_snap = tuple((a, b) for a, b, d in g.edges(data=True) if d["snapshots"] == 0)
        counts = self.counts()
        few = tuple((n, counts[n]["passes"]) for n in names if counts[n]["passes"] < RECOMMENDED_PASSES)
        trained = {
            r[0]
            for r in self.db.execute(
                "SELECT DISTINCT trajectory_id FROM models WHERE kind IN ('regression', 'detection') AND status = 'current'"
            )
        }
        untrained = tuple(t.name for t in self.trajectories() if t.id not in trained)
        goals = {r[0] for r in self.db.execute("SELECT DISTINCT trajectory_id FROM snapshots WHERE kind = 'goal'")}
        no_goal = tuple(t.name for t in self.trajectories() if t.id not in goals)
        return ValidationReport(unreachable, no_snap, few, untrained, no_goal)

    # ---- export ----------------------------------------------------------------------------

    def manifest(self) -> dict[str, Any]:
        """A description of the project's data for other tools (see docs/project-format.md)."""
        return {
            "format": "tng-project",
            "version": SCHEMA_VERSION,
            "name": self.name,
            "world": self.world,
            "database": DB_NAME,
            "trajectories": [
                {
                    "name": t.name,
                    "color": t.color,
                    "world": t.world,
                    "route": t.route,
                    "passes": [
                        {
                            "number": p.number,
                            "driver": p.driver,
                            "frames": p.frame_count,
                            "distance_m": round(p.distance, 2),
                            "images": f"images/{p.id:06d}/",
                        }
                        for p in self.passes(t.id)
                    ],
                }
                for t in self.trajectories()
            ],
            "snapshots": [
                {
                    "kind": s.kind,
                    "trajectory": self.trajectory(s.trajectory_id).name,
                    "edge": self._edge_names(s.edge_id),
                    "marked_by": s.marked_by,
                    "images": [i.image for i in s.images],
                }
                for s in self.snapshots()
            ],
            "graph": self.export_graph(),
        }

    def _edge_names(self, edge_id: int | None) -> list[str] | None:
        if edge_id is None:
            return None
        row = self.db.execute("SELECT src_id, dst_id FROM edges WHERE id = ?", [edge_id]).fetchone()
        return [self.trajectory(row[0]).name, self.trajectory(row[1]).name]

    def integrity_check(self) -> str:
        """SQLite's full integrity check: "ok", or the first problems it found, one a line."""
        return "\n".join(str(r[0]) for r in self.db.execute("PRAGMA integrity_check(20)").fetchall())


# ---- row conversion ------------------------------------------------------------------------


def _check_rgb(image: Any, what: str) -> None:
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8 or 0 in image.shape:
        got = f"{image.dtype} {image.shape}" if isinstance(image, np.ndarray) else type(image).__name__
        raise StoreError(f"{what}: expected an RGB uint8 array (H, W, 3), got {got}")


def temp_name(name: str) -> str:
    """The temporary name a file is written under before it is renamed into place. It carries the
    writer's pid, so a temporary file of a killed writer can be told from one being written."""
    return f".{name}.{os.getpid()}.tmp"


def pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` runs on this machine (a process of another user counts)."""
    if pid <= 0:  # 0 and negative numbers address process groups, not a process
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except (OverflowError, ValueError):
        return False
    return True


# A temporary file is written and renamed within seconds; one without its writer's pid in its
# name (written before names carried it) counts as stale once it is this old.
STALE_TEMP_AGE_S = 3600.0
_PID_IN_TEMP = (re.compile(r"\..*\.(\d+)\.tmp"), re.compile(r"\..*-(\d+)\.pt\.tmp"))  # .NAME.PID.tmp, or a model name's pid


def stale_temp_files(root: Path, folders: tuple[str, ...] | None = None) -> list[Path]:
    """Temporary files (``.NAME.tmp`` and ``.NAME.PID.tmp``) under ``root`` (or only its ``folders``)
    whose writer is gone: its pid names no running process, or, with no pid, it is older than
    :data:`STALE_TEMP_AGE_S`."""
    now = time.time()
    out = []
    for path in _temp_files(root, folders):
        pid = next((int(m.group(1)) for rx in _PID_IN_TEMP if (m := rx.fullmatch(path.name))), None)
        try:
            old = now - path.stat().st_mtime > STALE_TEMP_AGE_S
        except OSError:
            continue
        if (pid is not None and not pid_alive(pid)) or (pid is None and old):
            out.append(path)
    return sorted(out)


def remove_stale_temps(root: Path, folders: tuple[str, ...] = ("models",)) -> list[Path]:
    """Delete the stale temporary files in ``folders`` of ``root`` (see :func:`stale_temp_files`)."""
    stale = stale_temp_files(root, folders)
    for path in stale:
        path.unlink(missing_ok=True)
    return stale


def _temp_files(root: Path, folders: tuple[str, ...] | None) -> Iterator[Path]:
    for top in [root / f for f in folders] if folders else [root]:
        if top.is_dir():
            yield from (p for p in top.rglob(".*.tmp") if p.is_file())


def _nonempty(path: Path) -> bool:
    try:
        return path.stat().st_size > 0
    except OSError:
        return False


_COLUMNS: dict[str, list[str]] = {}
FRAME_COLUMNS = (
    "pass_id", "seq", "t", "image", "v", "w", "odom_x", "odom_y", "odom_theta", "odom_distance", "driver", "gt_x", "gt_y", "gt_theta",
)  # fmt: skip
_INSERT_FRAME = f"INSERT INTO frames ({', '.join(FRAME_COLUMNS)}) VALUES ({', '.join(':' + c for c in FRAME_COLUMNS)})"


def _pk(value: Any) -> int:
    if value is None:
        raise StoreError("the database did not return the new row's id")
    return int(value)


def _row(db: sqlite_utils.Database, table: str, row: Sequence[Any]) -> dict[str, Any]:
    if table not in _COLUMNS:
        _COLUMNS[table] = [c.name for c in db.table(table).columns]
    return dict(zip(_COLUMNS[table], row, strict=True))


def _job(d: dict[str, Any]) -> Job:
    return Job(
        d["id"],
        d["kind"],
        json.loads(d["params"] or "{}"),
        d["status"],
        d["progress"] or 0.0,
        d["epoch"],
        d["loss"],
        d["created"] or 0.0,
        d["started"],
        d["ended"],
        d["log"],
        d["error"],
        d["model_id"],
        d.get("pid"),
    )


def _model(d: dict[str, Any]) -> ModelRecord:
    return ModelRecord(
        d["id"],
        d["kind"],
        d["trajectory_id"],
        d["path"],
        d["created"] or 0.0,
        d["encoder"],
        json.loads(d["meta"] or "{}"),
        json.loads(d["metrics"] or "{}"),
        d["status"] or "current",
    )


def _trajectory(d: dict[str, Any]) -> Trajectory:
    display = (d["display_x"], d["display_y"]) if d["display_x"] is not None else None
    return Trajectory(d["id"], d["name"], d["color"], d["world"], d["route"], d["notes"] or "", display, d["created"] or 0.0)


def _pass(d: dict[str, Any]) -> Pass:
    return Pass(
        d["id"],
        d["trajectory_id"],
        d["number"],
        d["status"],
        d["driver"],
        d["seed"],
        d["variation"] or "none",
        d["started"] or 0.0,
        d["ended"],
        d["frame_count"] or 0,
        d["distance"] or 0.0,
        d.get("odom_frame"),
        (d["odom0_x"], d["odom0_y"], d["odom0_theta"], d["odom0_distance"]) if d.get("odom_frame") else None,
    )


def _frame(d: dict[str, Any]) -> Frame:
    return Frame(**d)


def _edge(d: dict[str, Any], travel: dict[int, float]) -> Edge:
    """An edge's weight is the one set on it, else the expected odometry travel on its source
    before leaving it: half the mean length of the source's complete passes (a closed route can be
    entered anywhere); at least 1 m."""
    weight = d["weight"] if d["weight"] and d["weight"] > 0 else max(travel.get(d["src_id"], 0.0) / 2, 1.0)
    return Edge(d["id"], d["src_id"], d["dst_id"], weight, d["at_m"], d["entry_m"], d["turn"], json.loads(d["display"] or "{}"))
