"""Per-control-step perception cost beside the bare encoder pass, measured in one run:
encoder + the active vertex's controller + the classifier + the recogniser checks of its out-edges
(and, beside it, what the navigator does near an intersection: the next planned edge only).

    python -m tng_studio.learning.bench_step --project demo [--trajectory T5] [--json]

The project needs trained regression controllers, a classifier and recognisers
(``tng-studio train --project demo``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import cv2
import numpy as np
import torch

from tng_studio.errors import TngError


def _median_ms(fn: Callable[[], object], n: int) -> float:
    for _ in range(3):
        fn()
    times = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t) * 1000)
    return statistics.median(times)


def run(project: str, trajectory: str | None = None, n: int = 100) -> dict[str, Any]:
    from tng_studio.learning.encoder import load_encoder
    from tng_studio.learning.models import load_classifier, load_regression
    from tng_studio.learning.recogniser import Recogniser, describe
    from tng_studio.projects import open_project

    with open_project(project) as store:
        encoder = load_encoder()
        size = tuple(encoder.input_size)
        trajectories = store.trajectories()
        names = {t.id: t.name for t in trajectories}
        # The busiest vertex by default: the one with the most out-edges.
        out_degree = {t.name: sum(1 for e in store.edges() if e.src == t.id) for t in trajectories}
        active = trajectory or max(out_degree, key=lambda k: out_degree[k])
        t = store.trajectory(active)
        regs = [m for m in store.models("regression") if m.trajectory_id == t.id]
        clss = store.models("classifier")
        recs = store.models("recogniser")
        if not (regs and clss and recs):
            raise TngError(
                f"project {project!r} lacks a trained regression controller for {active}, a classifier or recognisers; train them first"
            )
        head = load_regression(store, regs[-1], encoder.id, size)  # type: ignore[arg-type]
        classifier = load_classifier(store, clss[-1], encoder.id, size)  # type: ignore[arg-type]
        entries = torch.load(store.root / recs[-1].path, weights_only=True)["entries"]
        out = [
            Recogniser.from_dict(e["recogniser"], store.load_image)
            for label, e in entries.items()
            if label.startswith(f"{active}->") and store.edge(t.id, label.split("->")[1]).src == t.id
        ]
        frame = store.trajectory_frames(t.id)[len(store.trajectory_frames(t.id)) // 2]
        image = store.load_image(frame.image)
    batch = image[None]

    def encoder_only() -> object:
        return encoder.encode_pooled(batch)

    def full_step() -> object:
        features = encoder.encode_pooled(batch)
        head.predict(features)
        classifier.probabilities(features)
        # Recognisers are calibrated on stored JPEG frames: live frames are round-tripped first.
        _, data = cv2.imencode(".jpg", image[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])
        as_stored = np.asarray(cv2.imdecode(data, cv2.IMREAD_COLOR))[:, :, ::-1]
        query = describe(np.ascontiguousarray(as_stored))
        return [r.check_features(query) for r in out]

    def navigator_step() -> object:
        # What the navigator does near an intersection: one encoder pass for the controller and g,
        # then the next planned edge's recogniser only (away from it, no keypoints at all).
        features = encoder.encode_pooled(batch)
        head.predict(features)
        classifier.probabilities(features)
        return out[0].check_features(describe(image)) if out else None

    features = encoder.encode_pooled(batch)
    parts = {
        "encoder_ms": _median_ms(encoder_only, n),
        "controller_ms": _median_ms(lambda: head.predict(features), n),
        "classifier_ms": _median_ms(lambda: classifier.probabilities(features), n),
        "describe_ms": _median_ms(lambda: describe(image), n),
        "checks_ms": _median_ms(lambda: [r.check_features(describe(image)) for r in out], n) - _median_ms(lambda: describe(image), n),
        "step_ms": _median_ms(full_step, n),
        "navigator_step_ms": _median_ms(navigator_step, n),
    }
    return {
        "project": project,
        "active_vertex": active,
        "out_edges": len(out),
        "encoder": encoder.id,
        **{k: round(v, 3) for k, v in parts.items()},
        "step_over_encoder": round(parts["step_ms"] / parts["encoder_ms"], 2),
        "navigator_step_over_encoder": round(parts["navigator_step_ms"] / parts["encoder_ms"], 2),
        "target": "step_over_encoder <= 2.5",
        "vertices": list(names.values()),
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tng_studio.learning.bench_step", description=__doc__.splitlines()[0])
    parser.add_argument("--project", required=True)
    parser.add_argument("--trajectory", default=None)
    parser.add_argument("-n", type=int, default=100)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    result = run(args.project, args.trajectory, args.n)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"per-step perception on vertex {result['active_vertex']} ({result['out_edges']} out-edges), {result['encoder']}")
        for key in ("encoder_ms", "controller_ms", "classifier_ms", "describe_ms", "checks_ms", "step_ms", "navigator_step_ms"):
            print(f"  {key[:-3]:>14}: {result[key]:7.2f} ms")
        print(f"  step (all out-edges) / bare encoder: {result['step_over_encoder']:.2f} (target <= 2.5)")
        print(f"  navigator step (next edge only) / bare encoder: {result['navigator_step_over_encoder']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
