"""The ``tng-studio`` command line."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

from sim.errors import SimError
from tng_studio.errors import TngError


def _demo(args: argparse.Namespace) -> int:
    from tng_studio.demo import run_demo

    result = run_demo(args.world, args.route, Path(args.out), args.variation, args.seed, args.laps)
    print(
        f"drove {result.distance_m:.1f} m in {result.sim_seconds:.0f} s simulated ({result.steps} steps), "
        f"min clearance {result.min_clearance_m:.2f} m, {result.collisions} collision steps"
    )
    print(f"camera video:  {result.video}\ncamera frames: {result.sheet}\nmap:           {result.map}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from sim import bench

    result = bench.run(args.world, args.route, args.quick)
    print(json.dumps(asdict(result), indent=2) if args.json else bench.format_report(result))
    return 0


def _world_list(args: argparse.Namespace) -> int:
    from sim.world import bundled_worlds, load_world

    for name in bundled_worlds():
        w = load_world(name)
        routes = ", ".join(f"{r.name}" for r in w.routes)
        print(
            f"{name:10} {w.size[0]:g} m x {w.size[1]:g} m, {len(w.walls)} walls, {len(w.props)} props, routes: {routes}"
        )
    return 0


def _world_check(args: argparse.Namespace) -> int:
    from sim.world import load_world

    for path in args.files:
        w = load_world(path)
        print(f"{path}: ok ({w.name}: {len(w.walls)} walls, {len(w.routes)} routes)")
    return 0


def _world_map(args: argparse.Namespace) -> int:
    from sim.topdown import render_map, save_png
    from sim.variations import apply_variation
    from sim.world import bundled_worlds, load_world

    names = bundled_worlds() if args.all else args.worlds
    if not names:
        raise TngError("world map: name a world (e.g. office) or pass --all")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name in names:
        world = apply_variation(load_world(name), args.variation, args.seed)
        suffix = "" if args.variation == "none" else f"-{args.variation}"
        path = out / f"{Path(name).stem}{suffix}.png"
        save_png(render_map(world, px_per_m=args.scale), str(path))
        print(path)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tng-studio", description="TNG Studio: teach routes, then navigate to a picture."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="the simulator demo: the expert drives a route; writes video, frames and map")
    demo.add_argument("--world", default="office")
    demo.add_argument("--route", default="T1")
    demo.add_argument("--variation", default="none", help="none, four-weeks-later, workday, evening, rearranged")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--laps", type=float, default=1.0)
    demo.add_argument("--out", default="artifacts/demo")
    demo.set_defaults(func=_demo)

    bench = sub.add_parser("bench", help="benchmarks (print figures; --json for machines)")
    bench_sub = bench.add_subparsers(dest="target", required=True)
    bsim = bench_sub.add_parser("sim", help="render, physics and real-time factor of the simulator")
    bsim.add_argument("--world", default="office")
    bsim.add_argument("--route", default=None)
    bsim.add_argument("--quick", action="store_true")
    bsim.add_argument("--json", action="store_true")
    bsim.set_defaults(func=_bench)

    world = sub.add_parser("world", help="bundled and custom worlds")
    world_sub = world.add_subparsers(dest="action", required=True)
    wl = world_sub.add_parser("list", help="list the bundled worlds")
    wl.set_defaults(func=_world_list)
    wc = world_sub.add_parser("check", help="validate world files")
    wc.add_argument("files", nargs="+")
    wc.set_defaults(func=_world_check)
    wm = world_sub.add_parser("map", help="write top-down PNG maps with routes")
    wm.add_argument("worlds", nargs="*", help="bundled names or .json paths")
    wm.add_argument("--all", action="store_true", help="every bundled world")
    wm.add_argument("--out", default="docs/maps")
    wm.add_argument("--variation", default="none")
    wm.add_argument("--seed", type=int, default=0)
    wm.add_argument("--scale", type=float, default=20.0, help="pixels per metre")
    wm.set_defaults(func=_world_map)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (TngError, SimError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
