"""The project store: the one package that owns a project's SQLite database.

A project is a folder ``projects/<name>/`` holding ``project.db`` (SQLite through sqlite-utils,
WAL mode, a schema version in ``PRAGMA user_version`` with forward migrations), camera images as
JPEG files under ``images/``, model files under ``models/`` and run reports under ``runs/``. Paths
in the database are relative to the project folder, so a copied project opens where it lands.

The store hands out frozen dataclasses, never rows. Images are written to a temporary name and
renamed into place before their row is inserted, so a row never points at a missing or partial
image, even if the process is killed mid-write.

One module a job: :mod:`~tng_studio.store.records` (the dataclasses handed out),
:mod:`~tng_studio.store.schema` (tables and migrations), :mod:`~tng_studio.store.database` (opening,
transactions), :mod:`~tng_studio.store.files` (images and temporary files), and the repositories
:mod:`~tng_studio.store.recordings`, :mod:`~tng_studio.store.graph`, :mod:`~tng_studio.store.snapshots`,
:mod:`~tng_studio.store.jobs`, :mod:`~tng_studio.store.models` and :mod:`~tng_studio.store.handover`
(recordings handed over from a copy of the project), which
:class:`~tng_studio.store.project.ProjectStore` joins into one object. Import from
``tng_studio.store``.
"""

from __future__ import annotations

from tng_studio.store.database import validate_project_name
from tng_studio.store.files import STALE_TEMP_AGE_S, pid_alive, remove_stale_temps, stale_temp_files, temp_name
from tng_studio.store.handover import Recording, import_recording
from tng_studio.store.project import ProjectStore
from tng_studio.store.records import (
    DB_NAME,
    FRAME_COLUMNS,
    JPEG_QUALITY,
    MIN_PASS_FRAMES,
    NAME_RE,
    PALETTE,
    RECOMMENDED_PASSES,
    TRAJECTORY_NAME_RE,
    Driver,
    Edge,
    EdgeSpec,
    Frame,
    Job,
    JobEvent,
    MarkChange,
    ModelRecord,
    Pass,
    PassStatus,
    Snapshot,
    SnapshotImage,
    SnapshotKind,
    TrackPoint,
    Trajectory,
    ValidationReport,
)
from tng_studio.store.schema import SCHEMA_VERSION

__all__ = [
    "DB_NAME",
    "FRAME_COLUMNS",
    "JPEG_QUALITY",
    "MIN_PASS_FRAMES",
    "NAME_RE",
    "PALETTE",
    "RECOMMENDED_PASSES",
    "SCHEMA_VERSION",
    "STALE_TEMP_AGE_S",
    "TRAJECTORY_NAME_RE",
    "Driver",
    "Edge",
    "EdgeSpec",
    "Frame",
    "Job",
    "JobEvent",
    "MarkChange",
    "ModelRecord",
    "Pass",
    "PassStatus",
    "ProjectStore",
    "Recording",
    "Snapshot",
    "SnapshotImage",
    "SnapshotKind",
    "TrackPoint",
    "Trajectory",
    "ValidationReport",
    "import_recording",
    "pid_alive",
    "remove_stale_temps",
    "stale_temp_files",
    "temp_name",
    "validate_project_name",
]
