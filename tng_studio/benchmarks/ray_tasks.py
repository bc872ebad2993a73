"""``tng-studio bench ray``: the same work serially and on Ray, on this machine, in one run.

* ``experiment navigation`` on a trained project: the episodes one after another here, then in
  parallel on a Ray instance of ``--workers`` CPUs, then (``--two-nodes``) on a cluster of a head
  and a second node started on this machine (``ray start --head``, ``ray start --address``, one CPU
  each), then one after another again (the load of a shared machine moves: the two serial runs
  bracket the others). Each run writes its ``results.json`` as the command does; their episode
  entries must be the same byte for byte once the wall-clock fields (:data:`TIMINGS`) are left out.
* DAgger (``--dagger T1,T2,T3,T4``): one DAgger job per trajectory on a copy of the project, one
  after another as local processes (what ``train --dagger`` does), then on another copy all at
  once as Ray tasks. The passes recorded and the models' held-out metrics are compared.

Figures: wall seconds, the ratio serial / Ray, and the machine's load (``os.getloadavg``) before
and after each run; ``--json`` prints them as one JSON object. The 2-core target is a ratio of 1.7.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from tng_studio.errors import UsageError

# Wall-clock measurements of the machine, not of the episode: they differ between any two runs.
TIMINGS = ("wall_s", "goal_s", "real_time_factor", "loop_real_time_factor")
HEAD_PORT = 6391  # the bench's own head (Ray's default, 6379, may be a cluster of the user's)


def episode_entries(results: dict[str, Any]) -> str:
    """A run's episode entries without their wall-clock fields, as ``results.json`` writes them."""
    return json.dumps([{k: v for k, v in e.items() if k not in TIMINGS} for e in results["episodes"]], indent=1)


def _episodes_s(results: dict[str, Any]) -> float:
    """The episodes' own wall seconds, summed (the rest of a run is the head's: drawing the episodes,
    loading the models to check them, writing the report)."""
    return round(sum(e["wall_s"] for e in results["episodes"]), 1)


def _load() -> float:
    return round(os.getloadavg()[0], 2)


def _timed(fn: Any) -> tuple[Any, dict[str, Any]]:
    before, started = _load(), time.perf_counter()
    out = fn()
    return out, {"seconds": round(time.perf_counter() - started, 1), "load_1min": [before, _load()]}


# ---- experiment navigation ---------------------------------------------------------------------


def _navigation(project: Path, pairs: list[tuple[str, str]] | None, seed: int, episodes: Any) -> dict[str, Any]:
    from tng_studio.navigation.experiments import NavigationExperiment, navigation_pairs, run_navigation
    from tng_studio.store import ProjectStore

    with ProjectStore.open(project) as store:
        chosen = tuple(pairs or navigation_pairs(store, quick=False))
        folder, _ = run_navigation(store, NavigationExperiment(seed=seed, pairs=chosen), lambda line: None, episodes=episodes)
    data: dict[str, Any] = json.loads((folder / "results.json").read_text())
    return data


@contextlib.contextmanager
def _two_nodes(ray_bin: Path) -> Iterator[str]:
    """A head and a second node on this machine, one CPU each; stopped (by their process ids) after.
    Ray's own processes end with the ``ray start --block`` that started them."""
    env = {**os.environ, "RAY_AUTH_MODE": "token"}  # a node joining by address presents the cluster's token
    address = f"127.0.0.1:{HEAD_PORT}"
    common = ["--num-cpus=1", "--disable-usage-stats", "--block"]
    procs = [subprocess.Popen([str(ray_bin), "start", "--head", f"--port={HEAD_PORT}", "--include-dashboard=false", *common], env=env)]
    try:
        time.sleep(5)
        procs.append(subprocess.Popen([str(ray_bin), "start", f"--address={address}", *common], env=env))
        yield address
    finally:
        for proc in reversed(procs):
            proc.terminate()
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
        # `ray start` recorded the head for `ray.init()` to find; it is gone (`ray stop` would forget it too).
        recorded = Path(tempfile.gettempdir()) / "ray" / "ray_current_cluster"
        with contextlib.suppress(OSError):
            if recorded.read_text().strip().endswith(f":{HEAD_PORT}"):
                recorded.unlink()


def _on_ray(run: Any, address: str | None, workers: int) -> tuple[Any, dict[str, Any], dict[str, Any]]:
    """``run()`` with this program joined to ``address`` (None: a Ray instance of its own of
    ``workers`` CPUs), waiting first for the cluster to show all its CPUs."""
    import ray

    from tng_studio.ray_cluster import cluster

    joining = time.perf_counter()
    if address is None:
        ray.init(address="local", num_cpus=workers, include_dashboard=False, log_to_driver=False)
    else:
        ray.init(address=address, log_to_driver=False)
    try:
        deadline = time.monotonic() + 60
        while cluster().cpus < workers and time.monotonic() < deadline:
            time.sleep(0.5)
        info = cluster()
        startup = round(time.perf_counter() - joining, 1)
        out, timing = _timed(run)
        return out, timing, {"nodes": info.nodes, "cpus": info.cpus, "startup_s": startup}
    finally:
        ray.shutdown()


# ---- DAgger ------------------------------------------------------------------------------------


def _project_copy(project: Path, into: Path) -> Path:
    """A copy of the project to change: its images, models and caches hard-linked (jobs add such
    files and replace caches by renaming, never write into one), its database copied, no runs (job
    logs are appended to)."""
    from tng_studio.store import ProjectStore

    dest = into / project.name
    shutil.copytree(project, dest, copy_function=os.link, ignore=shutil.ignore_patterns("project.db*", "ray", "runs"))
    with ProjectStore.open(project) as store:
        store.copy_database(dest / "project.db")
    return dest


def _dagger(root: Path, trajectories: list[str], params: dict[str, Any], ray_address: str | None) -> dict[str, Any]:
    from tng_studio.job_kinds import studio_runner
    from tng_studio.store import ProjectStore

    runner = studio_runner(root, ray_address)
    try:
        if ray_address is None:  # as `train --dagger` runs them here: one after another
            jobs = [runner.wait(runner.submit("dagger", {**params, "trajectory": t})) for t in trajectories]
        else:
            ids = [runner.submit("dagger", {**params, "trajectory": t}) for t in trajectories]
            jobs = [runner.wait(j) for j in ids]
    finally:
        runner.close()
    failed = [f"{j.params['trajectory']}: {j.status} {j.error}" for j in jobs if j.status != "done"]
    if failed:
        raise UsageError("bench ray: DAgger jobs did not finish: " + "; ".join(failed))
    with ProjectStore.open(root) as store:
        out = {}
        for job, name in zip(jobs, trajectories, strict=True):
            passes = [p for p in store.passes(name, include_discarded=True) if p.driver == "dagger"]
            held = store.model(job.model_id).metrics.get("held_out", {}) if job.model_id else {}
            out[name] = {"dagger_passes": [(p.status, p.frame_count, round(p.distance, 3)) for p in passes], "held_out": held}
    return out


# ---- the command -------------------------------------------------------------------------------


def main(args: argparse.Namespace) -> int:
    from tng_studio.projects import project_path
    from tng_studio.ray_cluster import import_ray

    # A program joining a cluster by address presents its token (as ray_cluster.connect), in the mode
    # Ray reads when it is imported.
    os.environ.setdefault("RAY_AUTH_MODE", "token")
    import_ray()
    project = project_path(args.project)
    pairs = None
    if args.pairs:
        from tng_studio.navigation.commands import parse_pairs

        pairs = parse_pairs(args.pairs)
    ray_bin = Path(sys.executable).parent / "ray"
    figures: dict[str, Any] = {"cores": os.cpu_count(), "project": args.project, "workers": args.workers}

    from tng_studio.navigation.episodes_ray import RayEpisodes

    serial, timing = _timed(lambda: _navigation(project, pairs, args.seed, None))
    nav: dict[str, Any] = {"episodes": len(serial["episodes"]), "serial": {**timing, "episodes_s": _episodes_s(serial)}}
    runner = RayEpisodes()

    def parallel() -> dict[str, Any]:
        return _navigation(project, pairs, args.seed, runner)

    def compared(result: dict[str, Any], timing: dict[str, Any], info: dict[str, Any]) -> dict[str, Any]:
        return {
            **timing,
            **info,
            "episodes_s": _episodes_s(result),
            "runner_s": round(runner.seconds, 1),
            "identical": episode_entries(result) == episode_entries(serial),
        }

    nav["ray_local"] = compared(*_on_ray(parallel, None, args.workers))
    if args.two_nodes:
        with _two_nodes(ray_bin) as address:
            nav["ray_two_nodes"] = compared(*_on_ray(parallel, address, args.workers))
    # The machine is shared: its load moves while the runs take turns. The serial run again, after
    # the Ray runs, brackets them; each ratio is against the mean of the two serial runs.
    again, timing = _timed(lambda: _navigation(project, pairs, args.seed, None))
    nav["serial_again"] = {**timing, "episodes_s": _episodes_s(again), "identical": episode_entries(again) == episode_entries(serial)}
    base = (nav["serial"]["seconds"] + nav["serial_again"]["seconds"]) / 2
    for label in ("ray_local", "ray_two_nodes"):
        if label in nav:
            nav[label]["ratio"] = round(base / nav[label]["seconds"], 2)
    figures["navigation"] = nav

    if args.dagger:
        trajectories = [t.strip() for t in args.dagger.split(",")]
        params = {"settings": {"iterations": args.dagger_iterations, "laps_per_iteration": args.dagger_laps}, "sim_views": args.sim_views}
        with tempfile.TemporaryDirectory(prefix="tng-bench-ray-") as tmp:
            here, timing_here = _timed(lambda: _dagger(_project_copy(project, Path(tmp) / "serial"), trajectories, params, None))
            there, timing_ray, info = _on_ray(
                lambda: _dagger(_project_copy(project, Path(tmp) / "ray"), trajectories, params, "auto"), None, args.workers
            )
        figures["dagger"] = {
            "trajectories": trajectories,
            "settings": params,
            "serial": timing_here,
            "ray_local": {**timing_ray, **info, "ratio": round(timing_here["seconds"] / timing_ray["seconds"], 2)},
            "identical": here == there,
            "results": here,
            **({} if here == there else {"results_ray": there}),
        }
    print(json.dumps(figures, indent=1) if args.json else report(figures))
    return 0


def report(f: dict[str, Any]) -> str:
    def run(what: str, r: dict[str, Any]) -> str:
        text = f"  {what:22} {r['seconds']:8.1f} s   load {r['load_1min'][0]} -> {r['load_1min'][1]}"
        return text + (f"   ratio {r['ratio']:.2f}x" if "ratio" in r else "")

    nav = f["navigation"]
    lines = [
        f"experiment navigation on {f['project']}: {nav['episodes']} episodes, {f['cores']} cores",
        run("serial", nav["serial"]) + f"   episodes {nav['serial']['episodes_s']:.1f} s",
    ]
    for label, what in (("ray_local", "Ray, one node"), ("ray_two_nodes", "Ray, head + second node")):
        if label in nav:
            r = nav[label]
            same = "identical" if r["identical"] else "DIFFER"
            lines.append(
                run(f"{what}, {r['cpus']} CPUs", r) + f"   episode entries {same} ({r['nodes']} node(s); Ray up in {r['startup_s']} s, "
                f"actors and episodes {r['runner_s']} s, episodes summed {r['episodes_s']} s)"
            )
    again = nav["serial_again"]
    lines.append(
        run("serial again", again)
        + f"   episodes {again['episodes_s']:.1f} s, episode entries {'identical' if again['identical'] else 'DIFFER'}"
        + " (each ratio: the mean of the two serial runs / the Ray run)"
    )
    if "dagger" in f:
        d = f["dagger"]
        lines += [
            f"DAgger, one job per trajectory ({', '.join(d['trajectories'])}), {d['settings']}",
            run("serial (local jobs)", d["serial"]),
            run(f"Ray tasks, {d['ray_local']['cpus']} CPUs", d["ray_local"])
            + f"   passes and metrics {'identical' if d['identical'] else 'DIFFER'}",
        ]
    return "\n".join(lines)


def add_parser(bench_sub: Any) -> None:
    b = bench_sub.add_parser(
        "ray", help="experiment navigation (and DAgger) serially and on Ray workers on this machine: wall time ratio, same results"
    )
    b.add_argument("--project", required=True, help="a trained project whose trajectories are its world's routes (record --all)")
    b.add_argument("--pairs", help="only these pairs, e.g. T1-T3,T2-T5 (default: every ordered pair, as experiment navigation)")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--workers", type=int, default=2, help="CPUs of the Ray instance (default 2)")
    b.add_argument("--two-nodes", action="store_true", help="also on a head and a second node started on this machine (ray start)")
    b.add_argument("--dagger", metavar="T1,T2,...", help="also DAgger, one job per trajectory, serially and as Ray tasks")
    b.add_argument("--dagger-iterations", type=int, default=1)
    b.add_argument("--dagger-laps", type=float, default=0.25, help="laps per DAgger iteration (default 0.25; train --dagger drives 1)")
    b.add_argument("--sim-views", action="store_true", help="DAgger retrains with the simulator's offset views (train's default; slow)")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=main)
