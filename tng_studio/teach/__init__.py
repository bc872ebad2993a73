"""Teaching: the one loop that drives the simulator while a trajectory is taught and writes what the
robot sees into the project (the CLI's recorder and the studio's simulator thread).

One module a job: :mod:`~tng_studio.teach.service` (:class:`TeachingService`: passes, frames, marks,
undo and redo), :mod:`~tng_studio.teach.progress` (is a simulated pass getting anywhere, and backing
out when it is not), :mod:`~tng_studio.teach.meetings` (where a world's routes meet) and
:mod:`~tng_studio.teach.scripted` (passes driven by the scripted expert: ``tng-studio record`` and
the ``record`` job). Import from ``tng_studio.teach``.
"""

from __future__ import annotations

from tng_studio.teach.meetings import TURNING, Meeting, meetings_between, meetings_from_hits, route_meetings
from tng_studio.teach.progress import (
    SLIP_FRACTION,
    STALL_FRACTION,
    STUCK_ATTEMPTS,
    STUCK_MIN_COMMANDED_M,
    STUCK_WINDOW_S,
    ProgressWatch,
    back_out,
    stuck_message,
)
from tng_studio.teach.scripted import AUTO_MARKED, LEAD_IN_M, PassSummary, drive_expert_lap, job_record, record_expert_pass, record_routes
from tng_studio.teach.service import (
    KEEP_MOVE_M,
    KEEP_TURN,
    SNAPSHOT_FRAMES,
    SNAPSHOT_SPACING,
    TRACK_IMAGE_M,
    TRACK_M,
    TRACK_TURN,
    RedoneMark,
    TeachError,
    TeachingService,
    UndoneMark,
)

__all__ = [
    "AUTO_MARKED",
    "KEEP_MOVE_M",
    "KEEP_TURN",
    "LEAD_IN_M",
    "SLIP_FRACTION",
    "SNAPSHOT_FRAMES",
    "SNAPSHOT_SPACING",
    "STALL_FRACTION",
    "STUCK_ATTEMPTS",
    "STUCK_MIN_COMMANDED_M",
    "STUCK_WINDOW_S",
    "TRACK_IMAGE_M",
    "TRACK_M",
    "TRACK_TURN",
    "TURNING",
    "Meeting",
    "PassSummary",
    "ProgressWatch",
    "RedoneMark",
    "TeachError",
    "TeachingService",
    "UndoneMark",
    "back_out",
    "drive_expert_lap",
    "job_record",
    "meetings_between",
    "meetings_from_hits",
    "record_expert_pass",
    "record_routes",
    "route_meetings",
    "stuck_message",
]
