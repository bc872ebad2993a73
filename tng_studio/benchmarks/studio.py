"""Studio benchmark in a real browser: the camera stream's frame rate as the page displays it while
a pass is being recorded, and drive-command-to-motion latency from a key press or a button press in
the page until the page shows the robot moving.

    tng-studio bench studio [--seconds 20] [--trials 10] [--json] [--hide-3d]

Targets: camera >= 20 fps and drive-to-motion latency <= 150 ms, in a real browser.

Its figures on this project's machine are in docs/results/performance.md (the studio in a browser);
the runs that led to them, and what each change bought, are in CHANGELOG.md.

How it measures
---------------
A studio starts on a free 127.0.0.1 port with a fresh temporary project (office world, the robot
at the ``lobby`` start, facing down a 25 m corridor). Debian's ``/usr/bin/chromium`` is launched
headless through Playwright (never ``playwright install``) with a fresh ``--user-data-dir`` and the
page is used as a person would: type a trajectory name, click **Start pass**, drive, click **Stop
pass**. Everything timed is timed *in the page*, on ``performance.now()``:

- a ``MutationObserver`` sees each new ``src`` of the camera ``<img>`` (a frame *received*);
- a ``requestAnimationFrame`` loop counts a frame *displayed* when the ``<img>`` has a new,
  loaded source at an animation frame (the frame about to be painted shows it); it also draws the
  image into a canvas and counts the pixels that changed (any channel by more than
  ``PIXEL_DELTA``) against the previous displayed frame and against a reference taken at rest;
- a trial's press time is the ``timeStamp`` of the ``keydown`` (key ``i``) or the ``pointerdown``
  on **Forward i**, caught in the page's capture phase; its motion time is the first displayed
  frame after it whose image differs from the at-rest reference in at least ``MOTION_PIXELS``
  pixels (the robot is still when no displayed frame changed for ``STILL_MS`` and at least 3
  animation frames; each trial starts from still, at a varied phase of the 10 Hz loop). The pose numbers
  in the status line (``#tng-status``, refreshed at 5 Hz) changing are timed too, as a second,
  coarser on-page indication.

The camera rate is measured while the mouse holds **Left j** (turning in place: every display
frame is a different view, and the robot stays in the corridor however long the run). The rate is
reported as the mean over the window and as the 5th percentile of 1 s sliding windows; intervals
between displayed frames as p50/p95.

Diagnostics, to say where the time goes when a target is missed (they do not enter the figures
above): the server's publish times of each display frame and of each drive command reaching
``SimLoop.drive`` (epoch clock; the page's ``performance.timeOrigin + performance.now()`` is on the
same clock, to about a millisecond), the frames produced per second, the CPU of the studio's threads
and of Chromium's processes over the camera window, the rate of animation frames in the page, and the
load average (this is a shared 2-core machine: other work on it shows in the figures).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tng_studio.benchmarks.studio_page import CANVAS_JS, MONITOR_JS
from tng_studio.benchmarks.studio_probes import CpuMeter, ServerProbe, percentile, rate_stats, summary_ms
from tng_studio.studio.browser import CHROMIUM, CHROMIUM_ARGS  # Debian's package; never `playwright install`

VIEWPORT_W, VIEWPORT_H = 1200, 850  # as the browser tests
TARGET_FPS = 20.0
TARGET_LATENCY_MS = 150.0
PIXEL_DELTA = 16  # a pixel changed when a channel differs by more than this (JPEG noise is below)
MOTION_PIXELS = 500  # changed pixels (of 320x240) that count as "the robot moved": the first frame
# after a forward command (9 mm moved) changes about 1,800; a frame at rest changes none (the robot
# settling just after a reset: about 260)
IDLE_S = 3.0  # the page at rest, before recording
STILL_MS = 600.0  # no changing displayed frame for this long: the robot stands still
MOTION_TIMEOUT_MS = 10000.0  # a trial without motion shown by then counts as missed
TRAJECTORY = "bench"

# ---- the benchmark -------------------------------------------------------------------------


def run(
    seconds: float = 20.0,
    trials: int = 10,
    log: Callable[[str], None] | None = None,
    prepare: Callable[[Any], None] | None = None,
    hide_3d: bool = False,
) -> dict[str, Any]:
    """Start a studio and Chromium, record a pass through the page, measure; always stops both.

    ``seconds``: the camera window; ``trials``: latency trials per input (key, button); ``log``:
    progress lines; ``prepare(studio)``: called before the page opens (diagnostic experiments);
    ``hide_3d``: a diagnostic run with the 3D view hidden (``display: none`` through the studio's
    GUI, so viser stops rendering it), to see what the 3D view costs the page."""
    from playwright.sync_api import sync_playwright

    from tng_studio.studio import Studio, StudioConfig

    say = log or (lambda _m: None)
    if not os.path.exists(CHROMIUM):
        raise RuntimeError(f"{CHROMIUM} is missing: install it with `apt-get install -y chromium`")
    tmp = Path(tempfile.mkdtemp(prefix="tng-bench-studio-"))
    load_before = os.getloadavg()
    studio = None
    try:
        t0 = time.monotonic()
        studio = Studio.start(StudioConfig(root=tmp / "project", host="127.0.0.1", port=0))
        studio_start_s = time.monotonic() - t0
        probe = ServerProbe(studio)
        if hide_3d:
            studio.server.gui.add_html("<style>canvas { display: none !important; }</style>")
        if prepare is not None:
            prepare(studio)
        say(f"studio at {studio.url} (started in {studio_start_s:.1f} s)")
        with sync_playwright() as pw:
            context = pw.chromium.launch_persistent_context(
                str(tmp / "chromium-profile"),
                executable_path=CHROMIUM,
                args=list(CHROMIUM_ARGS),
                headless=True,
                viewport={"width": VIEWPORT_W, "height": VIEWPORT_H},
            )
            try:
                result = _measure(context, studio, probe, seconds, trials, say)
            finally:
                context.close()
        result["studio_start_s"] = round(studio_start_s, 2)
    finally:
        if studio is not None:
            studio.close()
        shutil.rmtree(tmp, ignore_errors=True)
    load_after = os.getloadavg()
    result["machine"] = {
        "cpus": os.cpu_count(),
        "loadavg_before": [round(x, 2) for x in load_before],
        "loadavg_after": [round(x, 2) for x in load_after],
        "note": "a shared 2-core machine: other work on it shows in these figures",
    }
    result["hide_3d"] = hide_3d
    result["targets"] = {"camera_fps_min": TARGET_FPS, "latency_ms_max": TARGET_LATENCY_MS}
    cam = result["camera"]["displayed"]
    result["meets"] = {
        "camera_fps": bool(cam["fps_mean"] >= TARGET_FPS),
        "camera_fps_p5_window": bool(cam["fps_p5_window"] >= TARGET_FPS),
        "latency_key_median": bool(result["latency"]["key"]["summary"]["median"] <= TARGET_LATENCY_MS),
        "latency_button_median": bool(result["latency"]["button"]["summary"]["median"] <= TARGET_LATENCY_MS),
        "latency_key_p95": bool(result["latency"]["key"]["summary"]["p95"] <= TARGET_LATENCY_MS),
        "latency_button_p95": bool(result["latency"]["button"]["summary"]["p95"] <= TARGET_LATENCY_MS),
    }
    return result


def _measure(context: Any, studio: Any, probe: ServerProbe, seconds: float, trials: int, say: Callable[[str], None]) -> dict[str, Any]:
    page = context.pages[0] if context.pages else context.new_page()
    page.set_default_timeout(120_000)  # a starved page (software WebGL on a busy machine) is slow, not broken
    t0 = time.monotonic()
    page.goto(studio.url)
    forward = page.get_by_role("button", name="Forward i", exact=True)
    forward.wait_for(timeout=60_000)
    page_ready_s = time.monotonic() - t0
    # The "Software WebGL rendering detected" notice (top left) covers none of the controls used here.
    page.evaluate(MONITOR_JS, [PIXEL_DELTA, MOTION_PIXELS])
    page.wait_for_function("window.__tngBench.frames(0).shown.length > 0", timeout=60_000)
    say(f"page ready in {page_ready_s:.1f} s")

    # The page at rest (robot standing, nothing recorded): what the page costs when nothing moves.
    idle = _page_window(page, IDLE_S)
    say(f"idle page: {idle['animation_fps']:.1f} animation frames/s, {100 * idle['long_task_fraction']:.0f}% in long tasks")

    # Start a pass as a person would: type a name, click Start pass, see REC in the status line.
    name_field = page.locator("xpath=//*[normalize-space(text())='New trajectory name']/following::input[1]")
    name_field.fill(TRAJECTORY)
    name_field.press("Tab")  # viser sends a text input's value on change
    page.get_by_role("button", name="Start pass", exact=True).click()
    page.locator("#tng-status", has_text="REC").wait_for(timeout=30_000)
    say("recording")

    # Latency trials first (the robot faces down the corridor), then the camera window (turning in place).
    page.mouse.click(300, 450)  # focus the 3D view: hotkeys are ignored while a text field has focus
    bench = "window.__tngBench"
    page.evaluate(f"{bench}.waitStill({STILL_MS}, 5000)")
    key_trials = [_trial(page, probe, "key", n, say) for n in range(trials)]
    say(f"key trials: {[t['latency_ms'] for t in key_trials]}")
    button_trials = [_trial(page, probe, "button", n, say) for n in range(trials)]
    say(f"button trials: {[t['latency_ms'] for t in button_trials]}")

    # Camera window: hold "Left j" (turning in place: every display frame differs).
    box = page.get_by_role("button", name="Left j", exact=True).bounding_box()
    assert box is not None, "the 'Left j' button is not visible"
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.mouse.down()
    try:
        time.sleep(1.0)  # accelerate to the turn rate first
        start_ms = float(page.evaluate(f"{bench}.now()"))
        start_epoch = float(page.evaluate(f"{bench}.epoch({start_ms})")) / 1000.0
        cpu = CpuMeter()
        time.sleep(seconds)
        cpu_use = cpu.stop()
        end_ms = float(page.evaluate(f"{bench}.now()"))
    finally:
        page.mouse.up()
    end_epoch = start_epoch + (end_ms - start_ms) / 1000.0
    frames = page.evaluate(f"{bench}.frames({start_ms})")
    displayed = rate_stats(frames["shown"], start_ms, end_ms)
    received = rate_stats(frames["recv"], start_ms, end_ms)
    raf = rate_stats(frames["raf"], start_ms, end_ms)
    long_ms = sum(min(t + dur, end_ms) - t for t, dur in frames["long"] if start_ms <= t < end_ms)
    long_n = sum(1 for t, _ in frames["long"] if start_ms <= t < end_ms)
    published_epoch_ms = [t * 1000.0 for t in probe.published(start_epoch, end_epoch)]
    published = rate_stats(published_epoch_ms, start_epoch * 1000.0, end_epoch * 1000.0)
    changed = [c for c, t in zip(frames["changed"], frames["shown"], strict=False) if start_ms <= t < end_ms]
    unchanged = sum(1 for c in changed if 0 <= c < MOTION_PIXELS)
    say(f"camera: displayed {displayed['fps_mean']:.1f} fps, received {received['fps_mean']:.1f}, published {published['fps_mean']:.1f}")

    page.evaluate(f"{bench}.waitStill({STILL_MS}, 5000)")
    page.get_by_role("button", name="Stop pass", exact=True).click()
    saved = page.locator(".mantine-Notification-root", has_text="Pass saved").first
    saved.wait_for(timeout=15_000)
    saved_text = " ".join(str(saved.inner_text()).split())
    say(saved_text)

    def latency(ts: list[dict[str, Any]]) -> dict[str, Any]:
        ok = [t["latency_ms"] for t in ts if t["latency_ms"] is not None]
        status = [t["status_latency_ms"] for t in ts if t["status_latency_ms"] is not None]
        return {
            "samples_ms": ok,
            "summary": summary_ms(ok),
            "missed": len(ts) - len(ok),
            # Samples to doubt: the robot was not seen standing still before the press, or the page
            # showed motion before the server had published a moving frame.
            "suspect": sum(1 for t in ts if not t["still_before"] or t.get("after_server_frame") is False),
            "status_line_ms": summary_ms(status),
            "breakdown_median_ms": {
                k: percentile([t[k] for t in ts if t.get(k) is not None], 50)
                for k in ("press_to_server_ms", "server_to_moving_frame_ms", "moving_frame_to_shown_ms")
            },
            "trials": ts,
        }

    return {
        "seconds": seconds,
        "page_ready_s": round(page_ready_s, 2),
        "idle_page": idle,
        "camera": {
            "while": "recording a pass, holding 'Left j' (turning in place)",
            "displayed": displayed,
            "received": received,
            "published_by_server": published,
            "displayed_without_visible_change": unchanged,
            "page_animation_frames": {"fps_mean": raf["fps_mean"], "interval_ms_p95": raf["interval_ms_p95"]},
            "page_long_tasks": {"count": long_n, "busy_fraction": round(long_ms / max(end_ms - start_ms, 1.0), 3)},
            # CPU of Chromium's GPU process (SwiftShader: software WebGL and compositing) per page frame
            "gpu_process_cpu_ms_per_page_frame": round(
                10.0 * cpu_use["browser_processes_pct"].get("chromium:gpu-process", 0.0) / raf["fps_mean"], 1
            )
            if raf["fps_mean"] > 0
            else math.nan,
            "canvas_3d": page.evaluate(CANVAS_JS),
            "cpu": cpu_use,
        },
        "latency": {"key": latency(key_trials), "button": latency(button_trials)},
        "pass_saved": saved_text,
    }


def _page_window(page: Any, seconds: float) -> dict[str, Any]:
    """Animation frames per second and the share of time in long tasks over ``seconds``."""
    bench = "window.__tngBench"
    start_ms = float(page.evaluate(f"{bench}.now()"))
    cpu = CpuMeter()
    time.sleep(seconds)
    cpu_use = cpu.stop()
    end_ms = float(page.evaluate(f"{bench}.now()"))
    frames = page.evaluate(f"{bench}.frames({start_ms})")
    raf = rate_stats(frames["raf"], start_ms, end_ms)
    long_ms = sum(min(t + dur, end_ms) - t for t, dur in frames["long"] if start_ms <= t < end_ms)
    return {
        "animation_fps": raf["fps_mean"],
        "long_task_fraction": round(long_ms / max(end_ms - start_ms, 1.0), 3),
        "gpu_process_pct": cpu_use["browser_processes_pct"].get("chromium:gpu-process", 0.0),
        "camera_fps_displayed": rate_stats(frames["shown"], start_ms, end_ms)["fps_mean"],
    }


def _trial(page: Any, probe: ServerProbe, kind: str, n: int, say: Callable[[str], None]) -> dict[str, Any]:
    """Press (key ``i`` or the Forward button), wait until the page shows motion, release, wait
    until the robot stands still. Times in ms, from the page's clock."""
    bench = "window.__tngBench"
    still = bool(page.evaluate(f"{bench}.waitStill({STILL_MS}, 8000)"))
    time.sleep(0.05 + 0.037 * n % 0.1)  # do not fall into step with the 10 Hz control loop
    if not page.evaluate(f"{bench}.arm('{kind}', 'i', 'Forward i')"):
        raise RuntimeError(f"{kind} trial {n}: the page has no camera image or no 'Forward i' button")
    if kind == "key":
        page.keyboard.down("i")
    else:
        box = page.get_by_role("button", name="Forward i", exact=True).bounding_box()
        assert box is not None, "the 'Forward i' button is not visible"
        page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        page.mouse.down()
    try:
        got = page.evaluate(f"{bench}.waitMotion({MOTION_TIMEOUT_MS})")
        status = page.evaluate(f"{bench}.waitStatus(1000)")
    finally:
        if kind == "key":
            page.keyboard.up("i")
        else:
            page.mouse.up()
    press, motion = got["press"], got["motion"]
    out: dict[str, Any] = {
        "kind": kind,
        "latency_ms": round(motion - press, 1) if press is not None and motion is not None else None,
        "status_latency_ms": round(status - press, 1) if press is not None and status is not None else None,
        "still_before": still,
        "changed_pixels": got["motionPixels"],
        "frames_after_press": got["seen"][:8],  # [ms after press, changed pixels vs rest] per displayed frame
    }
    if got["pressEpoch"] is not None:
        press_s = got["pressEpoch"] / 1000.0
        drive = probe.first_drive_after(press_s - 0.005)
        moving = probe.first_moving_frame_after(drive) if drive is not None else None
        if drive is not None:
            out["press_to_server_ms"] = round((drive - press_s) * 1000.0, 1)
        if drive is not None and moving is not None:
            out["server_to_moving_frame_ms"] = round((moving - drive) * 1000.0, 1)
        if moving is not None and out["latency_ms"] is not None:
            out["moving_frame_to_shown_ms"] = round(out["latency_ms"] - (moving - press_s) * 1000.0, 1)
            # The motion shown must come after the server published the first moving frame (the
            # page's and this process's epoch clocks agree to about a millisecond).
            out["after_server_frame"] = out["moving_frame_to_shown_ms"] > -2.0
    say(f"{kind} trial {n + 1}: {out['latency_ms']} ms (status line {out['status_latency_ms']} ms; robot still before: {still})")
    return out


# ---- report and CLI ------------------------------------------------------------------------


def _f(x: float, nd: int = 1) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}"


def _pcts(d: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:g}" for k, v in d.items())


def _canvas(c: dict[str, Any] | None) -> str:
    if not c:
        return "no canvas"
    if not c["shown"]:
        return "hidden"
    return f"canvas {c['css'][0]}x{c['css'][1]} CSS px, drawn at {c['buffer'][0]}x{c['buffer'][1]}"


def format_report(r: dict[str, Any]) -> str:
    cam = r["camera"]
    d, rc, pb = cam["displayed"], cam["received"], cam["published_by_server"]
    m = r["machine"]
    lines = [
        "Studio in a real browser (headless Debian Chromium, Playwright), a pass being recorded"
        + (" — DIAGNOSTIC RUN: 3D view hidden" if r.get("hide_3d") else ""),
        f"machine: {m['cpus']} CPUs, load average {m['loadavg_before']} before, {m['loadavg_after']} after ({m['note']})",
        f"page at rest (robot standing): {_f(r['idle_page']['animation_fps'])} animation frames/s, "
        f"{_f(100 * r['idle_page']['long_task_fraction'], 0)}% of the main thread in long tasks, "
        f"Chromium GPU process {_f(r['idle_page']['gpu_process_pct'], 0)}% CPU",
        "",
        f"camera over {r['seconds']:g} s while holding 'Left j' (target >= {TARGET_FPS:g} fps):",
        f"  displayed  {_f(d['fps_mean'])} fps mean, {_f(d['fps_p5_window'])} fps 5th-percentile 1 s window "
        f"(min {_f(d['fps_min_window'])}); interval p50 {_f(d['interval_ms_p50'])} ms, p95 {_f(d['interval_ms_p95'])} ms, "
        f"max {_f(d['interval_ms_max'])} ms",
        f"  received   {_f(rc['fps_mean'])} fps mean, {_f(rc['fps_p5_window'])} fps p5 window",
        f"  published  {_f(pb['fps_mean'])} fps mean by the server (diagnostic)",
        f"  page animation frames {_f(cam['page_animation_frames']['fps_mean'])} /s; "
        f"{cam['displayed_without_visible_change']} displayed frames changed < {MOTION_PIXELS} pixels; "
        f"main thread in long tasks {_f(100 * cam['page_long_tasks']['busy_fraction'], 0)}% ({cam['page_long_tasks']['count']})",
        f"  3D view: {_canvas(cam['canvas_3d'])}; Chromium's GPU process (software WebGL and compositing) spends "
        f"{_f(cam['gpu_process_cpu_ms_per_page_frame'], 0)} ms CPU per page frame",
        f"  CPU (% of one core): studio {cam['cpu']['studio_process_pct']} ({_pcts(cam['cpu']['studio_threads_pct'])}), "
        f"browser {cam['cpu']['browser_total_pct']} ({_pcts(cam['cpu']['browser_processes_pct'])})",
        "",
        f"drive command to motion shown in the page (target <= {TARGET_LATENCY_MS:g} ms):",
    ]
    for kind, label in (("key", "key 'i'         "), ("button", "button 'Forward i'")):
        lat = r["latency"][kind]
        s, st, b = lat["summary"], lat["status_line_ms"], lat["breakdown_median_ms"]
        lines.append(
            f"  {label}  median {_f(s['median'])} ms, p95 {_f(s['p95'])} ms, max {_f(s['max'])} ms "
            f"({int(s['n'])} samples, {lat['missed']} missed, {lat['suspect']} suspect); status line: median {_f(st['median'])} ms"
        )
        lines.append(
            f"      median parts: press->server {_f(b['press_to_server_ms'])} ms, server->first moving frame "
            f"{_f(b['server_to_moving_frame_ms'])} ms, that frame->motion shown {_f(b['moving_frame_to_shown_ms'])} ms"
        )
    meets = ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in r["meets"].items())
    lines += ["", f"meets targets: {meets}", f"pass: {r['pass_saved']}"]
    return "\n".join(lines)


def json_safe(value: Any) -> Any:
    """``value`` with NaN and infinities replaced by None (strict JSON)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value


def main(args: argparse.Namespace) -> int:
    """``tng-studio bench studio``."""
    import sys

    t0 = time.monotonic()
    progress = None if args.json else (lambda m: print(f"… {time.monotonic() - t0:5.1f} s  {m}", file=sys.stderr, flush=True))
    # viser prints its banner and "Server stopped" on stdout: keep stdout for the figures (--json).
    with contextlib.redirect_stdout(sys.stderr):
        result = run(
            seconds=float(args.seconds),
            trials=int(getattr(args, "trials", 10)),
            log=progress,
            hide_3d=bool(getattr(args, "hide_3d", False)),
        )
    print(json.dumps(json_safe(result), indent=2, allow_nan=False) if args.json else format_report(result))
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--hide-3d", action="store_true")
    raise SystemExit(main(parser.parse_args()))
