"""The values the store hands out: frozen dataclasses (never rows), the names and limits they
follow, and the conversion of a database row into one."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import sqlite_utils

from tng_studio import checks
from tng_studio.errors import StoreError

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


# ---- row conversion ------------------------------------------------------------------------

_COLUMNS: dict[str, list[str]] = {}
FRAME_COLUMNS = (
    "pass_id", "seq", "t", "image", "v", "w", "odom_x", "odom_y", "odom_theta", "odom_distance", "driver", "gt_x", "gt_y", "gt_theta",
)  # fmt: skip


def new_id(value: Any) -> int:
    """The id SQLite gave an inserted row (a StoreError if it gave none)."""
    if value is None:
        raise StoreError("the database did not return the new row's id")
    return int(value)


def as_dict(db: sqlite_utils.Database, table: str, row: Sequence[Any]) -> dict[str, Any]:
    """A ``SELECT *`` row of ``table`` as a dict by column name (the columns are read once per table)."""
    if table not in _COLUMNS:
        _COLUMNS[table] = [c.name for c in db.table(table).columns]
    return dict(zip(_COLUMNS[table], row, strict=True))


def to_job(d: dict[str, Any]) -> Job:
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


def to_model(d: dict[str, Any]) -> ModelRecord:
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


def to_trajectory(d: dict[str, Any]) -> Trajectory:
    display = (d["display_x"], d["display_y"]) if d["display_x"] is not None else None
    return Trajectory(d["id"], d["name"], d["color"], d["world"], d["route"], d["notes"] or "", display, d["created"] or 0.0)


def to_pass(d: dict[str, Any]) -> Pass:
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


def to_frame(d: dict[str, Any]) -> Frame:
    return Frame(**d)


def to_edge(d: dict[str, Any], travel: dict[int, float]) -> Edge:
    """An edge's weight is the one set on it, else the expected odometry travel on its source
    before leaving it: half the mean length of the source's complete passes (a closed route can be
    entered anywhere); at least 1 m."""
    weight = d["weight"] if d["weight"] and d["weight"] > 0 else max(travel.get(d["src_id"], 0.0) / 2, 1.0)
    return Edge(d["id"], d["src_id"], d["dst_id"], weight, d["at_m"], d["entry_m"], d["turn"], json.loads(d["display"] or "{}"))
