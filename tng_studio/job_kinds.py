"""Every job kind of TNG Studio, handed to the job runner from the top.

A job kind (training, recording, proposing a graph) reports through the runner's
:class:`~tng_studio.jobs.JobContext`, so it sits above the runner; the runner cannot import the kinds
without an import cycle. This module, above both, names them all; the studio and the CLI run jobs
through :func:`studio_runner` (a :class:`StudioJobRunner`, or on a Ray cluster a
:class:`~tng_studio.jobs_ray.RayJobRunner`). A new job kind is added to :func:`job_kinds`.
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


def remote_kinds() -> frozenset[str]:
    """The kinds a cluster runs: training and DAgger, which read the project and hand back what they
    made. Recording and proposing write the project as they go, so they run where it is written."""
    from tng_studio.learning import train

    return frozenset(train.JOBS)


class StudioJobRunner(JobRunner):
    """A :class:`~tng_studio.jobs.JobRunner` that runs every job kind of TNG Studio."""

    def __init__(self, project_root: Path | str, max_parallel: int = 1) -> None:
        super().__init__(project_root, job_kinds(), max_parallel)


def studio_runner(project_root: Path | str, ray: str | None = None, max_parallel: int = 1) -> JobRunner:
    """The runner of every job kind: local processes, or with ``ray`` (``auto`` or a head's address:
    :mod:`tng_studio.ray_cluster`) the training and DAgger jobs on that Ray cluster. Ray is imported
    only then."""
    if ray is None:
        return StudioJobRunner(project_root, max_parallel)
    from tng_studio.jobs_ray import RayJobRunner
    from tng_studio.ray_cluster import connect

    connect(ray)
    return RayJobRunner(project_root, job_kinds(), remote_kinds(), max_parallel)
