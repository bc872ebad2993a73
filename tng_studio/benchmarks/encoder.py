"""The shared encoder's backends timed against each other: eager PyTorch, ONNX Runtime in float32
and the int8 network, at batch 1 and batch 32 on 120×160 images.

    python -m tng_studio.benchmarks.encoder [--json] [-n 200] [--cache-dir DIR]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tng_studio.learning.encoder import DEFAULT_INPUT_SIZE, ENCODER_THREADS, EncoderError, OnnxEncoder, TorchEncoder


def _median_seconds(fn: Callable[[], object], n: int, warmup: int = 5) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def benchmark(n: int = 200, cache_dir: Path | None = None) -> dict[str, Any]:
    """Time both backends (and the int8 network) in one run on 120×160 images: the median per-image time of ``encode`` (maps
    included, preprocessing included — it is a cast at the native size) at batch 1 over ``n`` calls, in
    milliseconds, and throughput at batch 32 in images per second (median over ``max(n // 10, 5)`` calls).
    Thread budget: :data:`ENCODER_THREADS` for both."""
    rng = np.random.default_rng(0)
    h, w = DEFAULT_INPUT_SIZE
    one = rng.integers(0, 256, (1, h, w, 3), dtype=np.uint8)
    batch = rng.integers(0, 256, (32, h, w, 3), dtype=np.uint8)
    onnx_enc = OnnxEncoder.load(cache_dir=cache_dir)
    int8_enc = OnnxEncoder.load(cache_dir=cache_dir, precision="int8")
    torch_enc = TorchEncoder.load()
    n_batch = max(n // 10, 5)
    # The load average says whether the cores were shared while timing: eager torch's OpenMP threads
    # busy-wait at every barrier and slow down ~5x when another process holds a core, unless
    # OMP_WAIT_POLICY=PASSIVE was set before torch was imported (it cannot be changed afterwards).
    result: dict[str, Any] = {
        "input_size": [h, w],
        "threads": ENCODER_THREADS,
        "n": n,
        "load_avg_1min": os.getloadavg()[0],
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", ""),
    }
    result["onnx_ms_batch1"] = 1e3 * _median_seconds(lambda: onnx_enc.encode(one), n)
    result["int8_ms_batch1"] = 1e3 * _median_seconds(lambda: int8_enc.encode(one), n)
    result["torch_ms_batch1"] = 1e3 * _median_seconds(lambda: torch_enc.encode(one), n)
    result["onnx_images_per_s_batch32"] = 32 / _median_seconds(lambda: onnx_enc.encode(batch), n_batch, warmup=2)
    result["int8_images_per_s_batch32"] = 32 / _median_seconds(lambda: int8_enc.encode(batch), n_batch, warmup=2)
    result["torch_images_per_s_batch32"] = 32 / _median_seconds(lambda: torch_enc.encode(batch), n_batch, warmup=2)
    result["torch_over_onnx_batch1"] = result["torch_ms_batch1"] / result["onnx_ms_batch1"]
    result["onnx_over_int8_batch1"] = result["onnx_ms_batch1"] / result["int8_ms_batch1"]
    return result


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m tng_studio.benchmarks.encoder [--json] [-n 200]``."""
    description = __doc__.splitlines()[0] if __doc__ else None
    parser = argparse.ArgumentParser(prog="python -m tng_studio.benchmarks.encoder", description=description)
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("-n", type=int, default=200, help="timed calls at batch 1 (default 200)")
    parser.add_argument("--cache-dir", type=Path, default=None, help="ONNX cache directory (default $XDG_CACHE_HOME/tng-studio)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    try:
        figures = benchmark(args.n, args.cache_dir)
    except EncoderError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(figures, indent=2))
    else:
        print(
            f"encoder EfficientNet-Lite0 at {figures['input_size'][0]}x{figures['input_size'][1]}, {figures['threads']} threads, "
            f"load average {figures['load_avg_1min']:.1f} before timing, OMP_WAIT_POLICY={figures['omp_wait_policy'] or '(unset)'}"
        )
        print(f"  int8   batch 1 : {figures['int8_ms_batch1']:7.2f} ms/image  (float32 onnx: {figures['onnx_over_int8_batch1']:.2f}x this)")
        print(f"  onnx   batch 1 : {figures['onnx_ms_batch1']:7.2f} ms/image")
        print(f"  torch  batch 1 : {figures['torch_ms_batch1']:7.2f} ms/image  ({figures['torch_over_onnx_batch1']:.2f}x onnx)")
        print(f"  int8   batch 32: {figures['int8_images_per_s_batch32']:7.0f} images/s")
        print(f"  onnx   batch 32: {figures['onnx_images_per_s_batch32']:7.0f} images/s")
        print(f"  torch  batch 32: {figures['torch_images_per_s_batch32']:7.0f} images/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
