"""The project database's schema: its forward migrations, one per ``PRAGMA user_version``.

A migration only adds (tables, columns, indexes), so a project written by an older TNG Studio
opens in a newer one with its data kept; ``Database._migrate`` (``store/database.py``, run by
``ProjectStore.create`` and ``open``) runs the missing ones.

To change the schema: write ``_migrate_to_N`` below, register it in ``MIGRATIONS``
(``SCHEMA_VERSION`` follows), add the column to its record in ``store/records.py`` and to the
repository that reads it, and update ``docs/project-format.md`` (its tables and version notes).
"""

from __future__ import annotations

from collections.abc import Callable

import sqlite_utils


def _migrate_to_1(db: sqlite_utils.Database) -> None:
    db.table("meta").create({"key": str, "value": str}, pk="key")
    db.table("trajectories").create(
        {
            "id": int,
            "name": str,
            "color": str,
            "world": str,
            "route": str,
            "notes": str,
            "display_x": float,
            "display_y": float,
            "created": float,
        },
        pk="id",
        not_null=["name", "color", "world"],
    )
    db.table("trajectories").create_index(["name"], unique=True)
    db.table("passes").create(
        {
            "id": int,
            "trajectory_id": int,
            "number": int,
            "status": str,
            "driver": str,
            "seed": int,
            "variation": str,
            "started": float,
            "ended": float,
            "frame_count": int,
            "distance": float,
        },
        pk="id",
        foreign_keys=[("trajectory_id", "trajectories", "id")],
        not_null=["trajectory_id", "number", "status", "driver"],
    )
    db.table("passes").create_index(["trajectory_id", "number"], unique=True)
    db.table("frames").create(
        {
            "id": int,
            "pass_id": int,
            "seq": int,
            "t": float,
            "image": str,
            "v": float,
            "w": float,
            "odom_x": float,
            "odom_y": float,
            "odom_theta": float,
            "odom_distance": float,
            "driver": str,
            "gt_x": float,
            "gt_y": float,
            "gt_theta": float,
        },
        pk="id",
        foreign_keys=[("pass_id", "passes", "id")],
        not_null=["pass_id", "seq", "image"],
    )
    db.table("frames").create_index(["pass_id", "seq"], unique=True)
    db.table("edges").create(
        {
            "id": int,
            "src_id": int,
            "dst_id": int,
            "weight": float,
            "at_m": float,
            "entry_m": float,
            "turn": float,
            "display": str,
            "created": float,
        },
        pk="id",
        foreign_keys=[("src_id", "trajectories", "id"), ("dst_id", "trajectories", "id")],
        not_null=["src_id", "dst_id"],
    )
    db.table("edges").create_index(["src_id", "dst_id"], unique=True)
    db.table("snapshots").create(
        {
            "id": int,
            "kind": str,
            "edge_id": int,
            "trajectory_id": int,
            "pass_id": int,
            "at_m": float,
            "marked_by": str,
            "label": str,
            "created": float,
        },
        pk="id",
        foreign_keys=[("edge_id", "edges", "id"), ("trajectory_id", "trajectories", "id"), ("pass_id", "passes", "id")],
        not_null=["kind", "trajectory_id"],
    )
    db.table("snapshot_images").create(
        {"id": int, "snapshot_id": int, "image": str, "frame_id": int, "gt_x": float, "gt_y": float, "gt_theta": float},
        pk="id",
        foreign_keys=[("snapshot_id", "snapshots", "id"), ("frame_id", "frames", "id")],
        not_null=["snapshot_id", "image"],
    )
    db.table("snapshot_images").create_index(["snapshot_id"])
    # Filled by later parts of the studio (training, navigation); created now so that the schema
    # is complete from version 1.
    db.table("models").create(
        {
            "id": int,
            "kind": str,
            "trajectory_id": int,
            "path": str,
            "created": float,
            "encoder": str,
            "input_size": str,
            "classes": str,
            "data_hash": str,
            "metrics": str,
            "meta": str,
        },
        pk="id",
        foreign_keys=[("trajectory_id", "trajectories", "id")],
        not_null=["kind", "path"],
    )
    db.table("jobs").create(
        {
            "id": int,
            "kind": str,
            "params": str,
            "status": str,
            "progress": float,
            "epoch": int,
            "loss": float,
            "created": float,
            "started": float,
            "ended": float,
            "log": str,
            "error": str,
            "model_id": int,
        },
        pk="id",
        not_null=["kind", "status"],
    )
    db.table("runs").create(
        {"id": int, "kind": str, "created": float, "path": str, "settings": str, "summary": str},
        pk="id",
        not_null=["kind"],
    )


def _migrate_to_2(db: sqlite_utils.Database) -> None:
    """Version 2: progress events of training jobs (for live loss plots) and model status."""
    db.table("job_events").create(
        {"id": int, "job_id": int, "t": float, "progress": float, "epoch": int, "loss": float, "message": str},
        pk="id",
        foreign_keys=[("job_id", "jobs", "id")],
        not_null=["job_id", "t"],
    )
    db.table("job_events").create_index(["job_id", "id"])
    db.table("models").add_column("status", str)
    db.table("models").add_column("job_id", int)


def _migrate_to_3(db: sqlite_utils.Database) -> None:
    """Version 3: the process id that runs a job (to tell a running job from one whose runner died)."""
    db.table("jobs").add_column("pid", int)


def _migrate_to_4(db: sqlite_utils.Database) -> None:
    """Version 4: where each pass started in the robot's continuing odometry, and that odometry's
    track between passes (so passes driven one after another share one frame of reference)."""
    for col in ("odom_frame",):
        db.table("passes").add_column(col, str)
    for col in ("odom0_x", "odom0_y", "odom0_theta", "odom0_distance"):
        db.table("passes").add_column(col, float)
    db.table("odometry_track").create(
        {
            "id": int,
            "odom_frame": str,
            "x": float,
            "y": float,
            "theta": float,
            "distance": float,
            "image": str,
            "gt_x": float,
            "gt_y": float,
            "gt_theta": float,
        },
        pk="id",
        not_null=["odom_frame", "x", "y", "theta", "distance"],
    )
    db.table("odometry_track").create_index(["odom_frame", "distance"])


def _migrate_to_5(db: sqlite_utils.Database) -> None:
    """Version 5: the process id recording each pass, so a pass left 'recording' by a killed
    recorder can be told from one being recorded now."""
    db.table("passes").add_column("pid", int)


MIGRATIONS: dict[int, Callable[[sqlite_utils.Database], None]] = {
    1: _migrate_to_1,
    2: _migrate_to_2,
    3: _migrate_to_3,
    4: _migrate_to_4,
    5: _migrate_to_5,
}
SCHEMA_VERSION = max(MIGRATIONS)
