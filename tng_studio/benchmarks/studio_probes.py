"""What ``tng-studio bench studio`` measures outside the page: rates and percentiles of event
times, CPU of the studio's threads and of the browser's processes (from ``/proc``), and the server's
own publish and drive times (diagnostics)."""

from __future__ import annotations

import itertools
import math
import os
import threading
import time
from collections.abc import Callable
from typing import Any

# ---- statistics ---------------------------------------------------------------------------


def percentile(values: list[float], q: float) -> float:
    """The ``q``-th percentile (0-100) with linear interpolation; NaN for no values."""
    if not values:
        return math.nan
    s = sorted(values)
    k = (len(s) - 1) * q / 100.0
    lo, hi = math.floor(k), math.ceil(k)
    return s[lo] + (s[hi] - s[lo]) * (k - lo)


def rate_stats(times_ms: list[float], start_ms: float, end_ms: float, window_ms: float = 1000.0) -> dict[str, float]:
    """Frames per second of event times within [start, end): mean, the 5th percentile and minimum of
    sliding ``window_ms`` windows (every 100 ms), and the p50/p95/max interval between events."""
    ts = sorted(t for t in times_ms if start_ms <= t < end_ms)
    span = (end_ms - start_ms) / 1000.0
    windows = []
    w0 = start_ms
    while w0 + window_ms <= end_ms + 1e-6:
        windows.append(sum(1 for t in ts if w0 <= t < w0 + window_ms) * 1000.0 / window_ms)
        w0 += 100.0
    gaps = [b - a for a, b in itertools.pairwise(ts)]
    return {
        "frames": float(len(ts)),
        "fps_mean": len(ts) / span if span > 0 else math.nan,
        "fps_p5_window": percentile(windows, 5),
        "fps_min_window": min(windows) if windows else math.nan,
        "interval_ms_p50": percentile(gaps, 50),
        "interval_ms_p95": percentile(gaps, 95),
        "interval_ms_max": max(gaps) if gaps else math.nan,
    }


def summary_ms(values: list[float]) -> dict[str, float]:
    return {
        "n": float(len(values)),
        "median": percentile(values, 50),
        "p95": percentile(values, 95),
        "max": max(values) if values else math.nan,
        "min": min(values) if values else math.nan,
    }


# ---- process CPU (from /proc; no extra dependency) ----------------------------------------

_TICK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _cpu_ticks(stat_path: str) -> int:
    try:
        with open(stat_path) as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return int(fields[11]) + int(fields[12])  # utime + stime
    except (OSError, IndexError, ValueError):
        return 0


def _descendants(pid: int) -> dict[int, str]:
    """Processes below ``pid`` (the Playwright driver and Chromium) -> a short kind."""
    parents: dict[int, int] = {}
    names: dict[int, str] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                head, tail = f.read().rsplit(")", 1)
            parents[int(entry)] = int(tail.split()[1])
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                cmd = f.read().split(b"\0")
        except (OSError, ValueError, IndexError):
            continue
        # Chromium rewrites its argv into one string: split on spaces.
        words = b" ".join(cmd).decode(errors="replace").split()
        exe = os.path.basename(words[0]) if words else head.split("(", 1)[-1]
        kind = next((w.split("=", 1)[1] for w in words if w.startswith("--type=")), "")
        names[int(entry)] = f"{exe}:{kind}" if kind else exe
    out: dict[int, str] = {}
    frontier = [pid]
    while frontier:
        p = frontier.pop()
        for child, parent in parents.items():
            if parent == p and child not in out:
                out[child] = names.get(child, "?")
                frontier.append(child)
    return out


class CpuMeter:
    """CPU seconds of this process's named threads and of the child processes between two points."""

    def __init__(self) -> None:
        self.threads = {t.native_id: t.name for t in threading.enumerate() if t.native_id is not None}
        self.procs = _descendants(os.getpid())
        self._t0 = time.monotonic()
        self._own0 = _cpu_ticks("/proc/self/stat")
        self._thr0 = {tid: _cpu_ticks(f"/proc/self/task/{tid}/stat") for tid in self.threads}
        self._proc0 = {pid: _cpu_ticks(f"/proc/{pid}/stat") for pid in self.procs}

    def stop(self) -> dict[str, Any]:
        wall = time.monotonic() - self._t0
        pct = lambda ticks: round(100.0 * ticks / _TICK / wall, 1) if wall > 0 else math.nan  # noqa: E731
        threads: dict[str, float] = {}
        for tid, name in self.threads.items():
            key = name if name.startswith(("tng-", "MainThread")) else "viser/other threads"
            threads[key] = threads.get(key, 0.0) + pct(_cpu_ticks(f"/proc/self/task/{tid}/stat") - self._thr0[tid])
        procs: dict[str, float] = {}
        for pid, name in self.procs.items():
            procs[name] = procs.get(name, 0.0) + pct(_cpu_ticks(f"/proc/{pid}/stat") - self._proc0[pid])
        return {
            "wall_s": round(wall, 2),
            "studio_process_pct": pct(_cpu_ticks("/proc/self/stat") - self._own0),
            "studio_threads_pct": {k: round(v, 1) for k, v in sorted(threads.items(), key=lambda kv: -kv[1])},
            "browser_processes_pct": {k: round(v, 1) for k, v in sorted(procs.items(), key=lambda kv: -kv[1]) if v > 0},
            "browser_total_pct": round(sum(procs.values()), 1),
        }


# ---- server-side probes (diagnostics only) -------------------------------------------------


class ServerProbe:
    """Epoch times of display frames published by the sim loop and of drive commands reaching it."""

    def __init__(self, studio: Any) -> None:
        self.frames: list[tuple[float, bool, float, float]] = []  # (epoch s, observed, v, w)
        self.drives: list[float] = []
        self._lock = threading.Lock()
        loop = studio.loop
        original: Callable[..., None] = loop.drive

        def drive(*args: Any, **kwargs: Any) -> None:
            with self._lock:
                self.drives.append(time.time())
            original(*args, **kwargs)

        loop.drive = drive  # instance attribute: the Teach panel's loop.drive(...) lands here
        loop.add_listener(self._on_frame)  # after the live panel's: the image is already set
        self._loop = loop

    def _on_frame(self, frame: Any) -> None:
        c = self._loop.state.command
        with self._lock:
            self.frames.append((time.time(), bool(frame.observed), float(c.v), float(c.w)))

    def published(self, start: float, end: float) -> list[float]:
        with self._lock:
            return [t for t, *_ in self.frames if start <= t < end]

    def first_drive_after(self, t: float) -> float | None:
        with self._lock:
            return next((d for d in self.drives if d >= t), None)

    def first_moving_frame_after(self, t: float) -> float | None:
        with self._lock:
            return next((f[0] for f in self.frames if f[0] >= t and (abs(f[2]) > 1e-3 or abs(f[3]) > 1e-3)), None)
