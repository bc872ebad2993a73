"""The learning benchmarks run from the command line on a taught project and print real figures:
per-step perception beside the bare encoder (benchmarks.step) and feature caching throughput for both
encoder precisions (benchmarks.cache). Speeds are not asserted here (the machine is shared); what is
asserted is that the work measured is the real work: every frame, every copy, the right encoder."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

from tng_studio.learning.encoder import load_encoder
from tng_studio.store import ProjectStore


def bench(module: str, *args: str, projects: Path) -> dict[str, Any]:
    env = {**os.environ, "TNG_PROJECTS": str(projects)}
    done = subprocess.run(
        [sys.executable, "-m", f"tng_studio.benchmarks.{module}", *args, "--json"], env=env, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stdout + done.stderr
    return json.loads(done.stdout)  # type: ignore[no-any-return]


def test_bench_cache_encodes_every_frame_three_times_with_both_encoders(taught_loops: tuple[Path, str]) -> None:
    projects, name = taught_loops
    root = projects / name
    before = sorted(p.relative_to(root) for p in (root / "cache").rglob("*"))
    result = bench("cache", "--project", name, "--passes", "1", projects=projects)
    with ProjectStore.open(root) as store:
        first = next(p for p in store.passes() if p.status == "complete")
        frames = len(store.frames(first.id))
    assert result["passes"] == [first.id] and result["frames"] == frames
    int8 = load_encoder("onnx", precision="int8")  # int8 where its graph follows float32 on this CPU
    assert result["int8"]["encoder"] == int8.id and result["int8"]["int8_refusal"] == int8.int8_refusal
    assert result["fp32"]["encoder"] == "efficientnet-lite0-imagenet@120x160"
    for precision in ("int8", "fp32"):
        r = result[precision]
        assert r["images"] == 3 * frames and r["seconds"] > 0
        assert r["caching_over_bare"] > 0, r  # a figure, not a speed check (timed tests are noise here)
    assert result["int8_over_fp32"] > 0
    assert sorted(p.relative_to(root) for p in (root / "cache").rglob("*")) == before, "the benchmark wrote into the project"


def test_bench_step_times_a_vertex_on_its_recorded_frames(taught_loops: tuple[Path, str]) -> None:
    projects, name = taught_loops
    result = bench("step", "--project", name, "--trajectory", "L1", "-n", "60", projects=projects)
    assert result["active_vertex"] == "L1" and result["out_edges"] == 0 and result["frames"] == 60
    assert result["encoder"] == load_encoder().id  # the default: int8 where its graph follows float32 on this CPU
    # Times are figures, not assertions: the step is the encoder pass plus a head's worth of work, so
    # on a busy machine the two medians can come out in either order (seen with two busy processes).
    assert result["encoder_ms"] > 0 and 0 < result["step_p50_ms"] <= result["step_p95_ms"]
    assert result["controller_ms"] > 0 and result["classifier_ms"] > 0
    assert result["keypoint_frames"] == 0.0  # no out-edge: no recogniser to check


def test_bench_step_says_what_is_missing(tmp_path: Path) -> None:
    env = {**os.environ, "TNG_PROJECTS": str(tmp_path)}
    command = [sys.executable, "-m", "tng_studio.benchmarks.step", "--project", "absent"]
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 1 and "absent" in done.stderr and "Traceback" not in done.stderr
