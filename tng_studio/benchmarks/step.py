"""Per-control-step perception cost beside the bare encoder pass, measured in one run:
encoder + the active vertex's controller + the classifier + the recogniser checks of its out-edges
(and, beside it, what the navigator does near an intersection: the next planned edge only).

    python -m tng_studio.benchmarks.step --project demo [--trajectory T5] [-n 200] [--json]

Steps are timed on ``n`` real frames of the vertex's last pass, in driving order, each step followed
by a bare encoder pass on the same frame (the ratio's denominator is their median), so that a change
of load on the shared machine falls on both. A recogniser's
feature gate (place_gate) lets only frames that look like its place go on to keypoint matching, so
the cost varies along the route; the mean, median and 95th percentile are reported, beside the
same steps with keypoints on every frame.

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


def run(project: str, trajectory: str | None = None, n: int = 200) -> dict[str, Any]:
    from tng_studio.learning.controllers import regression_input
    from tng_studio.learning.detection import load_detection
    from tng_studio.learning.encoder import load_encoder
    from tng_studio.learning.models import load_classifier, load_regression
    from tng_studio.learning.people import load_people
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
        reg = store.current_model("regression", t.id)
        cls = store.current_model("classifier")
        rec = store.current_model("recogniser")
        if reg is None or cls is None or (rec is None and out_degree[active] > 0):
            raise TngError(
                f"project {project!r} lacks a trained regression controller for {active}, a classifier or recognisers; train them first"
            )
        head = load_regression(store, reg, encoder.id, size)  # type: ignore[arg-type]
        det = store.current_model("detection", t.id)
        detection = load_detection(store, det, encoder.id, size) if det else None  # type: ignore[arg-type]
        classifier = load_classifier(store, cls, encoder.id, size)  # type: ignore[arg-type]
        people_model = store.current_model("people")
        people = load_people(store, people_model, encoder.id, size) if people_model else None  # type: ignore[arg-type]
        entries = torch.load(store.root / rec.path, weights_only=True)["entries"] if rec else {}
        out = [
            Recogniser.from_dict(e["recogniser"], store.load_image)
            for label, e in entries.items()
            if label.startswith(f"{active}->") and store.edge(t.id, label.split("->")[1]).src == t.id
        ]
        # Real frames in driving order: the trajectory's last pass (the held-out one), evenly sampled.
        passes = [p for p in store.passes(t.id) if p.status == "complete"]
        frames = store.frames(passes[-1].id) if passes else []
        if not frames:
            raise TngError(f"trajectory {active} has no complete pass to replay")
        picked = [frames[int(i)] for i in np.linspace(0, len(frames) - 1, min(n, len(frames)))]
        images = [store.load_image(f.image) for f in picked]

    inputs = str(reg.meta.get("input", "pooled"))

    def encoder_only(image: np.ndarray) -> object:
        return encoder.encode(image[None])  # the maps too: the controller's column features read c5

    def step(image: np.ndarray, gated: bool = True) -> int:
        """One control step's perception; returns how many out-edge checks went on to keypoints."""
        encoded = encoder.encode(image[None])
        features = encoded.pooled
        head.predict(regression_input(encoded, inputs))
        classifier.probabilities(features)
        if people is not None:
            people.detect(encoded)
        keypoints, matched = None, 0
        for r in out:
            if gated and r.screen(features[0]) is not None:
                continue  # the feature gate: unlike the place, no keypoints
            if keypoints is None:
                keypoints = describe(image)
            r.check_features(keypoints)
            matched += 1
        return matched

    def detection_step(image: np.ndarray) -> object:
        """The same step with the vertex's detection controller: the encoder pass gives the maps too."""
        assert detection is not None
        encoded = encoder.encode(image[None])
        detection.act(encoded)
        classifier.probabilities(encoded.pooled)
        if people is not None:
            people.detect(encoded)
        keypoints = None
        for r in out:
            if r.screen(encoded.pooled[0]) is not None:
                continue
            keypoints = keypoints or describe(image)
            r.check_features(keypoints)
        return None

    def navigator_step(image: np.ndarray) -> object:
        # What the navigator does near an intersection: one encoder pass for the controller and g,
        # then the next planned edge's recogniser only (away from it, no recogniser at all).
        encoded = encoder.encode(image[None])
        features = encoded.pooled
        head.predict(regression_input(encoded, inputs))
        classifier.probabilities(features)
        if people is not None:
            people.detect(encoded)
        if not out:
            return None
        return out[0].screen(features[0]) or out[0].check_features(describe(image))

    for image in images[:3]:  # warm up
        step(image, gated=False)

    def timed(fn: Callable[[np.ndarray], object]) -> list[float]:
        times = []
        for image in images:
            t0 = time.perf_counter()
            fn(image)
            times.append((time.perf_counter() - t0) * 1000)
        return times

    def interleaved(fn: Callable[[np.ndarray], object], bare: Callable[[np.ndarray], object]) -> tuple[list[float], list[float]]:
        """Each frame timed through ``fn`` and then through the bare encoder pass, so that a change of
        load on the shared machine falls on both; the bare pass comes second, warm from the step's
        own encoder run (if anything, that flatters the denominator: the ratio errs high)."""
        steps, bares = [], []
        for image in images:
            t0 = time.perf_counter()
            fn(image)
            t1 = time.perf_counter()
            bare(image)
            t2 = time.perf_counter()
            steps.append((t1 - t0) * 1000)
            bares.append((t2 - t1) * 1000)
        return steps, bares

    gated_ms, encoder_ms = interleaved(step, encoder_only)
    first = encoder.encode(images[0][None])
    features, head_input = first.pooled, regression_input(first, inputs)
    ungated_ms = timed(lambda im: step(im, gated=False))
    through = [step(im) for im in images]
    parts = {
        "encoder_ms": statistics.median(encoder_ms),
        "controller_ms": _median_ms(lambda: head.predict(head_input), 100),
        "classifier_ms": _median_ms(lambda: classifier.probabilities(features), 100),
        "people_ms": _median_ms(lambda: people.detect(first), 100) if people is not None else 0.0,
        "gate_ms": _median_ms(lambda: [r.screen(features[0]) for r in out], 100),
        "describe_ms": _median_ms(lambda: describe(images[0]), 100),
        "step_mean_ms": statistics.fmean(gated_ms),
        "step_p50_ms": statistics.median(gated_ms),
        "step_p95_ms": float(np.percentile(gated_ms, 95)),
        "ungated_step_mean_ms": statistics.fmean(ungated_ms),
        "navigator_step_mean_ms": statistics.fmean(timed(navigator_step)),
    }
    if detection is not None:
        detection.reset()
        det_ms, det_encoder_ms = interleaved(detection_step, encoder_only)
        parts["detection_encoder_ms"] = statistics.median(det_encoder_ms)
        parts["encoder_maps_ms"] = statistics.median(timed(lambda im: encoder.encode(im[None])))
        parts["detection_step_mean_ms"] = statistics.fmean(det_ms)
        parts["detection_step_p95_ms"] = float(np.percentile(det_ms, 95))
    return {
        "project": project,
        "active_vertex": active,
        "out_edges": len(out),
        "gated_edges": sum(1 for r in out if r.gate is not None),
        "frames": len(images),
        "encoder": encoder.id,
        **{k: round(v, 3) for k, v in parts.items()},
        "keypoint_frames": round(sum(1 for k in through if k) / len(through), 3),
        # Ratios over the encoder's median (not its mean, which jitter raises): the conservative side.
        "step_over_encoder": round(parts["step_mean_ms"] / parts["encoder_ms"], 2),
        "step_p95_over_encoder": round(parts["step_p95_ms"] / parts["encoder_ms"], 2),
        "ungated_step_over_encoder": round(parts["ungated_step_mean_ms"] / parts["encoder_ms"], 2),
        "navigator_step_over_encoder": round(parts["navigator_step_mean_ms"] / parts["encoder_ms"], 2),
        **(
            {
                # Over the bare pooled pass timed beside these steps (the maps pass costs a little more).
                "detection_step_over_encoder": round(parts["detection_step_mean_ms"] / parts["detection_encoder_ms"], 2),
                "detection_step_p95_over_encoder": round(parts["detection_step_p95_ms"] / parts["detection_encoder_ms"], 2),
            }
            if detection is not None
            else {}
        ),
        "target": "step_over_encoder <= 2.5",
        "vertices": list(names.values()),
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tng_studio.benchmarks.step", description=__doc__.splitlines()[0])
    parser.add_argument("--project", required=True)
    parser.add_argument("--trajectory", default=None)
    parser.add_argument("-n", type=int, default=200, help="frames of the last pass to time (evenly spaced)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    try:
        result = run(args.project, args.trajectory, args.n)
    except TngError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"per-step perception on vertex {result['active_vertex']} ({result['out_edges']} out-edges), {result['encoder']}")
        print(
            f"  {result['frames']} frames of its last pass in driving order; {result['gated_edges']} of the recognisers have a feature gate"
        )
        keys: tuple[str, ...] = ("encoder_ms", "controller_ms", "classifier_ms", "people_ms", "gate_ms", "describe_ms")
        keys += ("step_mean_ms", "step_p50_ms", "step_p95_ms")
        for key in (*keys, "ungated_step_mean_ms", "navigator_step_mean_ms"):
            print(f"  {key[:-3]:>20}: {result[key]:7.2f} ms")
        print(f"  frames whose keypoints were matched (a gate let them through): {100 * result['keypoint_frames']:.0f}%")
        print(
            f"  step (every out-edge checked) / bare encoder: mean {result['step_over_encoder']:.2f} (target <= 2.5), "
            f"p95 {result['step_p95_over_encoder']:.2f}"
        )
        print(f"  without the gates (keypoints on every frame) / bare encoder: {result['ungated_step_over_encoder']:.2f}")
        print(f"  navigator step (next edge only) / bare encoder: {result['navigator_step_over_encoder']:.2f}")
        if "detection_step_over_encoder" in result:
            print(
                f"  with the detection controller (bare encoder {result['detection_encoder_ms']:.2f} ms beside it, "
                f"{result['encoder_maps_ms']:.2f} ms with maps): step / bare encoder: "
                f"mean {result['detection_step_over_encoder']:.2f}, p95 {result['detection_step_p95_over_encoder']:.2f}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
