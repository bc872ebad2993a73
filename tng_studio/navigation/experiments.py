"""The paper's experiments in simulation, one command each, reproducible from a seed.

* ``tng-studio experiment controllers`` — Table 1: each controller kind on every loop of ``loops``,
  laps with the safety driver, percentage autonomy before and after the "four weeks later"
  variation.
* ``tng-studio experiment navigation`` — Table 2: every ordered pair of trajectories of a project
  (the paper's on ``office``; any world whose trajectories are its routes, as ``record --all``
  makes them), from a random pose on the source route to a goal image rendered fresh at a random
  pose on the target route, under the "workday" variation (pedestrians). Both poses are on straight stretches,
  clear of furniture, and the goal's view is one an operator would pick: the keypoints a recogniser
  needs twice over, and enough of them above the horizon, off the floor (a start at a corner or
  against a chair was a take-over before the robot moved; a goal facing a blank wall was refused).

Each run writes ``<project>/runs/<experiment>-<seed>-<time>/``: ``results.json`` (every episode,
every setting, the seed, the code version), ``report.md`` (tables beside the paper's numbers),
``pa.png`` (heatmap) and ``map.png`` (each episode's driven path, coloured by who drove).
``experiment navigation --worlds`` runs Table 2 on one project per world and adds one table across
the worlds (:func:`run_navigation_worlds`), in ``$TNG_PROJECTS/runs/``.
"""

from __future__ import annotations

import json
import math
import sqlite3
import statistics
import subprocess
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

from sim.sim import Sim, SimConfig
from sim.topdown import PathOverlay, render_map, save_png
from sim.variations import apply_variation
from sim.world import Pose2D, World
from tng_studio.errors import TngError, UsageError
from tng_studio.learning.recogniser import RecogniserSettings
from tng_studio.navigation.bundle import NavigationError, NavigationModels
from tng_studio.navigation.episode import EpisodeResult, EpisodeRunner, EpisodeSettings, EpisodeSpec, draw_place, pickable_goal, run_episode
from tng_studio.navigation.safety import SafetySettings, count_causes, describe_causes
from tng_studio.navigation.settings import NavigatorSettings
from tng_studio.store import ProjectStore, validate_project_name

PAPER_TABLE_2 = {"mean_pa": 96.3, "worst_pa": 92.1}
PAPER_TABLE_1 = {  # route: (regression before, after, detection before, after)
    "L1": (99.9, 97.0, 98.0, 97.1),
    "L2": (99.8, 98.7, 99.7, 99.5),
    "L3": (100.0, 99.6, 100.0, 99.2),
    "L4": (100.0, 99.0, 99.9, 99.2),
}


def code_version() -> str:
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty"], capture_output=True, text=True, timeout=5, cwd=Path(__file__).parent
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def run_folder(store: ProjectStore, name: str, seed: int) -> Path:
    folder = store.root / "runs" / f"{name}-seed{seed}-{time.strftime('%Y%m%d-%H%M%S')}"
    folder.mkdir(parents=True, exist_ok=False)
    return folder


@dataclass(frozen=True)
class NavigationExperiment:
    seed: int = 0
    variation: str = "workday"
    pairs: tuple[tuple[str, str], ...] = ()  # default: every ordered pair of trajectories
    controller: str = "regression"


def navigation_pairs(store: ProjectStore, quick: bool) -> list[tuple[str, str]]:
    names = [t.name for t in store.trajectories()]
    pairs = [(a, b) for a in names for b in names if a != b]
    return pairs[:: max(len(pairs) // 3, 1)][:3] if quick else pairs


def run_navigation(
    store: ProjectStore,
    experiment: NavigationExperiment,
    progress: Callable[[str], None] = print,
    settings: EpisodeSettings | None = None,
    safety: SafetySettings | None = None,
    episodes: EpisodeRunner | None = None,
) -> tuple[Path, dict[str, Any]]:
    """Table 2 on ``store``'s trained models. Returns the run folder and the summary. The episodes
    run one after another here, or with ``episodes`` (e.g. in parallel on a Ray cluster); they are
    independent, so their results are the same either way (their wall-clock timings aside)."""
    folder, summary, _ = _run_navigation(store, experiment, progress, settings, safety, episodes)
    return folder, summary


def _episode_line(k: int, n: int, result: EpisodeResult) -> str:
    src, dst = result.spec.start_route, result.spec.goal_route
    return (
        f"[{k + 1}/{n}] {src}->{dst}: {'ok' if result.success else 'FAILED'} PA {result.pa:.1f}, "
        f"goal error {result.goal_error_m:.2f} m, {result.driven_m:.0f} m in {result.total_s:.0f} s "
        f"(RTF {result.real_time_factor:.1f}, control loop {result.loop_real_time_factor:.1f}, "
        f"goal placed in {result.goal_s:.1f} s); "
        f"{result.reason}"
    )


def _run_navigation(
    store: ProjectStore,
    experiment: NavigationExperiment,
    progress: Callable[[str], None],
    settings: EpisodeSettings | None,
    safety: SafetySettings | None,
    runner: EpisodeRunner | None = None,
) -> tuple[Path, dict[str, Any], list[EpisodeResult]]:
    from sim.world import load_world

    settings = settings or EpisodeSettings()
    safety = safety or SafetySettings()
    base = load_world(store.world)
    check_trajectories_are_routes(store, base)
    world = apply_variation(base, experiment.variation, experiment.seed)
    models = NavigationModels.load(store, controller=experiment.controller)  # type: ignore[arg-type]
    rng = np.random.default_rng(experiment.seed)
    pairs = list(experiment.pairs) or navigation_pairs(store, quick=False)
    known = {t.name for t in store.trajectories()} & set(models.lengths)
    unknown = sorted({v for pair in pairs for v in pair} - known)
    if unknown:
        raise NavigationError(f"pairs name {', '.join(unknown)}, not trajectories of {store.name!r} (known: {', '.join(sorted(known))})")
    episodes: list[EpisodeResult] = []
    need = RecogniserSettings().min_inliers

    with Sim(world, SimConfig()) as sim:

        def recognisable(pose: Pose2D) -> bool:
            return pickable_goal(sim.render(pose, people=False), sim.camera, need)

        # Starts and goals: random places on straight stretches, clear of furniture (draw_place);
        # goal pictures are taken with nobody in them, as an operator would pick one (episode.py).
        # All are drawn first, after one reset, so every run of the experiment (another graph,
        # other models, other code) drives the same episodes.
        sim.reset(experiment.seed)
        specs = []
        for src, dst in pairs:
            start_m = draw_place(sim, src, rng)
            goal_m = draw_place(sim, dst, rng, accept=recognisable)
            specs.append(EpisodeSpec(src, start_m, dst, goal_m, int(rng.integers(1 << 30))))
        if runner is None:
            for k, spec in enumerate(specs):
                result = run_episode(sim, models, spec, settings, safety)
                episodes.append(result)
                progress(_episode_line(k, len(specs), result))
        else:
            # Each episode starts from its own spec and seed (run_episode resets the simulator), so
            # they may run in any order, anywhere.
            episodes = runner(
                store, world, experiment.controller, specs, settings, safety, lambda k, r: progress(_episode_line(k, len(specs), r))
            )
    folder = run_folder(store, "navigation", experiment.seed)
    summary = _navigation_summary(episodes)
    data = {
        "experiment": "navigation",
        "seed": experiment.seed,
        "code_version": code_version(),
        "project": store.name,
        "world": store.world,
        "settings": {
            "experiment": asdict(experiment),
            "episode": asdict(settings),
            "safety": safety.to_dict(),
            "navigator": asdict(NavigatorSettings()),
        },
        "summary": summary,
        "episodes": [e.to_dict() for e in episodes],
    }
    (folder / "results.json").write_text(json.dumps(data, indent=1))
    names = sorted({p for pair in pairs for p in pair})
    save_png(
        _heatmap(names, {(e.spec.start_route, e.spec.goal_route): e.pa for e in episodes}, "PA, navigation (row: from, column: to)"),
        str(folder / "pa.png"),
    )
    save_png(_episode_map(world, episodes, "navigation episodes: blue autonomous, red safety driver"), str(folder / "map.png"))
    (folder / "report.md").write_text(_navigation_report(data, names, episodes))
    return folder, summary, episodes


def check_trajectories_are_routes(store: ProjectStore, world: World) -> None:
    """Starts and goals are drawn on the routes named like the trajectories: refuse a project with
    a trajectory that names no route of its world (taught by hand, or renamed)."""
    routes = {r.name for r in world.routes}
    strays = [t.name for t in store.trajectories() if t.name not in routes]
    if strays:
        raise NavigationError(
            f"project {store.name!r}: trajectories {', '.join(strays)} are not routes of world {world.name!r} "
            f"(its routes: {', '.join(sorted(routes))}); experiment navigation draws starts and goals on the routes named "
            f"like the trajectories, so record them with `tng-studio record --project {store.name} --world {world.name} --all`"
        )


def _navigation_summary(episodes: Sequence[EpisodeResult]) -> dict[str, Any]:
    pas = [e.pa for e in episodes]
    errors = [e.goal_error_m for e in episodes if math.isfinite(e.goal_error_m)]
    moved = [e for e in episodes if e.steps > 0]  # a refused goal has no control loop to time
    return {
        "episodes": len(episodes),
        "success": sum(e.success for e in episodes),
        "mean_pa": round(statistics.fmean(pas), 2) if pas else None,
        "worst_pa": round(min(pas), 2) if pas else None,
        "median_goal_error_m": round(statistics.median(errors), 3) if errors else None,
        "mean_real_time_factor": round(statistics.fmean(e.real_time_factor for e in episodes), 2) if episodes else None,
        "mean_loop_real_time_factor": round(statistics.fmean(e.loop_real_time_factor for e in moved), 2) if moved else None,
        "median_goal_s": round(statistics.median(e.goal_s for e in moved), 2) if moved else None,
        "takeovers": count_causes(k for e in episodes for k in e.takeovers),
        "paper": PAPER_TABLE_2,
    }


def _navigation_report(data: dict[str, Any], names: list[str], episodes: Sequence[EpisodeResult]) -> str:
    s = data["summary"]
    by = {(e.spec.start_route, e.spec.goal_route): e for e in episodes}

    def matrix(value: Callable[[EpisodeResult], str]) -> list[str]:
        rows = ["| from \\ to | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
        for a in names:
            cells = [value(by[(a, b)]) if (a, b) in by else ("—" if a == b else "") for b in names]
            rows.append(f"| **{a}** | " + " | ".join(cells) + " |")
        return rows

    lines = [
        f"# Navigation experiment (Table 2) — project {data['project']}, seed {data['seed']}, code {data['code_version']}",
        "",
        f"Variation `{data['settings']['experiment']['variation']}`, controller `{data['settings']['experiment']['controller']}`; "
        f"safety driver {data['settings']['safety']}.",
        "",
        "| | this run | paper |",
        "|---|---|---|",
        f"| pairs reaching the goal | {s['success']} / {s['episodes']} | — |",
        f"| mean PA | {s['mean_pa']} | {PAPER_TABLE_2['mean_pa']} |",
        f"| worst pair PA | {s['worst_pa']} | {PAPER_TABLE_2['worst_pa']} |",
        f"| median goal error | {s['median_goal_error_m']} m | — |",
        f"| mean real-time factor (whole episode) | {s['mean_real_time_factor']} | — |",
        f"| mean real-time factor (control loop) | {s['mean_loop_real_time_factor']} | — |",
        f"| median time to place the goal image | {s['median_goal_s']} s | — |",
        f"| take-overs by cause | {describe_causes(s['takeovers'])} | — |",
        "",
        "## PA",
        "",
        *matrix(lambda e: f"{e.pa:.1f}" + ("" if e.success else " ✗")),
        "",
        "## Distance driven (m) / planned path (m)",
        "",
        *matrix(lambda e: f"{e.driven_m:.0f} / {e.path_m:.0f}"),
        "",
        "## Episodes",
        "",
        "| pair | success | PA | goal error (m) | heading error (deg) | take-overs | reason |",
        "|---|---|---|---|---|---|---|",
    ]
    for e in episodes:
        lines.append(
            f"| {e.spec.start_route}->{e.spec.goal_route} | {'yes' if e.success else 'no'} | {e.pa:.1f} | {e.goal_error_m:.2f} | "
            f"{e.heading_error_deg:.0f} | {len(e.takeovers)} | {e.reason} |"
        )
    lines += ["", "![PA](pa.png)", "", "![map](map.png)", ""]
    return "\n".join(lines)


# ---- Table 2 across worlds -------------------------------------------------------------------------


def world_projects(worlds: str, projects: str | None, root: Path) -> list[tuple[str, str]]:
    """The (world, project) pairs of ``--worlds a,b,c``: with ``projects`` ("p,q,r") paired in
    order, each checked to be taught in its world; without, each world's one project under
    ``root``, found by the world its ``project.db`` names. Every refusal is a UsageError naming
    the option, the value and the fix."""
    from sim.world import bundled_worlds

    names = [w.strip() for w in worlds.split(",")]
    known = bundled_worlds()
    if not any(names) or not all(names):
        raise UsageError(f"--worlds={worlds!r}: expected bundled world names separated by commas, e.g. --worlds office,ward,lab")
    for name in names:
        if name not in known:
            raise UsageError(f"--worlds: {name!r} is not a bundled world; choose from {', '.join(known)}, e.g. --worlds office,ward,lab")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise UsageError(f"--worlds={worlds!r}: {', '.join(twice)} named twice; name each world once")
    if projects is not None:
        given = [p.strip() for p in projects.split(",")]
        if len(given) != len(names) or not all(given):
            raise UsageError(
                f"--projects={projects!r}: expected {len(names)} project names, one per world of --worlds ({', '.join(names)}) "
                f"in the same order, e.g. --projects {','.join(n + '3q' for n in names)}"
            )
        for world, project in zip(names, given, strict=True):
            if not (root / validate_project_name(project) / "project.db").is_file():
                raise UsageError(
                    f"--projects: no project {project!r} in {root}; record one with "
                    f"`tng-studio record --project {project} --world {world} --all` and train it"
                )
            stored = _stored_world(root / project)
            if stored != world:
                raise UsageError(
                    f"--projects: project {project!r} was taught in world {stored!r}, not {world!r}; "
                    f"list one project per world in the order of --worlds ({', '.join(names)})"
                )
        return list(zip(names, given, strict=True))
    by_world: dict[str, list[str]] = {}
    for folder in sorted(root.iterdir()) if root.is_dir() else []:
        if (folder / "project.db").is_file():
            try:
                by_world.setdefault(_stored_world(folder), []).append(folder.name)
            except (TngError, sqlite3.DatabaseError):
                continue  # not readable: not a candidate (`tng-studio project check` says why)
    pairs = []
    for world in names:
        found = by_world.get(world, [])
        if len(found) != 1:
            what = (
                f"{len(found)} projects of world {world!r} in {root} ({', '.join(found)})"
                if found
                else f"no project of world {world!r} in {root}"
            )
            raise UsageError(
                f"--worlds: {what}; name one trained project per world with --projects, in the order of --worlds, "
                f"e.g. --projects {','.join(n + '3q' for n in names)}"
            )
        pairs.append((world, found[0]))
    return pairs


def _stored_world(folder: Path) -> str:
    with ProjectStore.open(folder, verify=False) as store:
        return store.world


def run_navigation_worlds(
    pairs: Sequence[tuple[str, str]],
    root: Path,
    experiment: NavigationExperiment,
    quick: bool = False,
    progress: Callable[[str], None] = print,
    episodes: EpisodeRunner | None = None,
) -> tuple[Path, dict[str, Any]]:
    """Table 2 on each (world, project) of ``pairs`` in turn (every ordered pair of each project's
    trajectories; three with ``quick``), each writing its own run folder in its project, then one
    table across the worlds in ``root/runs/navigation-worlds-seed<N>-<time>/``. Every project is
    checked (its trajectories are its world's routes, its models load) before the first episode."""
    for world, project in pairs:
        with ProjectStore.open(root / project) as store:
            from sim.world import load_world

            check_trajectories_are_routes(store, load_world(world))
            NavigationModels.load(store, controller=experiment.controller)  # type: ignore[arg-type]
    runs: list[dict[str, Any]] = []
    pooled: list[tuple[str, EpisodeResult]] = []
    for world, project in pairs:
        with ProjectStore.open(root / project) as store:
            chosen = tuple(experiment.pairs) or tuple(navigation_pairs(store, quick))
            progress(f"== world {world}: project {project}, {len(chosen)} pairs")
            folder, summary, results = _run_navigation(store, replace(experiment, pairs=chosen), progress, None, None, episodes)
        worst = min(results, key=lambda e: e.pa) if results else None
        runs.append(
            {
                "world": world,
                "project": project,
                "run": str(folder),
                "summary": summary,
                "worst_pair": f"{worst.spec.start_route}->{worst.spec.goal_route}" if worst else None,
            }
        )
        pooled += [(world, e) for e in results]
    overall = _navigation_summary([e for _, e in pooled])
    worst_all = min(pooled, key=lambda we: we[1].pa) if pooled else None
    overall["worst_pair"] = f"{worst_all[0]} {worst_all[1].spec.start_route}->{worst_all[1].spec.goal_route}" if worst_all else None
    data = {
        "experiment": "navigation-worlds",
        "seed": experiment.seed,
        "code_version": code_version(),
        "settings": {"experiment": asdict(experiment), "quick": quick},
        "worlds": runs,
        "overall": overall,
    }
    out = root / "runs" / f"navigation-worlds-seed{experiment.seed}-{time.strftime('%Y%m%d-%H%M%S')}"
    out.mkdir(parents=True, exist_ok=False)
    (out / "results.json").write_text(json.dumps(data, indent=1))
    (out / "report.md").write_text(_worlds_report(data))
    return out, data


def worlds_table(data: dict[str, Any]) -> list[str]:
    """The table across worlds, as Markdown rows (the report's and the command's)."""
    rows = [
        "| world | project | pairs reaching the goal | mean PA | worst pair PA | median goal error | take-overs by cause |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in [
        *data["worlds"],
        {"world": "**overall**", "project": "", "summary": data["overall"], "worst_pair": data["overall"]["worst_pair"]},
    ]:
        s = r["summary"]
        error = f"{s['median_goal_error_m']} m" if s["median_goal_error_m"] is not None else "—"
        worst = f"{s['worst_pa']} ({r['worst_pair']})"
        causes = describe_causes(s.get("takeovers", {}))
        rows.append(f"| {r['world']} | {r['project']} | {s['success']} / {s['episodes']} | {s['mean_pa']} | {worst} | {error} | {causes} |")
    return rows


def _worlds_report(data: dict[str, Any]) -> str:
    e = data["settings"]["experiment"]
    lines = [
        f"# Navigation experiment (Table 2) across worlds — seed {data['seed']}, code {data['code_version']}",
        "",
        f"Variation `{e['variation']}`, controller `{e['controller']}`; every ordered pair of each project's trajectories"
        + (" (three per world: --quick)" if data["settings"]["quick"] else "")
        + f". Overall: over all {data['overall']['episodes']} episodes, each pair of each world once "
        f"(paper, office only: mean PA {PAPER_TABLE_2['mean_pa']}, worst {PAPER_TABLE_2['worst_pa']}).",
        "",
        *worlds_table(data),
        "",
        "Each world's own report (PA and distance matrices, episodes, maps):",
        "",
        *[f"- {r['world']}: {r['run']}/report.md" for r in data["worlds"]],
        "",
    ]
    return "\n".join(lines)


def _heatmap(names: list[str], values: dict[tuple[str, str], float], title: str, cell: int = 90) -> np.ndarray:
    n = len(names)
    img = np.full((cell * (n + 1) + 40, cell * (n + 1), 3), 255, np.uint8)
    cv2.putText(img, title, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    top = 40
    for i, name in enumerate(names):
        cv2.putText(img, name, (cell * (i + 1) + 30, top + cell // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, name, (20, top + cell * (i + 1) + cell // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    for i, a in enumerate(names):
        for j, b in enumerate(names):
            x0, y0 = cell * (j + 1), top + cell * (i + 1)
            if (a, b) not in values:
                cv2.rectangle(img, (x0, y0), (x0 + cell - 2, y0 + cell - 2), (225, 225, 225), -1)
                continue
            pa = values[(a, b)]
            k = float(np.clip((pa - 90.0) / 10.0, 0.0, 1.0))  # 90 and below red, 100 green
            color = (int(220 * (1 - k) + 40 * k), int(60 * (1 - k) + 170 * k), 60)
            cv2.rectangle(img, (x0, y0), (x0 + cell - 2, y0 + cell - 2), color, -1)
            cv2.putText(img, f"{pa:.1f}", (x0 + 14, y0 + cell // 2 + 6), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
    return img


class _Traced(Protocol):
    trace: list[tuple[float, float, bool]]


def _episode_map(world: World, episodes: Sequence[_Traced], title: str) -> np.ndarray:
    overlays: list[PathOverlay] = []
    for e in episodes:
        run: list[tuple[float, float]] = []
        human = None
        for x, y, h in e.trace:
            if human is not None and h != human and run:
                overlays.append(PathOverlay(run, (0.85, 0.1, 0.1) if human else (0.1, 0.3, 0.85), 2))
                run = run[-1:]
            run.append((x, y))
            human = h
        if len(run) > 1:
            overlays.append(PathOverlay(run, (0.85, 0.1, 0.1) if human else (0.1, 0.3, 0.85), 2))
    return render_map(world, paths=overlays, title=title)


# ---- Table 1: controllers on loops ----------------------------------------------------------------


@dataclass(frozen=True)
class ControllersExperiment:
    seed: int = 0
    laps: int = 10
    kinds: tuple[str, ...] = ("regression", "detection")
    routes: tuple[str, ...] = ()  # default: every trajectory of the project
    variations: tuple[str, ...] = ("none", "four-weeks-later")


def run_controllers(
    store: ProjectStore, experiment: ControllersExperiment, progress: Callable[[str], None] = print, safety: SafetySettings | None = None
) -> tuple[Path, dict[str, Any]]:
    """Table 1 on ``store``'s trained controllers (a project of the ``loops`` world)."""
    from sim.world import load_world
    from tng_studio.learning.controllers import load_controller
    from tng_studio.learning.encoder import load_encoder
    from tng_studio.navigation.episode import LapResult, run_lap

    safety = safety or SafetySettings()
    encoder = load_encoder()
    size = (int(encoder.input_size[0]), int(encoder.input_size[1]))
    routes = list(experiment.routes) or [t.name for t in store.trajectories()]
    base = load_world(store.world)
    laps: list[LapResult] = []
    for variation in experiment.variations:
        world = apply_variation(base, variation, experiment.seed)
        with Sim(world, SimConfig()) as sim:
            for kind in experiment.kinds:
                for route in routes:
                    t = store.trajectory(route)
                    record = store.current_model(kind, t.id)
                    if record is None:
                        raise NavigationError(f"no {kind} controller for {route}: tng-studio train --project {store.name} --kind {kind}")
                    controller = load_controller(store, record, encoder.id, size)
                    for lap in range(experiment.laps):
                        result = run_lap(sim, encoder, controller, t.route or route, experiment.seed * 1000 + lap, kind, safety)
                        result.variation = variation
                        laps.append(result)
                        progress(
                            f"{variation:16} {kind:10} {route} lap {lap + 1}/{experiment.laps}: PA {result.pa:.1f} "
                            f"({len(result.takeovers)} take-overs, {result.collisions} collision steps)"
                        )
    table: dict[str, dict[str, dict[str, float]]] = {}
    for r in laps:
        cell = table.setdefault(r.route, {}).setdefault(r.controller, {})
        cell.setdefault(r.variation, 0.0)
    for route, by_kind in table.items():
        for kind, cell in by_kind.items():
            for variation in list(cell):
                pas = [x.pa for x in laps if x.route == route and x.controller == kind and x.variation == variation]
                cell[variation] = round(statistics.fmean(pas), 2)
    folder = run_folder(store, "controllers", experiment.seed)
    data = {
        "experiment": "controllers",
        "seed": experiment.seed,
        "code_version": code_version(),
        "project": store.name,
        "world": store.world,
        "settings": {"experiment": asdict(experiment), "safety": safety.to_dict()},
        "table": table,
        "paper": PAPER_TABLE_1,
        "laps": [x.to_dict() for x in laps],
    }
    (folder / "results.json").write_text(json.dumps(data, indent=1))
    (folder / "report.md").write_text(_controllers_report(data, experiment))
    cols = [f"{k[:3]}/{v[:4]}" for k in experiment.kinds for v in experiment.variations]
    values = {(route, f"{k[:3]}/{v[:4]}"): table[route][k][v] for route in table for k in experiment.kinds for v in experiment.variations}
    save_png(
        _heatmap_rect(sorted(table), cols, values, "PA per lap, mean (row: loop, column: controller/variation)"), str(folder / "pa.png")
    )
    save_png(_episode_map(base, laps, "controller laps: blue autonomous, red safety driver"), str(folder / "map.png"))
    return folder, {"table": table}


def _controllers_report(data: dict[str, Any], experiment: ControllersExperiment) -> str:
    v0, v1 = (*experiment.variations, "", "")[:2]
    lines = [
        f"# Controllers experiment (Table 1) — project {data['project']}, seed {data['seed']}, code {data['code_version']}",
        "",
        f"{experiment.laps} lap(s) per loop, controller and condition, each from its own start (seeded): a random place "
        "along the loop on a straight stretch, up to 0.1 m to the side and 5 degrees off the route; "
        f"safety driver {data['settings']['safety']}.",
        "",
        "| loop | controller | PA before | PA after (" + v1 + ") | difference | paper before → after |",
        "|---|---|---|---|---|---|",
    ]
    for route, by_kind in sorted(data["table"].items()):
        for kind, cell in by_kind.items():
            before, after = cell.get(v0), cell.get(v1)
            paper = PAPER_TABLE_1.get(route)
            ref = ""
            if paper:
                b, a = (paper[0], paper[1]) if kind == "regression" else (paper[2], paper[3])
                ref = f"{b} → {a}"
            diff = f"{after - before:+.2f}" if before is not None and after is not None else ""
            lines.append(f"| {route} | {kind} | {before} | {after} | {diff} | {ref} |")
    lines += ["", "![PA](pa.png)", "", "![map](map.png)", ""]
    return "\n".join(lines)


def _heatmap_rect(rows: list[str], cols: list[str], values: dict[tuple[str, str], float], title: str, cell: int = 90) -> np.ndarray:
    img = np.full((cell * (len(rows) + 1) + 40, cell * (len(cols) + 1), 3), 255, np.uint8)
    cv2.putText(img, title, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    top = 40
    for j, c in enumerate(cols):
        cv2.putText(img, c, (cell * (j + 1) + 6, top + cell // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    for i, r in enumerate(rows):
        cv2.putText(img, r, (20, top + cell * (i + 1) + cell // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
        for j, c in enumerate(cols):
            x0, y0 = cell * (j + 1), top + cell * (i + 1)
            pa = values.get((r, c))
            if pa is None:
                continue
            k = float(np.clip((pa - 90.0) / 10.0, 0.0, 1.0))
            color = (int(220 * (1 - k) + 40 * k), int(60 * (1 - k) + 170 * k), 60)
            cv2.rectangle(img, (x0, y0), (x0 + cell - 2, y0 + cell - 2), color, -1)
            cv2.putText(img, f"{pa:.1f}", (x0 + 14, y0 + cell // 2 + 6), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
    return img
