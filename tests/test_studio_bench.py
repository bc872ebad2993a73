"""The real-browser studio benchmark (``tng-studio bench studio``) runs end to end and produces
real figures: frames counted in the page while a pass is recorded through it, and a latency sample
per trial for the key and the button. No timing thresholds: this is a shared machine.

The run here hides the 3D view (``hide_3d``): with it shown, software WebGL keeps the page's main
thread blocked most of the time (what the benchmark itself reports), and a run takes minutes on a
busy machine. The measuring machinery (page monitor, pass recording, key and button trials,
server probes, the report) is the same; ``tng-studio bench studio`` measures the page as served."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import pytest

from tng_studio.benchmarks import studio as bench_studio
from tng_studio.cli import build_parser


def test_the_cli_runs_the_studio_benchmark() -> None:
    args = build_parser().parse_args(["bench", "studio", "--seconds", "5", "--json"])
    assert (args.seconds, args.trials, args.json) == (5.0, 10, True)
    assert callable(args.func)


@pytest.mark.browser
def test_bench_studio_measures_camera_fps_and_drive_latency_in_the_browser() -> None:
    if not os.path.exists(bench_studio.CHROMIUM):
        pytest.fail(f"{bench_studio.CHROMIUM} is missing: install it with `apt-get install -y chromium` (make test does)")
    # As a user runs it: its own process (its own Playwright, apart from the suite's browser).
    command = [sys.executable, "-m", "tng_studio", "bench", "studio", "--seconds", "2", "--trials", "2", "--hide-3d", "--json"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=1800)
    assert done.returncode == 0, done.stderr[-3000:]
    r = json.loads(done.stdout)
    assert r["hide_3d"] is True

    cam = r["camera"]
    assert cam["displayed"]["frames"] >= 1 and cam["displayed"]["fps_mean"] > 0, cam["displayed"]
    assert cam["received"]["frames"] >= cam["displayed"]["frames"] - 1  # a displayed frame was received first
    assert cam["published_by_server"]["fps_mean"] > 0

    for kind in ("key", "button"):
        lat = r["latency"][kind]
        samples = lat["samples_ms"]
        assert len(samples) == 2, f"{kind}: {lat['trials']}"  # every press was followed by motion in the page
        assert all(math.isfinite(x) and x > 0 for x in samples), samples
        s = lat["summary"]
        assert s["n"] == len(samples) and s["min"] <= s["median"] <= s["p95"] <= s["max"]

    assert "Pass saved" in r["pass_saved"]  # the pass recorded through the page was stopped and saved
    assert r["machine"]["cpus"] >= 1 and len(r["machine"]["loadavg_before"]) == 3
