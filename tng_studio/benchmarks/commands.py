"""The ``tng-studio bench`` subcommands: their options and handlers (the benchmarks themselves are
the other modules of this package, imported only when one runs)."""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from typing import Any

from tng_studio.benchmarks import ray_tasks
from tng_studio.cli_args import at_least_one


def add_parsers(sub: Any) -> None:
    """``tng-studio bench TARGET``: each benchmark prints its figures (``--json`` for machines)."""
    bench = sub.add_parser("bench", help="benchmarks (print figures; --json for machines)")
    bench_sub = bench.add_subparsers(dest="target", required=True)
    bsim = bench_sub.add_parser("sim", help="render, physics and real-time factor of the simulator")
    bsim.add_argument("--world", default="office")
    bsim.add_argument("--route", default=None)
    bsim.add_argument("--quick", action="store_true")
    bsim.add_argument("--json", action="store_true")
    bsim.set_defaults(func=_bench)
    bstore = bench_sub.add_parser("store", help="recording cost per frame; opening and loading a 100k-frame project")
    bstore.add_argument("--frames", type=int, default=100_000)
    bstore.add_argument("--json", action="store_true")
    bstore.set_defaults(func=_bench_store)
    bfuzz = bench_sub.add_parser(
        "fuzz", help="mutated graph files, world files and uploads: each loads or is refused with an error, changing nothing"
    )
    bfuzz.add_argument("--n", type=at_least_one, default=10_000, help="inputs to try (default 10000)")
    bfuzz.add_argument("--seed", type=int, default=0)
    bfuzz.add_argument("--json", action="store_true")
    bfuzz.set_defaults(func=_bench_fuzz)
    bprog = bench_sub.add_parser(
        "progress", help="the progress watch: a robot nose-on a bench noticed and backed out; expert laps of every route it stays silent on"
    )
    bprog.add_argument("--world", action="append", help="only these worlds' laps (default: every bundled world)")
    bprog.add_argument("--seed", type=int, default=0)
    bprog.set_defaults(func=_bench_progress)
    bprop = bench_sub.add_parser(
        "propose", help="graph proposal: seconds to propose a project's edges, with the breakdown (saves them as graph propose does)"
    )
    bprop.add_argument("--project", required=True)
    bprop.add_argument("--json", action="store_true")
    bprop.set_defaults(func=_bench_propose)
    bint8 = bench_sub.add_parser(
        "int8", help="int8 against float32 on this CPU: encoder cosine, regression output error, detector box IoU; what runs here"
    )
    bint8.add_argument("--project", default=None, help="also the project's regression and detection controllers")
    bint8.add_argument("--levers", action="store_true", help="build the encoder with each quantization lever and measure it (minutes)")
    bint8.add_argument("--json", action="store_true")
    bint8.set_defaults(func=lambda a: __import__("tng_studio.benchmarks.int8", fromlist=["main"]).main(a))
    bloc = bench_sub.add_parser(
        "localise", help="the localiser on a project's recordings: each trajectory's last pass replayed, error and time per step"
    )
    bloc.add_argument("--project", required=True)
    bloc.add_argument("--json", action="store_true")
    bloc.set_defaults(func=lambda a: __import__("tng_studio.benchmarks.localise", fromlist=["main"]).main(a))
    bfeat = bench_sub.add_parser(
        "features", help="what pooled and column features tell a lane-keeping head: ridge R2 of offset, heading and the expert's turn"
    )
    bfeat.add_argument("--world", default="office")
    bfeat.add_argument("--views", type=at_least_one, default=160, help="offset views per route (default 160)")
    bfeat.add_argument("--seed", type=int, default=0)
    bfeat.add_argument("--json", action="store_true")
    bfeat.set_defaults(func=lambda a: __import__("tng_studio.benchmarks.features", fromlist=["main"]).main(a))
    brec = bench_sub.add_parser(
        "recovery", help="a project's controllers started off their lanes (as navigation hands them over): how many find it again"
    )
    brec.add_argument("--project", required=True)
    brec.add_argument("--trajectory", action="append", help="only this trajectory (repeat for several; default: every one)")
    brec.add_argument("--starts", type=at_least_one, default=6, help="trials per offset level and trajectory (default 6)")
    brec.add_argument("--controller", default="regression", choices=["regression", "detection"])
    brec.add_argument("--seed", type=int, default=0)
    brec.add_argument("--json", action="store_true")
    brec.set_defaults(func=lambda a: __import__("tng_studio.benchmarks.recovery", fromlist=["main"]).main(a))
    bpeople = bench_sub.add_parser(
        "people", help="a project's people heads on the same held-out views, on the lane and off it: recall, false people and false stops"
    )
    bpeople.add_argument("--project", required=True)
    bpeople.add_argument("--model", type=int, action="append", help="this people model's id (repeat; default: every people model)")
    bpeople.add_argument("--views", type=at_least_one, default=400, help="held-out poses (default 400)")
    bpeople.add_argument("--seed", type=int, default=7)
    bpeople.add_argument("--json", action="store_true")
    bpeople.set_defaults(func=lambda a: __import__("tng_studio.benchmarks.people", fromlist=["main"]).main(a))
    bstudio = bench_sub.add_parser("studio", help="the studio in headless Chromium: camera fps while recording, drive-to-motion latency")
    bstudio.add_argument("--seconds", type=float, default=20.0, help="camera measuring window (default 20)")
    bstudio.add_argument("--trials", type=int, default=10, help="latency trials per input, key and button (default 10)")
    bstudio.add_argument("--json", action="store_true")
    bstudio.add_argument("--hide-3d", action="store_true", help="diagnostic: hide the 3D view to see what it costs the page")
    bstudio.set_defaults(func=lambda a: __import__("tng_studio.benchmarks.studio", fromlist=["main"]).main(a))
    ray_tasks.add_parser(bench_sub)


def _bench(args: argparse.Namespace) -> int:
    from sim import bench

    result = bench.run(args.world, args.route, args.quick)
    print(json.dumps(asdict(result), indent=2) if args.json else bench.format_report(result))
    return 0


def _bench_store(args: argparse.Namespace) -> int:
    from tng_studio.benchmarks import store as bench_store

    result = bench_store.run(args.frames)
    print(json.dumps(asdict(result), indent=2) if args.json else bench_store.format_report(result))
    return 0


def _bench_fuzz(args: argparse.Namespace) -> int:
    from tng_studio.benchmarks import fuzz as bench_fuzz

    result = bench_fuzz.run(args.n, args.seed)
    print(json.dumps(asdict(result), indent=2) if args.json else bench_fuzz.format_report(result))
    return 0 if result.tracebacks == 0 and result.changed_on_refusal == 0 else 1


def _bench_progress(args: argparse.Namespace) -> int:
    from tng_studio.benchmarks import progress as bench_progress

    print(bench_progress.main(args.world or None, args.seed))
    return 0


def _bench_propose(args: argparse.Namespace) -> int:
    import os

    from tng_studio.learning.encoder import load_encoder
    from tng_studio.navigation.propose import propose_graph, save_proposals
    from tng_studio.projects import open_project

    with open_project(args.project) as store:
        passes = [p for p in store.passes() if p.status == "complete"]
        encoder = load_encoder()
        load_before = os.getloadavg()[0]
        result = propose_graph(store, encoder.encode_pooled, encoder.id)
        # The run replaced the project's proposal pictures: keep the proposals they belong to.
        save_proposals(store, result)
        breakdown = {k: round(v, 2) for k, v in result.timings.items() if k not in ("depth_m", "rotation_scale")}
        figures: dict[str, Any] = {
            "project": store.name,
            "trajectories": len({p.trajectory_id for p in passes}),
            "passes": len(passes),
            "frames": sum(p.frame_count for p in passes),
            "sampled": result.samples,
            "candidates": result.candidates,
            "verified": result.verified,
            "proposals": len(result.proposals),
            "seconds": round(result.seconds, 2),
            "breakdown_s": breakdown,
            "cores": os.cpu_count(),
            "load_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)],
        }
    if args.json:
        print(json.dumps(figures))
    else:
        print(
            f"proposed {figures['proposals']} edges for {figures['trajectories']} trajectories x {figures['passes']} passes "
            f"({figures['frames']} frames, {figures['sampled']} sampled) in {figures['seconds']:.1f} s on {figures['cores']} cores "
            f"(load {figures['load_1min'][0]} -> {figures['load_1min'][1]}): " + ", ".join(f"{k} {v:.1f} s" for k, v in breakdown.items())
        )
    return 0
