"""The Navigate tab's readout and the navigator's view on the camera image: what a trip shows while it
runs (state in words and colour, PA, the leg's progress, the classifier, the recogniser, the
timeline), as HTML whose data attributes the browser tests read, and as drawing on the streamed
image. Pure functions of a :class:`~tng_studio.studio.navigate_session.NavSnapshot`."""

from __future__ import annotations

import html
import math
import re
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from tng_studio.studio.graph_diagram import PLAN_COLOR
from tng_studio.studio.navigate_session import NavSnapshot
from tng_studio.studio.scene import hex_rgb
from tng_studio.studio.teach_panel import DRIVE_KEYS

PA_MEANS = (
    "Percentage autonomy, 100 × (1 − your driving time / total time): the share of the trip the robot drove itself. "
    "Here only your driving counts against it. There is no safety driver in the studio: a robot that leaves its route, "
    "or sits stuck while nobody takes over, still scores 100 %. The experiments (Evaluate) measure PA with a simulated "
    "safety driver who takes over whenever the robot strays."
)

INLIERS_MEANS = "Inliers: image features of the place that match the camera's and agree on one view (RANSAC); it fires at the threshold"
CLASSIFIER_MEANS = "The trajectory classifier (g in the paper): how likely each trajectory is, from the camera image alone"

STATE_WORDS = {
    "localise": "localising",
    "follow": "following",
    "turn": "turning",
    "approach": "approaching the goal",
    "arrived": "arrived",
    "unsure": "unsure (stopped)",
    "lost": "lost",
    "stuck": "stuck (stopped): take over",
    "wait": "waiting for a person",
}
STATE_COLORS = {
    "localise": "#1c7ed6",
    "follow": "#1f7a5a",
    "turn": "#7048e8",
    "approach": "#0c8599",
    "arrived": "#2b8a3e",
    "unsure": "#e8590c",
    "lost": "#c92a2a",
    "stuck": "#c92a2a",
    "wait": "#f08c00",
}

CSS = """<style>
.tng-gallery { display: flex; flex-wrap: wrap; gap: 6px; padding: 0 0.75em 0.5em 0.75em; }
.tng-goal { width: calc(33.3% - 4px); padding: 0; border: 2px solid #dee2e6; border-radius: 5px; background: #fff;
            cursor: pointer; overflow: hidden; text-align: left; font: inherit; }
.tng-goal:hover { border-color: #1f7a5a; box-shadow: 0 0 0 2px rgba(31,122,90,.25); }
.tng-goal.current { border-color: PLAN; box-shadow: 0 0 0 2px PLAN; }
.tng-goal img { display: block; width: 100%; aspect-ratio: 4 / 3; object-fit: cover; }
.tng-goal span { display: block; font-size: 0.72em; line-height: 1.25; padding: 2px 4px; color: #343a40;
                 white-space: normal; overflow-wrap: anywhere; }
.tng-strip .tng-goal { width: calc(20% - 5px); }
.tng-strip .tng-goal.center { border-color: #1f7a5a; }
.tng-empty { font-size: 0.82em; color: #868e96; padding: 0.2em 0.75em 0.6em 0.75em; }
.tng-nav { font-size: 0.85em; line-height: 1.45; padding: 0.3em 0.75em 0.5em 0.75em; }
.tng-nav .head { font-size: 1.08em; font-weight: 600; }
.tng-nav .say { color: #343a40; margin: 0.15em 0 0.3em 0; }
.tng-nav .pa { font-size: 1.05em; }
.tng-nav .pa b { font-size: 1.2em; }
.tng-nav .row { display: flex; align-items: center; gap: 6px; margin: 1px 0; }
.tng-nav .row .name { flex: 0 0 auto; min-width: 3.6em; max-width: 45%; overflow-wrap: anywhere; }
.tng-nav .row .val { width: 3.2em; text-align: right; font-variant-numeric: tabular-nums; }
.tng-nav .meter { position: relative; flex: 1; background: #e9ecef; border-radius: 3px; height: 9px; }
.tng-nav .meter > div { background: #1f7a5a; height: 9px; border-radius: 3px; }
.tng-nav .meter > i { position: absolute; top: -3px; width: 2px; height: 15px; background: #c92a2a; }
.tng-nav .sub { color: #868e96; font-size: 0.9em; margin-top: 0.35em; }
.tng-nav .timeline span { display: inline-block; color: white; border-radius: 0.7em; padding: 0 0.45em; margin: 1px 0;
                          font-size: 0.85em; }
</style>""".replace("PLAN", PLAN_COLOR)  # the goal being driven to, in the plan's colour


_CLI_TRAIN = re.compile(r"\(?tng-studio train --project \S+(?: --kind \w+)?(?: --trajectory \S+)?\)?")


def in_studio_words(message: str) -> str:
    """A refusal written for the command line, for the studio: the training commands it names are
    the Train tab's button here."""
    return _CLI_TRAIN.sub("train it in the Train tab (Train what navigation needs)", message)


def draw_overlay(image: np.ndarray, snap: NavSnapshot, max_w: float = 1.5) -> np.ndarray:
    """The navigator's view on the streamed camera image: the detection box and its PID error, or
    the regression controller's commanded turn as an arrow; the state and PA in a banner."""
    out = image.copy()
    h, w = out.shape[:2]
    event = snap.event
    font = cv2.FONT_HERSHEY_SIMPLEX
    if event is not None and event.state in ("follow", "unsure", "turn"):
        det = event.detection
        if det and det.get("box") is not None:
            ih, iw = (det.get("input_size") or (h, w))[:2]
            sx, sy = w / float(iw), h / float(ih)
            x0, y0, x1, y1 = (float(v) for v in det["box"])
            unsure = bool(det.get("unsure"))
            color = (230, 80, 40) if unsure else (60, 220, 90)
            p0, p1 = (int(x0 * sx), int(y0 * sy)), (int(x1 * sx), int(y1 * sy))
            cv2.rectangle(out, p0, p1, color, 2, cv2.LINE_AA)
            cx = int((x0 + x1) / 2 * sx)
            cv2.line(out, (w // 2, int(y1 * sy) + 6), (w // 2, h - 4), (255, 255, 255), 1, cv2.LINE_AA)
            cv2.arrowedLine(out, (w // 2, h - 14), (cx, h - 14), color, 2, cv2.LINE_AA, tipLength=0.25)
            label = f"e {float(det.get('error', 0.0)):+.2f}  conf {float(det.get('confidence', 0.0)):.2f}"
            _text(out, label, (p0[0], max(p0[1] - 6, 34)), color)
        else:
            v, wz = event.command
            angle = float(np.clip(wz / max_w, -1.0, 1.0)) * math.radians(70)
            length = 26 + 44 * float(np.clip(abs(v) / 0.8, 0.0, 1.0))
            base = (w // 2, h - 10)
            tip = (int(base[0] - length * math.sin(angle)), int(base[1] - length * math.cos(angle)))
            cv2.arrowedLine(out, base, tip, (0, 0, 0), 6, cv2.LINE_AA, tipLength=0.3)
            cv2.arrowedLine(out, base, tip, (240, 140, 0), 3, cv2.LINE_AA, tipLength=0.3)
            _text(out, f"turn {wz:+.2f} rad/s", (base[0] + 14, h - 8), (255, 170, 40))
    if event is not None and event.people:
        _draw_people(out, event.people)
    # Banner: state and PA (orange while the operator has taken over).
    if event is not None:
        if snap.taken_over:
            banner, color = "OPERATOR DRIVING - press Hand back", (201, 42, 42)
        else:
            word = STATE_WORDS.get(event.state, event.state).split(" ")[0].upper()
            banner, color = f"{word} {event.vertex or ''}  PA {snap.pa:.1f}%", hex_rgb(STATE_COLORS.get(event.state, "#495057"))
        (tw, th), _ = cv2.getTextSize(banner, font, 0.45, 1)
        cv2.rectangle(out, (0, 0), (tw + 10, th + 10), color, -1)
        cv2.putText(out, banner, (5, th + 5), font, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return out


PERSON_COLOR = (230, 60, 210)  # magenta: apart from the direction box's green and the turn arrow's orange


def _draw_people(out: np.ndarray, people: Sequence[dict[str, Any]]) -> None:
    """Each person the people head found: their box and how far ahead they stand."""
    from tng_studio.learning.encoder import DEFAULT_INPUT_SIZE

    h, w = out.shape[:2]
    sx, sy = w / float(DEFAULT_INPUT_SIZE[1]), h / float(DEFAULT_INPUT_SIZE[0])
    for person in people:
        x0, y0, x1, y1 = (float(v) for v in person["box"])
        p0, p1 = (int(x0 * sx), int(y0 * sy)), (int(x1 * sx), int(y1 * sy))
        cv2.rectangle(out, p0, p1, PERSON_COLOR, 2, cv2.LINE_AA)
        _text(out, f"person {float(person['distance_m']):.1f} m", (p0[0], max(p0[1] - 6, 34)), PERSON_COLOR)


def _text(img: np.ndarray, text: str, org: tuple[int, int], color: tuple[int, int, int]) -> None:
    """``text`` in ``color`` on a dark box, its baseline at ``org`` (kept inside the image)."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    (tw, th), base = cv2.getTextSize(text, font, 0.42, 1)
    x = int(min(max(org[0], 2), img.shape[1] - tw - 4))
    y = int(min(max(org[1], th + 4), img.shape[0] - base - 2))
    cv2.rectangle(img, (x - 3, y - th - 3), (x + tw + 3, y + base + 1), (25, 25, 25), -1)
    cv2.putText(img, text, (x, y), font, 0.42, color, 1, cv2.LINE_AA)


def _word(state: str) -> str:
    return STATE_WORDS.get(state, state).split(" ")[0]


def status_html(
    snap: NavSnapshot | None, goal_title: str, preparing: str, models_note: str, goal_at: tuple[str, float] | None = None
) -> str:
    """The navigation readout (``#tng-nav``; its data attributes are what the browser tests read).
    ``goal_at``: where the navigator placed the goal (trajectory, metres along it), which the
    readout says in its own words: the goal's card says where it was marked or recorded, another
    quantity."""
    if snap is None:
        body = (
            f'<div class="head">{html.escape(preparing)}</div>'
            if preparing
            else '<div class="head">Idle</div><div class="say">Click a goal image below to send the robot there.</div>'
        )
        return f'<div class="tng-nav" id="tng-nav" data-state="{"preparing" if preparing else "idle"}">{body}{models_note}</div>'
    e = snap.event
    state = e.state if e is not None else "starting"
    state_attr = ("arrived" if snap.outcome == "arrived" else "stopped") if snap.outcome else state
    word = STATE_WORDS.get(state, state)
    color = STATE_COLORS.get(state, "#495057")
    on = f" on <b>{html.escape(e.vertex)}</b>" if e is not None and e.vertex else ""
    head = f'<span class="tng-pill" style="background:{color}">{html.escape(word)}</span>{on} → goal <b>{html.escape(goal_title)}</b>'
    if snap.outcome and snap.outcome != "arrived":
        head = f'<span class="tng-pill tng-idle">stopped</span> goal <b>{html.escape(goal_title)}</b>'
    if snap.taken_over:
        head += ' <span class="tng-pill tng-rec">taken over: you are driving</span>'
    say = html.escape(snap.outcome if snap.outcome and snap.outcome != "arrived" else (e.message if e is not None else "starting"))
    pa = (
        f'<div class="pa" id="tng-pa" title="{html.escape(PA_MEANS)}">autonomy (PA) <b>{snap.pa:.1f}%</b> · '
        f"you drove {snap.human_s:.1f} s of {snap.total_s:.1f} s · {snap.takeovers} take-over{'s' if snap.takeovers != 1 else ''}</div>"
    )
    parts = [f'<div class="head">{head}</div>']
    if goal_at is not None:
        parts.append(
            f'<div class="sub" id="tng-nav-goal" data-vertex="{html.escape(goal_at[0])}" data-at="{goal_at[1]:.1f}">'
            f"goal placed at <b>{goal_at[1]:.1f} m</b> along <b>{html.escape(goal_at[0])}</b>, where its picture matches the "
            "recording</div>"
        )
    parts.append(f'<div class="say" id="tng-nav-say">{say}</div>')
    if state == "stuck" and not snap.outcome and not snap.taken_over:
        parts.append(
            '<div class="say" id="tng-nav-stuck" style="color:#c92a2a;font-weight:600">The robot is stuck and has stopped: '
            f"press a drive key ({html.escape(' '.join(k.key for k in DRIVE_KEYS))}, or the Teach tab's Drive buttons) "
            "to take over, drive it clear, then press Hand back.</div>"
        )
    parts.append(pa)
    if e is not None and e.estimate:
        est = e.estimate
        parts.append(
            f'<div class="sub" id="tng-nav-where" data-vertex="{html.escape(str(est.get("vertex", "")))}" '
            f'data-confidence="{float(est.get("confidence", 0)):.2f}">where the robot thinks it is: '
            f"<b>{html.escape(str(est.get('vertex', '')))}</b> at {float(est.get('at_m', 0)):.1f} m "
            f"(probability {float(est.get('confidence', 0)):.2f}, ±{float(est.get('sigma_m', 0)):.1f} m)</div>"
        )
    if e is not None and e.leg_expected_m:
        done = max(0.0, min(1.0, e.leg_travelled_m / e.leg_expected_m))
        leg_no = f"leg {e.leg + 1}/{len(e.plan)}" if e.plan else "leg"
        parts.append(
            f'<div class="row"><span class="name">{leg_no}</span><span class="meter"><div style="width:{done * 100:.0f}%"></div></span>'
            f'<span class="val" style="width:6.5em">{e.leg_travelled_m:.1f} / {e.leg_expected_m:.1f} m</span></div>'
        )
    if e is not None and e.plan:
        parts.append(f'<div class="sub">plan: {" → ".join(html.escape(v) for v in e.plan)} → goal</div>')
    if e is not None and e.probabilities:
        parts.append(f'<div class="sub" title="{CLASSIFIER_MEANS}">which trajectory the camera sees (trajectory classifier)</div>')
        for name, p in sorted(e.probabilities.items(), key=lambda kv: -kv[1])[:6]:
            parts.append(
                f'<div class="row tng-prob" data-name="{html.escape(name)}">'
                f'<span class="name" title="{html.escape(name)}">{html.escape(name)}</span>'
                f'<span class="meter"><div style="width:{p * 100:.0f}%"></div></span><span class="val">{p:.2f}</span></div>'
            )
    if e is not None and e.recogniser:
        r = e.recogniser
        inliers, need = int(r.get("inliers", 0)), max(int(r.get("need", 1)), 1)
        scale = max(need * 2, inliers, 1)
        fired = "✓ fired" if r.get("fired") else "not yet"
        parts.append(
            f'<div class="sub" title="{INLIERS_MEANS}">place recogniser for {html.escape(str(r.get("what", "")))}: '
            "matching features against the number needed</div>"
        )
        parts.append(
            f'<div class="row" id="tng-recogniser" data-inliers="{inliers}" data-need="{need}">'
            f'<span class="name" title="{INLIERS_MEANS}">matches</span>'
            f'<span class="meter"><div style="width:{min(inliers / scale, 1) * 100:.0f}%"></div>'
            f'<i style="left:{need / scale * 100:.0f}%"></i></span>'
            f'<span class="val" style="width:6.5em">{inliers} / {need} {fired}</span></div>'
        )
    elif e is not None and e.plan:  # the same two lines, so the readout does not jump as the recogniser comes and goes
        parts.append('<div class="sub">place recogniser: not consulted here (only near where the plan expects the next place)</div>')
        parts.append(
            '<div class="row" id="tng-recogniser" data-inliers="" data-need=""><span class="name">matches</span>'
            '<span class="meter"></span><span class="val" style="width:6.5em">—</span></div>'
        )
    if e is not None and e.detection:
        d = e.detection
        parts.append(
            f'<div class="sub">detection: confidence {float(d.get("confidence", 0)):.2f}, '
            f"steering (PID error) {float(d.get('error', 0)):+.3f}"
            f"{' — unsure' if d.get('unsure') else ''}</div>"
        )
    if snap.timeline:
        chips = "".join(
            f'<span style="background:{STATE_COLORS.get(s, "#495057")}">{html.escape(_word(s))} {t:.1f} s</span> ' for s, t in snap.timeline
        )
        parts.append(f'<div class="sub timeline">{chips}</div>')
    if snap.step_ms is not None:
        parts.append(
            f'<div class="sub" id="tng-nav-step" data-ms="{snap.step_ms:.0f}">navigator step {snap.step_ms:.0f} ms on the sim thread</div>'
        )
    states = ",".join(s for s, _ in snap.timeline)
    attrs = (
        f'data-state="{html.escape(state_attr)}" data-vertex="{html.escape(e.vertex or "") if e else ""}" '
        f'data-states="{html.escape(states)}" data-pa="{snap.pa:.2f}" data-human="{snap.human_s:.1f}" '
        f'data-total="{snap.total_s:.1f}" data-taken="{1 if snap.taken_over else 0}" data-takeovers="{snap.takeovers}"'
    )
    return f'<div class="tng-nav" id="tng-nav" {attrs}>{"".join(parts)}{models_note}</div>'
