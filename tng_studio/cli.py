"""The ``tng-studio`` command line."""

from __future__ import annotations

import argparse
import json
import sqlite3
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sim.errors import SimError
from tng_studio.cli_args import at_least_one
from tng_studio.errors import TngError, UsageError
from tng_studio.ray_cluster import add_ray_option


def _demo(args: argparse.Namespace) -> int:
    from tng_studio.demo import run_demo

    result = run_demo(args.world, args.route, Path(args.out), args.variation, args.seed, args.laps)
    print(
        f"drove {result.distance_m:.1f} m in {result.sim_seconds:.0f} s simulated ({result.steps} steps), "
        f"min clearance {result.min_clearance_m:.2f} m, {result.collisions} collision steps"
    )
    print(f"camera video:  {result.video}\ncamera frames: {result.sheet}\nmap:           {result.map}")
    return 0


def _world_list(args: argparse.Namespace) -> int:
    from sim.world import bundled_worlds, load_world

    for name in bundled_worlds():
        w = load_world(name)
        routes = ", ".join(f"{r.name}" for r in w.routes)
        print(f"{name:10} {w.size[0]:g} m x {w.size[1]:g} m, {len(w.walls)} walls, {len(w.props)} props, routes: {routes}")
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


def _record(args: argparse.Namespace) -> int:
    from sim.sim import Sim
    from sim.variations import apply_variation
    from sim.world import Route, load_world
    from tng_studio.progress import Progress, progress_bar
    from tng_studio.projects import open_or_create
    from tng_studio.teach import PassSummary, record_routes, route_meetings

    if bool(args.route) == bool(args.all):
        raise TngError("record: give either --route NAME or --all")
    world = apply_variation(load_world(args.world), args.variation, args.seed)
    routes = list(world.routes) if args.all else [world.route(name) for name in args.route]
    meetings = route_meetings(world) if args.all and not args.no_marks else []
    with open_or_create(args.project, args.world) as store, Sim(world) as sim:
        if store.world != args.world:
            raise TngError(f"project {store.name!r} was taught in world {store.world!r}, not {args.world!r}; use --world {store.world}")
        bars: dict[tuple[str, int], Progress] = {}

        def on_start(route: Route, k: int) -> None:
            desc = f"{route.name} pass {k + 1}/{args.passes}"
            bars[(route.name, k)] = progress_bar(1.0, desc, bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}", leave=True)

        def progress(route: Route, k: int, fraction: float) -> None:
            bar = bars[(route.name, k)]
            bar.update(max(0.0, min(1.0, fraction) - bar.n))

        def on_pass(summary: PassSummary) -> None:
            for bar in bars.values():
                bar.close()
            bars.clear()
            for reason in summary.discarded:
                print(f"  {reason}")
            print(
                f"  {summary.trajectory} pass {summary.number}: {summary.frames} frames, "
                f"{summary.distance:.1f} m, {summary.marks} marks, {summary.seconds:.1f} s"
                + (f", {summary.collisions} collision steps" if summary.collisions else "")
            )

        record_routes(store, sim, routes, args.passes, args.seed, args.variation, meetings, on_start, progress, on_pass, args.continuous)
        _print_validation(store)
    return 0


def _print_validation(store) -> None:  # type: ignore[no-untyped-def]
    from tng_studio.store import RECOMMENDED_PASSES

    report = store.validate()
    problems = report.lines(include_untrained=False)
    if problems:
        print("validation:")
        for line in problems:
            print(f"  - {line}")
    else:
        print(
            "validation: no problems (graph strongly connected, every edge has snapshots, every trajectory has "
            f"{RECOMMENDED_PASSES}+ passes and a goal)"
        )
    if report.untrained:
        print(f"  note: no trained controllers yet ({', '.join(report.untrained)}); train them next")


def _project_show(args: argparse.Namespace) -> int:
    from tng_studio.project_check import length_problems
    from tng_studio.projects import open_project

    with open_project(args.project) as store:
        counts = store.counts()
        print(f"project {store.name} ({store.root}), world {store.world}")
        print(f"{'trajectory':12} {'passes':>6} {'frames':>7} {'km':>6} {'snapshots':>9}")
        for t in store.trajectories():
            c = counts[t.name]
            km = sum(p.distance for p in store.passes(t.id) if p.status == "complete") / 1000
            print(f"{t.name:12} {c['passes']:>6} {c['frames']:>7} {km:>6.2f} {c['snapshots']:>9}")
        edges = store.edges()
        names = {t.id: t.name for t in store.trajectories()}
        snaps = store.graph()
        print(f"graph: {len(names)} vertices, {len(edges)} edges")
        for e in edges:
            n = snaps.edges[names[e.src], names[e.dst]]["snapshots"]
            print(f"  {names[e.src]} -> {names[e.dst]}: {n} snapshot(s), weight {e.weight:.1f} m")
        goals = store.snapshots(kind="goal")
        print(f"goal snapshots: {len(goals)}")
        interrupted = store.interrupted_passes()
        if interrupted:
            frames = sum(p.frame_count for p in interrupted)
            print(
                f"interrupted passes: {len(interrupted)} ({frames} frames), cut off by a recorder that stopped: "
                + ", ".join(f"{names[p.trajectory_id]} pass {p.number}" for p in interrupted)
                + f"; resume or discard them in the studio (`tng-studio project check {store.name} --repair` marks them)"
            )
        far = list(length_problems(store))
        if far:
            print(
                f"passes far from their route's length: {len(far)} ("
                + ", ".join(f"{lp.trajectory} pass {lp.pass_.number}: {lp.pass_.distance:.1f} m of {lp.expected_m:.1f} m" for lp in far)
                + f"); `tng-studio project check {store.name}` names them and the fix"
            )
        _print_validation(store)
    return 0


def _project_check(args: argparse.Namespace) -> int:
    from tng_studio.project_check import check_project, repair
    from tng_studio.projects import project_path
    from tng_studio.store import ProjectStore

    with ProjectStore.open(project_path(args.project), verify=False) as store:
        report = check_project(store)
        for line in report.lines():
            print(f"  - {line}")
        for line in report.notes():
            print(f"  note: {line}")
        if args.repair:
            for line in repair(store, report):
                print(f"repaired: {line}")
            report = check_project(store)
        print(f"project {store.name}: " + ("no problems" if report.ok else f"{len(report.lines())} problem(s)"))
    return 0 if report.ok else 1


def _project_discard(args: argparse.Namespace) -> int:
    from tng_studio.projects import open_project

    with open_project(args.project) as store:
        p = store.get_pass(args.pass_id)
        name = store.trajectory(p.trajectory_id).name
        if p.status == "discarded":
            raise UsageError(f"project discard: pass {p.id} ({name} pass {p.number}) is already discarded")
        if p.status == "recording" and p.id not in {q.id for q in store.interrupted_passes()}:
            raise UsageError(f"project discard: pass {p.id} ({name} pass {p.number}) is being recorded; stop it first")
        frames = p.frame_count
        store.discard_pass(p.id)
        what = f"pass {p.id} ({name} pass {p.number}, driven by {p.driver}, {p.distance:.1f} m)"
        print(f"discarded {what}: {frames} frames and their images deleted")
    return 0


def _project_export(args: argparse.Namespace) -> int:
    from tng_studio.projects import open_project

    if not args.graph and not args.manifest:
        raise UsageError("project export: give --graph FILE and/or --manifest FILE")
    with open_project(args.project) as store:
        for what, path, data in (("graph", args.graph, store.export_graph), ("manifest", args.manifest, store.manifest)):
            if path:
                _write_json(path, data(), what)
    return 0


def _write_json(path: str, data: Any, what: str) -> None:
    """Write ``data`` as JSON to ``path`` through a temporary file, so a failed write leaves no partial file."""
    target = Path(path)
    tmp = target.with_name(f".{target.name}.tmp")
    try:
        tmp.write_text(json.dumps(data, indent=2))
        tmp.replace(target)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise UsageError(f"{path}: cannot write the {what} ({exc.strerror or exc}); give a path in an existing, writable folder") from None
    print(f"{what} written to {path}")


def _project_import(args: argparse.Namespace) -> int:
    from tng_studio import graph_file
    from tng_studio.projects import open_project

    data = graph_file.read(args.graph)
    with open_project(args.project) as store:
        changes = graph_file.import_graph(store, data)
        print("\n".join(changes) if changes else "graph unchanged")
    return 0


TRAIN_KINDS = ("regression", "detection", "classifier", "recogniser", "people")


def _changes_option(text: str | None) -> tuple[str, ...] | None:
    """``--changes light,furniture`` (or ``none``) as a checked tuple; None when not given."""
    if text is None:
        return None
    from tng_studio.learning.changed_views import check_changes

    names = [] if text.strip() == "none" else [c.strip() for c in text.split(",") if c.strip()]
    try:
        return check_changes(names)
    except UsageError as e:
        raise UsageError(f"--changes {text}: {e}") from e


def _train(args: argparse.Namespace) -> int:
    from tng_studio.job_kinds import studio_runner
    from tng_studio.progress import progress_bar
    from tng_studio.projects import open_project, project_path
    from tng_studio.ray_cluster import ray_address
    from tng_studio.training_plan import navigation_plan

    changes = _changes_option(args.changes)
    # A training's seed draws its weights' initialisation and the order of its samples.
    seeded: dict[str, object] = {"config": {"seed": args.seed}} if args.seed is not None else {}

    def controller_job(kind: str, name: str) -> tuple[str, dict[str, object]]:
        more: dict[str, object] = {"changes": list(changes)} if changes is not None and kind == "regression" else {}
        more.update(seeded)
        if args.dagger > 0:
            dagger_kind = "dagger" if kind == "regression" else "detection_dagger"
            return dagger_kind, {"trajectory": name, "backend": args.backend, "settings": {"iterations": args.dagger}, **more}
        return kind, {"trajectory": name, "backend": args.backend, **more}

    plan: list[tuple[str, dict[str, object]]] = []
    with open_project(args.project) as store:
        names = [t.name for t in store.trajectories()]
        if args.trajectory:
            store.trajectory(args.trajectory)
            names = [args.trajectory]
        if args.kind == "navigation":
            if args.trajectory:
                raise UsageError("--trajectory: --kind navigation trains what every trajectory needs; give --kind regression or detection")
            needed = navigation_plan(store, (args.controller,))
            for p in needed.jobs:
                t = p.params.get("trajectory")
                seeds = seeded if p.kind in ("classifier", "people") else {}
                plan.append(controller_job(p.kind, str(t)) if t else (p.kind, {"backend": args.backend, **seeds}))
            for line in needed.blocked:
                print(f"not trained: {line}")
            if needed.current:
                print(f"up to date: {', '.join(needed.current)}")
            if not plan:
                print("nothing to train" + ("" if needed.blocked else ": everything navigation needs is up to date"))
                return 1 if needed.blocked else 0
    if args.kind != "navigation":
        # The navigation plan's order: the classifier, then each trajectory's controllers, then the recognisers.
        kinds = list(TRAIN_KINDS) if args.kind == "all" else [args.kind]
        plan += [("classifier", {"backend": args.backend, **seeded})] if "classifier" in kinds else []
        plan += [controller_job(k, n) for n in names for k in kinds if k in ("regression", "detection")]
        plan += [("recogniser", {"backend": args.backend})] if "recogniser" in kinds else []
        plan += [("people", {"backend": args.backend, **seeded})] if "people" in kinds else []
    ray = ray_address(args.ray)
    runner = studio_runner(project_path(args.project), ray)
    failed = 0
    try:
        # On a cluster every job is queued at once (they run side by side); here one after another.
        queued = [runner.submit(kind, params) for kind, params in plan] if ray else []
        for k, (kind, params) in enumerate(plan):
            job_id = queued[k] if ray else runner.submit(kind, params)
            label = f"{kind} {params.get('trajectory', '')}".strip()
            with progress_bar(100, f"job {job_id} {label}", bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed} {postfix}") as bar:

                def show(job, bar=bar) -> None:  # type: ignore[no-untyped-def]
                    bar.update(round(job.progress * 100) - bar.n)
                    if job.loss is not None:
                        bar.set_postfix_str(f"epoch {job.epoch} loss {job.loss:.4f}")

                job = runner.wait(job_id, on_poll=show)
            if job.status != "done":
                failed += 1
                print(f"  job {job_id} {job.status}: {job.error or ''} (log: {job.log})")
    except KeyboardInterrupt:
        runner.cancel_all()
        raise
    finally:
        runner.close()
    _models_table(args.project)
    return 1 if failed else 0


def _models_table(project: str) -> int:
    """Print the project's current models; returns how many have a missing or corrupt file."""
    from tng_studio.learning.encoder_int8 import describe_here
    from tng_studio.learning.models import file_problem, metrics_summary
    from tng_studio.projects import open_project

    bad = 0
    with open_project(project) as store:
        names = {t.id: t.name for t in store.trajectories()}
        models = store.models()
        print(f"{'id':>4} {'kind':11} {'trajectory':11} {'trained':19} metrics (held-out pass)")
        for m in models:
            problem = file_problem(store, m)
            bad += problem is not None
            summary = f"FILE {problem.upper()} ({m.path}): retrain it" if problem else metrics_summary(m.kind, m.metrics)
            when = __import__("time").strftime("%Y-%m-%d %H:%M:%S", __import__("time").localtime(m.created))
            print(f"{m.id:>4} {m.kind:11} {names.get(m.trajectory_id, '-') if m.trajectory_id else 'all':11} {when:19} {summary}")
        if not models:
            print("  (no models yet: tng-studio train --project " + project + ")")
        print(describe_here())
    return bad


def _drive(args: argparse.Namespace) -> int:
    from sim.sim import Sim, SimConfig
    from sim.variations import apply_variation
    from sim.world import load_world
    from tng_studio.learning.closed_loop import drive_lap
    from tng_studio.learning.controllers import load_controller
    from tng_studio.learning.encoder import load_encoder
    from tng_studio.projects import open_project

    with open_project(args.project) as store:
        t = store.trajectory(args.trajectory)
        route_name = t.route or t.name
        world = apply_variation(load_world(store.world if args.world is None else args.world), args.variation, args.seed)
        record = store.current_model(args.controller, t.id)
        if record is None:
            raise TngError(
                f"trajectory {t.name!r} has no trained {args.controller} controller; "
                f"run tng-studio train --project {store.name} --kind {args.controller} --trajectory {t.name}"
            )
        encoder = load_encoder()
        size = (int(encoder.input_size[0]), int(encoder.input_size[1]))
        controller = load_controller(store, record, encoder.id, size)
        with Sim(world, SimConfig()) as sim:
            result = drive_lap(sim, encoder, controller, world.route(route_name), seed=args.seed)
    print(
        f"{t.name} on route {route_name} ({args.variation}, {args.controller} controller): "
        f"{'lap completed' if result.completed else 'lap NOT completed'} — "
        f"{result.progress_m:.1f} of {result.route_length_m:.1f} m in {result.steps} steps, "
        f"offset max {result.max_offset_m:.2f} m / mean {result.mean_offset_m:.2f} m, "
        f"heading error max {result.max_heading_error_deg:.0f} deg, {result.collisions} collision steps"
    )
    return 0 if result.completed else 1


def _serve(args: argparse.Namespace) -> int:
    import os

    from tng_studio.ray_cluster import ray_address
    from tng_studio.studio import Studio, StudioConfig, host_warning
    from tng_studio.studio.access import TOKEN_ENV, checked_token
    from tng_studio.studio.server import DEMO_PROJECT

    token = args.token
    if token is None and os.environ.get(TOKEN_ENV):
        token = checked_token(os.environ[TOKEN_ENV], f"${TOKEN_ENV}")
    elif token is not None:
        checked_token(token)
    warning = host_warning(args.host)
    if warning:
        print(warning, file=sys.stderr)
    demo = args.project is None and not args.no_demo
    config = StudioConfig(
        project=args.project or DEMO_PROJECT,
        world=args.world,
        host=args.host,
        port=args.port,
        build_demo=demo,
        token=token,
        allow_hosts=tuple(args.allow_host or ()),
        ray=ray_address(args.ray),
    )
    studio = Studio.start(config)
    try:
        print(f"TNG Studio: project {studio.store.name} (world {studio.world.name}) at {studio.url} — open it in a browser; Ctrl+C stops")
        studio.wait()
    finally:
        studio.close()
    return 0


def _models(args: argparse.Namespace) -> int:
    return 1 if _models_table(args.project) else 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tng-studio", description="TNG Studio: teach routes, then navigate to a picture.")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="the simulator demo: the expert drives a route; writes video, frames and map")
    demo.add_argument("--world", default="office")
    demo.add_argument("--route", default="T1")
    demo.add_argument("--variation", default="none", help="none, four-weeks-later, workday, evening, rearranged")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--laps", type=float, default=1.0)
    demo.add_argument("--out", default="artifacts/demo")
    demo.set_defaults(func=_demo)

    from tng_studio.benchmarks.commands import add_parsers as add_benchmarks

    add_benchmarks(sub)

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

    rec = sub.add_parser("record", help="record expert-driven passes into a project")
    rec.add_argument("--project", required=True, help="project name (a folder under projects/ or $TNG_PROJECTS)")
    rec.add_argument("--world", default="office")
    rec.add_argument("--route", action="append", help="a route to record (repeat for several: --route T1 --route T4)")
    rec.add_argument("--all", action="store_true", help="every route, marking intersections and goals where routes meet")
    rec.add_argument("--no-marks", action="store_true", help="with --all: no intersection or goal marks (e.g. for `graph propose`)")
    rec.add_argument(
        "--continuous",
        action="store_true",
        help="one session, as a person teaches: the robot drives from each route's start to the next's and odometry is never reset "
        "(what `graph propose` maps the passes with)",
    )
    rec.add_argument("--passes", type=at_least_one, default=3, help="passes of each route (at least 1; default 3)")
    rec.add_argument("--seed", type=int, default=0)
    rec.add_argument("--variation", default="none")
    rec.set_defaults(func=_record)

    tr = sub.add_parser("train", help="train models in background job processes, with progress")
    tr.add_argument("--project", required=True)
    tr.add_argument(
        "--kind",
        default="navigation",
        choices=["navigation", *TRAIN_KINDS, "all"],
        help="navigation (default): what navigation needs and is missing or older than its data (the classifier, a "
        "--controller per trajectory, the recognisers, the people head), in that order; all: every kind, trained again",
    )
    tr.add_argument("--controller", default="regression", choices=["regression", "detection"], help="with --kind navigation")
    tr.add_argument("--trajectory", help="only this trajectory's controller")
    tr.add_argument("--backend", default="auto", choices=["auto", "onnx", "torch"], help="encoder runtime")
    tr.add_argument("--dagger", type=int, default=0, help="DAgger iterations for the controllers (simulator worlds)")
    tr.add_argument(
        "--changes",
        help="the changes of the building the regression controllers are trained under, seen in the simulator: a comma list "
        "of light, furniture, posters, people, or none (default: the training default, learning.changed_views)",
    )
    tr.add_argument(
        "--seed",
        type=int,
        help="the trainings' seed: weights' initialisation and sample order (default: each kind's own, 0); train again with "
        "another seed to see how much a figure owes to one training (the recognisers are calibrated, not drawn)",
    )
    add_ray_option(tr)
    tr.set_defaults(func=_train)
    dr = sub.add_parser("drive", help="drive one lap closed-loop with a trajectory's trained controller (no intervention)")
    dr.add_argument("--project", required=True)
    dr.add_argument("--trajectory", required=True)
    dr.add_argument("--world", default=None, help="default: the project's world")
    dr.add_argument("--variation", default="none")
    dr.add_argument("--seed", type=int, default=0)
    dr.add_argument("--controller", default="regression", choices=["regression", "detection"])
    dr.set_defaults(func=_drive)
    ml = sub.add_parser("models", help="list a project's models and their offline metrics")
    ml.add_argument("--project", required=True)
    ml.set_defaults(func=_models)

    sv = sub.add_parser("serve", help="the studio in the browser: teach, graph, train (viser)")
    sv.add_argument(
        "--project",
        default=None,
        help="project name (created empty when new); default: the office demo project 'demo', which the expert records and "
        "trains in the background on first run",
    )
    sv.add_argument("--no-demo", action="store_true", help="leave a new demo project empty (teach it yourself)")
    sv.add_argument("--world", default=None, help="world of a new project (default office); must match an existing project's")
    sv.add_argument("--host", default="127.0.0.1", help="interface to listen on (default loopback only)")
    sv.add_argument("--port", type=int, default=8080)
    sv.add_argument(
        "--token",
        default=None,
        help="the access token every browser and client must present (default: $TNG_STUDIO_TOKEN, else a random one per start; "
        "the printed address carries it)",
    )
    sv.add_argument(
        "--allow-host",
        action="append",
        metavar="NAME",
        help="a further name the studio may be reached by (the Host header; e.g. a DNS alias of this machine); repeat for several",
    )
    add_ray_option(sv)
    sv.set_defaults(func=_serve)

    from tng_studio.navigation.commands import add_parsers as add_navigation

    add_navigation(sub)

    proj = sub.add_parser("project", help="inspect and exchange projects")
    proj_sub = proj.add_subparsers(dest="action", required=True)
    ps = proj_sub.add_parser("show", help="summary: trajectories, passes, frames, snapshots, graph validation")
    ps.add_argument("project")
    ps.set_defaults(func=_project_show)
    pe = proj_sub.add_parser("export", help="export the graph (networkx node-link JSON) and/or a data manifest")
    pe.add_argument("project")
    pe.add_argument("--graph", help="output file for the graph JSON")
    pe.add_argument("--manifest", help="output file for the data manifest JSON")
    pe.set_defaults(func=_project_export)
    pi = proj_sub.add_parser("import", help="replace the graph's edges from graph JSON")
    pi.add_argument("project")
    pi.add_argument("--graph", required=True)
    pi.set_defaults(func=_project_import)
    pc = proj_sub.add_parser(
        "check",
        help="find damage: database integrity, missing or orphaned images, interrupted passes, temp files, model files, "
        "passes whose odometry length is far from their route's",
    )
    pc.add_argument("project")
    pc.add_argument("--repair", action="store_true", help="make the safe fixes: mark interrupted passes, remove stale temp files")
    pc.set_defaults(func=_project_check)
    pd = proj_sub.add_parser("discard", help="discard one pass (its frames, images and marks), e.g. one project check flags")
    pd.add_argument("project")
    pd.add_argument("pass_id", type=int, metavar="PASS", help="the pass's id, as project check names it ('pass 12 (T1 pass 4, ...)')")
    pd.set_defaults(func=_project_discard)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (TngError, SimError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except sqlite3.DatabaseError as exc:  # damage the check at opening did not see (it reads every page, not every row)
        print(f"error: a project database is damaged ({exc}); run `tng-studio project check PROJECT` to see what", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
