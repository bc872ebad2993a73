"""CLI commands of navigation: ``tng-studio navigate`` (one episode) and ``tng-studio experiment``."""

from __future__ import annotations

import argparse
import contextlib
import json
from typing import Any

import numpy as np

from tng_studio.errors import UsageError
from tng_studio.ray_cluster import add_ray_option


def _place(text: str, what: str) -> tuple[str, float]:
    route, _, at = text.partition(":")
    try:
        return route, float(at or 0.0)
    except ValueError:
        raise UsageError(f"{what}={text!r}: expected ROUTE:METRES, e.g. T3:20") from None


def _navigate(args: argparse.Namespace) -> int:
    from sim.sim import Sim, SimConfig
    from sim.variations import apply_variation
    from sim.world import load_world
    from tng_studio.navigation.bundle import NavigationModels
    from tng_studio.navigation.episode import EpisodeSpec, run_episode
    from tng_studio.navigation.states import NavEvent
    from tng_studio.projects import open_project

    start = _place(args.start, "--start")
    goal = _place(args.goal, "--goal")
    stack = contextlib.ExitStack()
    log = stack.enter_context(open(args.log, "w")) if args.log else None  # noqa: SIM115 (closed by the stack)
    last_state = [""]

    def on_event(event: NavEvent, human: bool) -> None:
        if log:
            log.write(json.dumps({**event.to_dict(), "human": human}) + "\n")
        if args.verbose or event.state != last_state[0]:
            who = "HUMAN " if human else ""
            print(f"{event.t:7.1f} s {who}{event.state:9} {event.vertex or '-':4} {event.message}")
            last_state[0] = event.state

    with stack, open_project(args.project) as store:
        world = apply_variation(load_world(store.world), args.variation, args.seed)
        models = NavigationModels.load(store, controller=args.controller)
        with Sim(world, SimConfig()) as sim:
            result = run_episode(sim, models, EpisodeSpec(start[0], start[1], goal[0], goal[1], args.seed), on_event=on_event)
    if result.goal:
        print(f"  {result.goal}")
    for k in result.takeovers:
        print(f"  take-over at {k['t']:.1f} s: {k['reason']}")
    verdict = "SUCCESS" if result.success else "FAILED"
    print(
        f"{verdict}: {result.reason}; PA {result.pa:.1f} ({result.human_s:.1f} s of {result.total_s:.1f} s by the safety driver, "
        f"{len(result.takeovers)} take-overs); goal error {result.goal_error_m:.2f} m, heading {result.heading_error_deg:.0f} deg; "
        f"driven {result.driven_m:.1f} m for a {result.path_m:.1f} m path; real-time factor {result.real_time_factor:.1f} "
        f"(control loop {result.loop_real_time_factor:.1f}; the goal image was placed in {result.goal_s:.1f} s)"
    )
    return 0 if result.success else 1


def add_parsers(sub: Any) -> None:
    nv = sub.add_parser("navigate", help="one navigation episode in the simulator: start pose, goal image, safety driver, PA")
    nv.add_argument("--project", required=True)
    nv.add_argument("--start", required=True, help="ROUTE:METRES of the start pose, e.g. T1:5")
    nv.add_argument("--goal", required=True, help="ROUTE:METRES where the goal image is rendered, e.g. T3:20")
    nv.add_argument("--controller", default="regression", choices=["regression", "detection"])
    nv.add_argument("--variation", default="none", help="none, four-weeks-later, workday, evening, rearranged")
    nv.add_argument("--seed", type=int, default=0)
    nv.add_argument("--log", help="write every step's event as JSON lines here")
    nv.add_argument("--verbose", action="store_true", help="print every step, not only state changes")
    nv.set_defaults(func=_navigate)
    add_experiment_parser(sub)
    gr = sub.add_parser("graph", help="the graph: propose its edges from the recorded passes")
    gsub = gr.add_subparsers(dest="graph_command", required=True)
    gp = gsub.add_parser("propose", help="propose edges where trajectories meet, from images and odometry alone (experimental)")
    gp.add_argument("--project", required=True)
    gp.add_argument("--accept-all", action="store_true", help="add every proposed edge with its snapshots to the graph")
    gp.add_argument(
        "--replace", action="store_true", help="with --accept-all: remove the graph's edges (and their intersection snapshots) first"
    )
    gp.add_argument("--score", action="store_true", help="simulator projects: score the proposals against the routes' geometry")
    gp.add_argument("--json", action="store_true")
    gp.set_defaults(func=_graph_propose)


def _graph_propose(args: argparse.Namespace) -> int:
    import math

    from tng_studio.learning.encoder import load_encoder
    from tng_studio.navigation.propose import accept, propose_graph, save_proposals, score
    from tng_studio.projects import open_project

    if args.replace and not args.accept_all:
        raise UsageError("graph propose: --replace removes the graph's edges to put the proposed ones instead; give it with --accept-all")
    with open_project(args.project) as store:
        encoder = load_encoder()
        result = propose_graph(store, encoder.encode_pooled, encoder.id, progress=None if args.json else lambda f, m: print(f"  {m}"))
        if args.accept_all:
            if args.replace:
                names = {t.id: t.name for t in store.trajectories()}
                for e in store.edges():
                    store.remove_edge(names[e.src], names[e.dst])
            for p in result.proposals:
                accept(store, p)
        path = save_proposals(store, result)
        scored = score(store, result.proposals) if args.score else None
        if args.json:
            out: dict[str, Any] = result.to_dict()
            if scored:
                out["score"] = {"precision": scored.precision, "recall": scored.recall, "location_errors_m": scored.location_errors}
            print(json.dumps(out))
            return 0
        for p in result.proposals:
            print(
                f"#{p.id} {p.src} -> {p.dst}: leave at {p.at_m:.1f} m, enter at {p.entry_m:.1f} m, turn {math.degrees(p.turn):.0f} deg "
                f"({p.kind}); confidence {p.confidence:.2f} from {p.evidence}{'; ACCEPTED' if p.status == 'accepted' else ''}"
            )
            for w in p.warnings:
                print(f"    warning ({w.kind}): {w.text}" + (f" [{w.picture}]" if w.picture else ""))
        for p in result.ambiguous:
            for w in p.warnings:
                print(f"  look-alike: {w.text}" + (f" [{w.picture}]" if w.picture else ""))
        t = result.timings
        print(
            f"{len(result.proposals)} proposals ({len(result.ambiguous)} look-alike places set aside) from {result.samples} sampled frames "
            f"({result.verified} of {result.candidates} "
            f"candidate view pairs verified) in {result.seconds:.1f} s (sampling {t['samples']:.1f}, matching {t['verify']:.1f}, "
            + (f"map {t['map']:.1f}, meetings {t['meetings']:.1f}, " if "map" in t else "")
            + f"snapshots and warnings {t['snapshots']:.1f}); saved to {path}"
        )
        if scored:
            for line in scored.lines:
                print(f"  {line}")
            med = float(np.median(scored.location_errors)) if scored.location_errors else float("nan")
            print(
                f"precision {100 * scored.precision:.0f}% ({scored.true_positives} of {scored.proposals}), recall "
                f"{100 * scored.recall:.0f}% ({scored.found} of {scored.meetings} meetings), median location error {med:.2f} m"
            )
    return 0


def parse_pairs(text: str) -> list[tuple[str, str]]:
    out = []
    for part in text.split(","):
        a, sep, b = part.strip().partition("-")
        if not sep or not a or not b:
            raise UsageError(f"--pairs: {part!r} is not SOURCE-TARGET; write e.g. T1-T3,T2-T5")
        out.append((a, b))
    return out


def _experiment(args: argparse.Namespace) -> int:
    from tng_studio.navigation.experiments import (
        ControllersExperiment,
        NavigationExperiment,
        navigation_pairs,
        run_controllers,
        run_navigation,
    )
    from tng_studio.navigation.safety import describe_causes
    from tng_studio.projects import open_project

    episodes = _episode_runner(args)
    if args.worlds is not None:
        return _experiment_worlds(args, episodes)
    if args.projects is not None:
        raise UsageError("experiment: --projects pairs projects with --worlds; give --worlds too (e.g. --worlds office,ward,lab)")
    if args.project is None:
        also = " or --worlds A,B,C (one project per world)" if args.which == "navigation" else ""
        raise UsageError(f"experiment {args.which}: give --project NAME (a trained project){also}")
    with open_project(args.project) as store:
        if args.which == "navigation":
            pairs = parse_pairs(args.pairs) if args.pairs else navigation_pairs(store, args.quick)
            experiment = NavigationExperiment(seed=args.seed, variation=args.variation, pairs=tuple(pairs))
            folder, summary = run_navigation(store, experiment, episodes=episodes)
            print(
                f"navigation: {summary['success']}/{summary['episodes']} pairs reached the goal; mean PA {summary['mean_pa']} "
                f"(paper {summary['paper']['mean_pa']}), worst {summary['worst_pa']} (paper {summary['paper']['worst_pa']}); "
                f"median goal error {summary['median_goal_error_m']} m; mean real-time factor {summary['mean_real_time_factor']} "
                f"(control loop {summary['mean_loop_real_time_factor']}); take-overs: {describe_causes(summary['takeovers'])}"
            )
        else:
            kinds = tuple(args.controllers.split(","))
            laps = 1 if args.quick else args.laps
            routes = tuple(t.name for t in store.trajectories())[:1] if args.quick else ()
            folder, summary = run_controllers(store, ControllersExperiment(seed=args.seed, laps=laps, kinds=kinds, routes=routes))
            for route, by_kind in sorted(summary["table"].items()):
                for kind, cell in by_kind.items():
                    print(f"{route} {kind:10} " + ", ".join(f"{v}: PA {pa}" for v, pa in cell.items()))
    print(f"report: {folder / 'report.md'}")
    return 0


def _episode_runner(args: argparse.Namespace) -> Any:
    """The navigation episodes' runner of ``--ray`` (None: here, one after another)."""
    from tng_studio.ray_cluster import connect, ray_address

    address = ray_address(args.ray)
    if address is None:
        return None
    if args.which != "navigation":
        print(f"experiment {args.which}: its laps run here, one after another (--ray runs navigation episodes in parallel)")
        return None
    from tng_studio.navigation.episodes_ray import RayEpisodes

    print(f"episodes in parallel on the {connect(address).describe()}")
    return RayEpisodes()


def _experiment_worlds(args: argparse.Namespace, episodes: Any = None) -> int:
    from tng_studio.navigation.experiments import NavigationExperiment, run_navigation_worlds, world_projects, worlds_table
    from tng_studio.projects import projects_dir

    if args.which != "navigation":
        raise UsageError(f"experiment {args.which}: --worlds runs the navigation experiment; use --project NAME for {args.which}")
    if args.project is not None:
        raise UsageError("experiment navigation: give --project NAME (one project) or --worlds A,B,C (one project per world), not both")
    if args.pairs:
        raise UsageError(
            "experiment navigation: --pairs names the trajectories of one project; with --worlds every ordered pair of each world "
            "runs (--quick: three per world)"
        )
    root = projects_dir()
    pairs = world_projects(args.worlds, args.projects, root)
    print("worlds: " + ", ".join(f"{world} (project {project})" for world, project in pairs))
    folder, data = run_navigation_worlds(
        pairs, root, NavigationExperiment(seed=args.seed, variation=args.variation), args.quick, episodes=episodes
    )
    print("\n".join(worlds_table(data)))
    print(f"report: {folder / 'report.md'}")
    return 0


WORLDS_HELP = (
    "navigation: Table 2 on one trained project per bundled world, e.g. --worlds office,ward,lab, one world after another "
    "(each world's report goes to its project's runs/), then one table across them (success, mean PA, worst pair, median "
    "goal error per world and overall) in runs/ of the projects folder ($TNG_PROJECTS, default projects/). A world's project "
    "is the one project there whose database names that world; with several, name them with --projects"
)


def add_experiment_parser(sub: Any) -> None:
    ex = sub.add_parser("experiment", help="the paper's experiments in simulation (Table 1: controllers, Table 2: navigation)")
    ex.add_argument("which", choices=["controllers", "navigation"])
    ex.add_argument(
        "--project",
        help="a trained project: of world loops (controllers); for navigation any world whose trajectories are its routes "
        "(record --all makes them), the paper's on office",
    )
    ex.add_argument("--worlds", metavar="A,B,C", help=WORLDS_HELP)
    ex.add_argument(
        "--projects",
        metavar="P,Q,R",
        help="with --worlds: the project of each world, in the same order (e.g. office3q,ward3q,lab3q); default: found by world",
    )
    ex.add_argument("--seed", type=int, default=0)
    ex.add_argument("--quick", action="store_true", help="a few episodes only (minutes), for the test suite")
    ex.add_argument("--laps", type=int, default=10, help="controllers: laps per loop, controller and condition")
    ex.add_argument("--controllers", default="regression,detection", help="controllers: comma-separated kinds")
    ex.add_argument("--variation", default="workday", help="navigation: the variation of the world (default workday)")
    ex.add_argument("--pairs", help="navigation: only these (source-target) pairs, e.g. T1-T3,T2-T2 (default: every ordered pair)")
    add_ray_option(ex)
    ex.set_defaults(func=_experiment)
