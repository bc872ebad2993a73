"""How closely the int8 graphs follow float32 on this CPU, and which of them run here.

Each int8 graph is compared with its float32 graph on real inputs, as the checks that decide what
runs compare them (:mod:`tng_studio.learning.int8_check`): the encoder's pooled-feature cosine on
the calibration renders; with ``--project``, the regression controllers' output error (v and ω) on
the pooled features of those renders, and the detectors' best-box IoU on the frames their model
files keep. Each line says int8 or float32: what drives on this machine.

    tng-studio bench int8 [--project P] [--json]
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict
from typing import Any

from tng_studio.learning.int8_check import Agreement, cpu_kind, onnxruntime_version


def _row(agreement: Agreement | None, runs: str, refusal: str | None) -> dict[str, Any]:
    return {"runs": runs, "refusal": refusal, **(asdict(agreement) if agreement is not None else {})}


def run(project: str | None = None) -> dict[str, Any]:
    from tng_studio.learning import encoder_int8
    from tng_studio.learning.encoder import OnnxEncoder, default_cache_dir, default_weights_path, onnx_cache_path

    started = time.perf_counter()
    encoder = OnnxEncoder.load(precision="int8")
    fp32_path = onnx_cache_path(default_cache_dir(), default_weights_path(), encoder.input_size)
    q_path = encoder_int8.int8_cache_path(fp32_path)
    # Measured again now, not read from the saved verdict: this is the benchmark.
    enc = encoder_int8.check_int8(fp32_path, q_path, encoder.input_size)
    result: dict[str, Any] = {
        "cpu": cpu_kind(),
        "onnxruntime": onnxruntime_version(),
        "encoder": _row(enc, encoder.precision, encoder.int8_refusal),
        "regression": {},
        "detection": {},
    }
    if project is not None:
        from tng_studio.learning.detection import load_detection
        from tng_studio.learning.models import load_regression
        from tng_studio.projects import open_project

        with open_project(project) as store:
            names = {t.id: t.name for t in store.trajectories()}
            for record in store.models():
                label = f"{record.id} {names.get(record.trajectory_id or -1, '')}".strip()
                if record.kind == "regression":
                    head = load_regression(store, record, encoder.id, encoder.input_size)
                    runtime = head.runtime
                    if runtime is not None:
                        result["regression"][label] = _row(getattr(runtime, "agreement", None), runtime.precision, runtime.int8_refusal)
                elif record.kind == "detection":
                    controller = load_detection(store, record, encoder.id, encoder.input_size)
                    det = controller.detector.runtime
                    if det is not None:
                        agreement = det.agreement
                        if agreement is not None and det.check_feeds:
                            from tng_studio.learning.onnx_detector import OnnxDetector, check_int8, inference_graph

                            fp32 = OnnxDetector(inference_graph(controller.detector), det.anchors_per_position, "fp32")
                            graph = det.graph if det.precision == "int8" else None
                            if graph is not None:
                                agreement = check_int8(controller.detector, fp32, det, det.check_feeds)
                        result["detection"][label] = _row(agreement, det.precision, det.int8_refusal)
    result["seconds"] = round(time.perf_counter() - started, 1)
    return result


# The quantizer's levers for saturating kernels (onnxruntime's quantization guide), each built and
# compared with float32 on the running CPU by ``--levers``: format, weight type, 7-bit weights, per-channel weights, and
# the first convolution (the image, spread over the whole 8-bit range) left in float32.
LEVERS: dict[str, dict[str, Any]] = {
    "QOperator u8s8 per-channel (the build)": {"format": "QOperator", "weight": "QInt8"},
    "QOperator u8u8 per-channel": {"format": "QOperator", "weight": "QUInt8"},
    "QDQ u8s8 per-channel": {"format": "QDQ", "weight": "QInt8"},
    "QDQ u8u8 per-channel (not fused: float kernels)": {"format": "QDQ", "weight": "QUInt8"},
    "QOperator u8s8 per-channel, reduce_range": {"format": "QOperator", "weight": "QInt8", "reduce_range": True},
    "QOperator u8s8 per-tensor": {"format": "QOperator", "weight": "QInt8", "per_channel": False},
    "QOperator s8s8 per-channel": {"format": "QOperator", "weight": "QInt8", "activation": "QInt8"},
    "QOperator u8s8 per-channel, stem conv float": {"format": "QOperator", "weight": "QInt8", "skip": ("_conv_stem",)},
    "QOperator u8s8 per-channel, reduce_range, stem conv float": {
        "format": "QOperator",
        "weight": "QInt8",
        "reduce_range": True,
        "skip": ("_conv_stem",),
    },
    "QOperator u8s8 per-channel, stem and depthwise convs float": {
        "format": "QOperator",
        "weight": "QInt8",
        "skip": ("_conv_stem", "_depthwise_conv"),
    },
    "QOperator u8s8 per-channel, stem and expansion convs float": {
        "format": "QOperator",
        "weight": "QInt8",
        "skip": ("_conv_stem", "_expand_conv"),
    },
}


def levers() -> dict[str, Any]:
    """Build the encoder with each of :data:`LEVERS` and measure it against float32 on this CPU, on
    140 renders the calibration never saw (other places along every route, plain and varied)."""
    import tempfile
    from pathlib import Path

    import numpy as np
    import onnx
    import onnxruntime as ort
    from onnxruntime.quantization import QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    from sim.bullet import BulletScene
    from sim.geometry import Polyline
    from sim.robot import CameraSpec
    from sim.variations import apply_variation
    from sim.world import load_world
    from tng_studio.learning import encoder_int8
    from tng_studio.learning.encoder import OnnxEncoder, ort_session, preprocess
    from tng_studio.learning.int8_check import cosines

    fp32 = OnnxEncoder.load(precision="fp32")
    assert fp32.path is not None
    images = []
    for name, variation in (("office", "none"), ("office", "evening"), ("loops", "four-weeks-later")):
        world = apply_variation(load_world(name), variation, seed=3)
        scene = BulletScene(world, CameraSpec(width=160, height=120), tile=2.0)
        try:
            for route in world.routes:
                line = Polyline.of(route.waypoints, route.closed)
                images += [scene.render(line.pose_at(float(s))) for s in np.linspace(0.37, line.length, 10, endpoint=False)]
        finally:
            scene.close()
    x_eval = np.stack(images)
    reference = fp32.encode(x_eval)
    calibration = preprocess(encoder_int8.calibration_images(), fp32.input_size)

    def ms_per_image(enc: OnnxEncoder) -> float:
        one = x_eval[:1]
        enc.encode(one)
        t = time.perf_counter()
        for _ in range(20):
            enc.encode(one)
        return (time.perf_counter() - t) / 20 * 1e3

    rows: dict[str, Any] = {"float32 (the reference)": {"mean": 1.0, "worst": 1.0, "c4_rel": 0.0, "ms": ms_per_image(fp32)}}
    with tempfile.TemporaryDirectory(prefix="tng-levers-") as work, encoder_int8.QuietQuantizer("exceeds the range of a int32"):
        prepared = Path(work) / "prepared.onnx"
        quant_pre_process(str(fp32.path), str(prepared), skip_symbolic_shape=True)
        convs = [n.name for n in onnx.load(str(prepared)).graph.node if n.op_type == "Conv"]
        for i, (label, lever) in enumerate(LEVERS.items()):
            out = Path(work) / f"{i}.onnx"
            quantize_static(
                str(prepared),
                str(out),
                encoder_int8.calibration_reader(calibration),
                quant_format=getattr(QuantFormat, lever["format"]),
                per_channel=lever.get("per_channel", True),
                reduce_range=lever.get("reduce_range", False),
                activation_type=getattr(QuantType, lever.get("activation", "QUInt8")),
                weight_type=getattr(QuantType, lever["weight"]),
                nodes_to_exclude=[c for c in convs if any(part in c for part in lever.get("skip", ()))] or None,
            )
            enc = OnnxEncoder(ort_session(ort, out), fp32.input_size, 16, out, "int8")
            got = enc.encode(x_eval)
            cos = cosines(got.pooled, reference.pooled)
            c4 = float(np.abs(got.c4 - reference.c4).mean() / np.abs(reference.c4).mean())
            rows[label] = {"mean": float(cos.mean()), "worst": float(cos.min()), "c4_rel": c4, "ms": ms_per_image(enc)}
    load = os.getloadavg()[0]
    return {"cpu": cpu_kind(), "onnxruntime": onnxruntime_version(), "images": len(x_eval), "load_avg_1min": load, "levers": rows}


def format_levers(result: dict[str, Any]) -> str:
    lines = [
        f"encoder int8 levers against float32 on {result['cpu']} (onnxruntime {result['onnxruntime']}), {result['images']} renders, "
        f"load average {result['load_avg_1min']:.1f} (milliseconds are comparable within one run only)"
    ]
    lines.append(f"  {'build':60} {'cos mean':>8} {'worst':>6} {'c4 err':>7} {'ms/img':>7}")
    for label, r in result["levers"].items():
        lines.append(f"  {label:60} {r['mean']:8.4f} {r['worst']:6.3f} {r['c4_rel']:7.1%} {r['ms']:7.2f}")
    return "\n".join(lines)


def _line(name: str, row: dict[str, Any]) -> str:
    if "mean" not in row:
        return f"  {name:34} runs {row['runs']:4}  (no int8 check on record: trained before checks existed)"
    side = ">=" if row["higher_is_better"] else "<="
    verdict = "within" if (row["runs"] == "int8") else "refused"
    return (
        f"  {name:34} mean {row['mean']:.4f}  worst {row['worst']:.4f}  (bound {side} {row['bound_mean']:g} / {row['bound_worst']:g}, "
        f"{row['n']} inputs)  runs {row['runs']:4} [{verdict}]"
    )


def format_report(result: dict[str, Any]) -> str:
    lines = [f"int8 against float32 on {result['cpu']} (onnxruntime {result['onnxruntime']}), {result['seconds']} s"]
    lines.append(_line("encoder: pooled cosine", result["encoder"]))
    for label, row in result["regression"].items():
        lines.append(_line(f"regression {label}: output error", row))
    for label, row in result["detection"].items():
        lines.append(_line(f"detection {label}: best-box IoU", row))
    refusals = [row["refusal"] for group in ("encoder",) for row in [result[group]] if row.get("refusal")]
    refusals += [row["refusal"] for group in ("regression", "detection") for row in result[group].values() if row.get("refusal")]
    lines += [f"  note: {r}" for r in refusals]
    return "\n".join(lines)


def main(args: Any) -> int:
    if args.levers:
        lev = levers()
        print(json.dumps(lev, indent=2) if args.json else format_levers(lev))
        return 0
    result = run(args.project)
    print(json.dumps(result, indent=2) if args.json else format_report(result))
    return 0
