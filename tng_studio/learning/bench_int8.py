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
    result = run(args.project)
    print(json.dumps(result, indent=2) if args.json else format_report(result))
    return 0
