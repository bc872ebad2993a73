"""Every job kind of TNG Studio, handed to the job runner from the top.

A job kind (training, recording, proposing a graph) reports through the runner's
:class:`~tng_studio.jobs.JobContext`, so it sits above the runner; the runner cannot import the kinds
without an import cycle. This module, above both, names them all; the studio and the CLI run jobs
through :class:`StudioJobRunner`. A new job kind is added to :func:`job_kinds`.
"""

from __future__ import annotations

from pathlib import Path

from tng_studio.jobs import JobFunction, JobRunner


def job_kinds() -> dict[str, JobFunction]:
    """Each job kind's name and function (imported when first asked for: torch is slow to import)."""
    from tng_studio.learning import train
    from tng_studio.navigation.propose import job_propose
    from tng_studio.teach import job_record

    return {**train.JOBS, "record": job_record, "propose": job_propose}


class StudioJobRunner(JobRunner):
    """A :class:`~tng_studio.jobs.JobRunner` that runs every job kind of TNG Studio."""

    def __init__(self, project_root: Path | str, max_parallel: int = 1) -> None:
        super().__init__(project_root, job_kinds(), max_parallel)
