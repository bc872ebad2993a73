"""Which Ray cluster, if any, runs the heavy work: the ``--ray auto|ADDRESS`` option and
``$TNG_RAY_ADDRESS``, and connecting to it.

Ray is an optional extra (``pip install -e '.[ray]'``). This module imports it only inside
:func:`connect`: without ``--ray`` or the variable nothing of Ray is loaded, and everything runs as
processes of this machine. ``auto`` is Ray's own default: the cluster this machine was joined to
with ``ray start`` (or ``$RAY_ADDRESS``), else a Ray instance of this program's own on this
machine's cores (also when the cluster ``ray start`` recorded has stopped since). An address
(``HOST:PORT`` of a head started with ``ray start --head``) joins that cluster. See docs/ray.md.
"""

from __future__ import annotations

import argparse
import os
from dataclasses import dataclass
from typing import Any

from tng_studio.errors import UsageError

RAY_ENV = "TNG_RAY_ADDRESS"
RAY_VERSION = "2.60.0"  # the pin of the `ray` extra in pyproject.toml
RAY_HELP = (
    "run training jobs, DAgger and experiment episodes as tasks on a Ray cluster: auto (the cluster this machine joined "
    f"with `ray start`, else a Ray instance of its own here) or HOST:PORT of a head (`ray start --head`); default ${RAY_ENV}, "
    "else none (local processes). Needs the ray extra: pip install -e '.[ray]'"
)


@dataclass(frozen=True)
class Cluster:
    """The Ray cluster this program is connected to: its address (for another program to join),
    its CPUs and nodes."""

    address: str
    cpus: int
    nodes: int

    def describe(self) -> str:
        return f"Ray cluster at {self.address}: {self.nodes} node{'s' * (self.nodes != 1)}, {self.cpus} CPUs"


def add_ray_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ray", metavar="auto|ADDRESS", default=None, help=RAY_HELP)


def ray_address(option: str | None) -> str | None:
    """The cluster asked for: the ``--ray`` option, else ``$TNG_RAY_ADDRESS``, else None (no Ray)."""
    value = option if option is not None else os.environ.get(RAY_ENV, "")
    value = value.strip()
    if option is not None and not value:
        raise UsageError(f"--ray {option!r}: give auto or HOST:PORT of a Ray head, e.g. --ray auto or --ray 10.0.0.5:6379")
    return value or None


def connect(address: str) -> Cluster:
    """Join the Ray cluster at ``address`` ("auto": see the module) unless this program already has.
    Workers' output is not forwarded here: jobs report through their logs, episodes through their results."""
    if address != "auto":
        # Ray checks a token on the clusters it starts (~/.ray/auth_token, or $RAY_AUTH_TOKEN); a
        # program joining by address presents it only in token mode (read when Ray is imported),
        # which a cluster without tokens accepts too.
        os.environ.setdefault("RAY_AUTH_MODE", "token")
    ray = import_ray()
    if not ray.is_initialized():
        options: dict[str, Any] = {"log_to_driver": False, "include_dashboard": False}
        try:
            if address == "auto":
                try:
                    ray.init(**options)
                except ConnectionError:  # the cluster `ray start` recorded here has stopped since
                    ray.init(address="local", **options)
            else:
                ray.init(address=address, **options)
        except ConnectionError as exc:
            raise UsageError(
                f"--ray {address}: cannot join a Ray cluster there ({exc}); start its head with `ray start --head` and give "
                "the address it prints (on another machine, with the head's ~/.ray/auth_token copied there), or --ray auto"
            ) from exc
    return cluster()


def cluster() -> Cluster:
    """The cluster this program is connected to (after :func:`connect`, or a test's ``ray.init``)."""
    ray = import_ray()
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    return Cluster(
        address=str(ray.get_runtime_context().gcs_address),
        cpus=int(ray.cluster_resources().get("CPU", 0)),
        nodes=len(nodes),
    )


def worker_env() -> dict[str, Any]:
    """The runtime environment of this program's Ray job tasks: the threads of a process here.

    Ray starts a worker with ``OMP_NUM_THREADS=1`` (it reserved one CPU for it), so torch computes
    with one thread there, and a sum over threads comes out in another order than in a process here:
    a training job on Ray would not give the same numbers as here. A task gets this program's
    ``OMP_NUM_THREADS``, or as many threads as it may use CPUs. (Episodes compute on one thread
    wherever they run: navigation/episodes_ray.py.)"""
    threads = os.environ.get("OMP_NUM_THREADS") or str(len(os.sched_getaffinity(0)))
    return {"env_vars": {"OMP_NUM_THREADS": threads}}


def import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise UsageError(
            f"--ray: Ray is not installed in this Python environment; install the extra with pip install -e '.[ray]' (ray=={RAY_VERSION})"
        ) from None
    return ray
