"""How well the localiser finds and keeps the robot's place, on a project's own recordings.

Each trajectory's last complete pass is held out: the belief is built on the other passes, and the
held-out pass is replayed through it (its recorded features, classifier probabilities and
odometry, in order) from an even belief, once from its start and once from a third of the way
along. Per replay: the metres driven until the estimate is within 1 m of the recorded place, the
median and 90th-percentile error after that, the share of steps the estimate is on another
trajectory, and the milliseconds a step takes.

    tng-studio bench localise --project P [--json]
"""

from __future__ import annotations

import json
import time
from typing import Any

import numpy as np

from tng_studio.navigation.bundle import Memory, NavigationModels, wrapped_gap
from tng_studio.navigation.localiser import Localiser, LocaliserSettings, PlaceIndex


def run(project: str) -> dict[str, Any]:
    from tng_studio.projects import open_project

    models = NavigationModels.load(open_project(project))
    settings = LocaliserSettings()
    held = {v: int(np.unique(m.pass_ids)[-1]) for v, m in models.memory.items()}
    if any(len(np.unique(m.pass_ids)) < 2 for m in models.memory.values()):
        raise SystemExit(f"bench localise: every trajectory of {project!r} needs two complete passes (one is held out)")
    rest = {}
    for v, m in models.memory.items():
        keep = m.pass_ids != held[v]
        rest[v] = Memory(m.features[keep], m.at_m[keep], m.pass_ids[keep], tuple(np.array(m.images)[keep]), m.length_m, m.theta[keep])
    index = PlaceIndex(rest, settings.bin_m)
    replays = []
    for v, m in models.memory.items():
        sel = np.flatnonzero(m.pass_ids == held[v])
        features, at = m.features[sel], m.at_m[sel]
        probs = models.classifier.probabilities(features)
        for start in (0, len(sel) // 3):
            loc = Localiser(index, settings)
            errors: list[float] = []
            found_after: float | None = None
            started = time.perf_counter()
            for k in range(start, len(sel)):
                if k > start:
                    loc.move(float(at[k] - at[k - 1]))
                loc.weigh(features[k], {c: float(p) for c, p in zip(models.classes, probs[k], strict=True)}, 0.1 * k)
                e = loc.estimate()
                err = abs(float(wrapped_gap(e.at_m - at[k], m.length_m))) if e.vertex == v else float("inf")
                if found_after is None and err <= 1.0:
                    found_after = float(at[k] - at[start])
                if found_after is not None:
                    errors.append(err)
            ms = 1000.0 * (time.perf_counter() - started) / max(len(sel) - start, 1)
            finite = np.array([x for x in errors if np.isfinite(x)])
            replays.append(
                {
                    "trajectory": v,
                    "start_m": round(float(at[start]), 1),
                    "found_after_m": None if found_after is None else round(found_after, 2),
                    "median_error_m": round(float(np.median(finite)), 3) if len(finite) else None,
                    "p90_error_m": round(float(np.percentile(finite, 90)), 3) if len(finite) else None,
                    "other_trajectory": round(float(np.mean([not np.isfinite(x) for x in errors])), 3) if errors else None,
                    "ms_per_step": round(ms, 2),
                }
            )
    return {"project": project, "temperature": round(index.temperature, 4), "bins": index.size, "replays": replays}


def format_report(result: dict[str, Any]) -> str:
    lines = [
        f"localiser on {result['project']}: {result['bins']} bins, appearance scale {result['temperature']} (calibrated); "
        "each trajectory's last pass replayed from an even belief",
        f"{'trajectory':10} {'from m':>7} {'found after m':>14} {'median err m':>13} {'p90 err m':>10} {'other traj':>11} {'ms/step':>8}",
    ]
    for r in result["replays"]:
        lines.append(
            f"{r['trajectory']:10} {r['start_m']:7.1f} {r['found_after_m']!s:>14} {r['median_error_m']!s:>13} "
            f"{r['p90_error_m']!s:>10} {r['other_trajectory']!s:>11} {r['ms_per_step']:8.1f}"
        )
    return "\n".join(lines)


def main(args: Any) -> int:
    result = run(args.project)
    print(json.dumps(result, indent=2) if args.json else format_report(result))
    return 0
