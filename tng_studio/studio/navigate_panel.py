"""The Navigate tab: a gallery of goal images (the project's goal snapshots, frames picked along each
trajectory, uploaded pictures); clicking one sends the robot there with the TNG navigator.

* **Models** (:class:`ModelCache`): :meth:`NavigationModels.load` takes seconds, so it runs on this
  panel's worker thread (never a UI callback's thread, never the sim thread) with a loading
  notification, and is cached per project state (the current models, the complete passes and the
  edges) and controller kind.
* **Driving** (:class:`NavSession`): the navigator is the sim loop's autopilot
  (:meth:`SimLoop.set_autopilot`), stepped on the sim thread once per control step with the
  :class:`~sim.sim.Observation`. An operator's drive key or button during navigation **takes over**
  (that time is the human time ``τ_h``); **Hand back** returns control; **Stop navigating** ends it.
  ``PA = 100 · (1 − τ_h / τ)``.
* **What it shows** (refreshed at the UI tick, 5 Hz, and only when it changed): the navigator's
  state in words and a timeline of its states, PA, the leg's progress, the classifier's
  probabilities, the recogniser's inliers against its threshold, the detection box and PID error
  (or the regression controller's commanded turn as an arrow) drawn on the streamed camera image,
  and the active vertex and planned path in the SVG graph (here and in the Graph tab) and in 3D.
"""

from __future__ import annotations

import base64
import html
import io
import logging
import math
import re
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
import viser

from sim.bullet import CameraSpec
from sim.sim import Command, Observation
from tng_studio.errors import TngError, UsageError
from tng_studio.store import Frame, ProjectStore
from tng_studio.studio.graph_diagram import PLAN_COLOR, diagram_svg, read_graph
from tng_studio.studio.graph_panel import MARKER_Z
from tng_studio.studio.image_header import image_header
from tng_studio.studio.scene import hex_rgb
from tng_studio.studio.server import Studio, guarded, notify
from tng_studio.studio.teach_panel import DRIVE_KEYS
from tng_studio.studio.uploads import UploadLimit

log = logging.getLogger(__name__)

CONTROLLERS = ("regression", "detection")
MAX_UPLOAD_BYTES = 2_000_000
MAX_UPLOAD_SIDE = 4096  # pixels: a larger picture is refused before it is decoded
MIN_UPLOAD_SIDE = 32
STRIP_OFFSETS_M = (-4.0, -2.0, 0.0, 2.0, 4.0)  # the frame strip: the picked place and its neighbours
MAX_UPLOADS = 6  # uploaded goal images kept in the gallery (newest first)
MAX_GOAL_CARDS = 24
TIMELINE_MAX = 12
NAV_Z = 0.09  # the planned path floats above the recorded ones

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
.tng-goal.current { border-color: #f08c00; box-shadow: 0 0 0 2px rgba(240,140,0,.35); }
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
</style>"""


# ---- goal choices ------------------------------------------------------------------------------


@dataclass(frozen=True)
class GoalChoice:
    """An image the operator can send the robot to."""

    key: str  # "goal:<snapshot id>", "frame:<frame id>" or "upload:<n>"
    title: str  # short, for the card and the notifications
    path: str | None = None  # project-relative image path (goal snapshots, recorded frames)
    image: np.ndarray | None = field(default=None, compare=False, repr=False)  # uploads

    def load(self, store: ProjectStore) -> np.ndarray:
        if self.image is not None:
            return self.image
        assert self.path is not None
        return store.load_image(self.path)


def read_upload(name: str, content: bytes, size: tuple[int, int]) -> tuple[np.ndarray, str]:
    """An uploaded goal image as an RGB array of the camera's ``size`` (W, H), and a note of what was
    done to it. Raises UsageError naming the file, what is wrong and the limit."""
    from PIL import Image, UnidentifiedImageError

    what = f"Upload a goal image: {name}"
    limits = f"upload a PNG or JPEG camera picture of at most {MAX_UPLOAD_BYTES // 1_000_000} MB"
    if len(content) > MAX_UPLOAD_BYTES:
        raise UsageError(f"{what} is {len(content):,} bytes, over the limit of {MAX_UPLOAD_BYTES:,} bytes; {limits}")
    if not content:
        raise UsageError(f"{what} is empty; {limits}")
    _, w, h = image_header(content, what, limits)  # the size is checked before anything is decoded
    if max(w, h) > MAX_UPLOAD_SIDE or min(w, h) < MIN_UPLOAD_SIDE:
        raise UsageError(
            f"{what} is {w}×{h} pixels; upload a camera picture of at most {MAX_UPLOAD_SIDE}×{MAX_UPLOAD_SIDE} and at least "
            f"{MIN_UPLOAD_SIDE}×{MIN_UPLOAD_SIDE} pixels (the robot's camera takes {size[0]}×{size[1]})"
        )
    try:
        with Image.open(io.BytesIO(content)) as img:
            if img.format not in ("PNG", "JPEG") or img.size != (w, h):
                raise UsageError(f"{what}: its header and its image disagree (a damaged or disguised file); {limits}")
            rgb = np.asarray(img.convert("RGB"))
    except Image.DecompressionBombError as exc:
        raise UsageError(f"{what} decodes to too many pixels ({exc}); {limits}") from exc
    except UnidentifiedImageError:
        raise UsageError(f"{what} is not an image ({len(content):,} bytes that are neither PNG nor JPEG); {limits}") from None
    except (OSError, ValueError, SyntaxError) as exc:  # PIL raises SyntaxError for some broken PNG chunks
        raise UsageError(f"{what} could not be decoded ({exc}); {limits}") from exc
    note = f"{w}×{h}"
    target_aspect = size[0] / size[1]
    if abs(w / h - target_aspect) > 0.02:  # centre crop to the camera's aspect ratio
        if w / h > target_aspect:
            cw = round(h * target_aspect)
            rgb = rgb[:, (w - cw) // 2 : (w - cw) // 2 + cw]
        else:
            ch = round(w / target_aspect)
            rgb = rgb[(h - ch) // 2 : (h - ch) // 2 + ch]
        note += f", cropped to {size[0]}:{size[1]}"
    if rgb.shape[1] != size[0] or rgb.shape[0] != size[1]:
        rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
        note += f", resized to {size[0]}×{size[1]}"
    return np.ascontiguousarray(rgb), note


# ---- models ------------------------------------------------------------------------------------


def project_state(store: ProjectStore) -> tuple[Any, ...]:
    """What the navigation models depend on: a new model, pass or edge means loading again."""
    models = tuple((m.kind, m.id) for m in store.models())
    passes = tuple(p.id for p in store.passes() if p.status == "complete")
    edges = tuple((e.src, e.dst, e.at_m, e.entry_m, e.turn) for e in store.edges())
    names = tuple(t.name for t in store.trajectories())
    return models, passes, edges, names


class ModelCache:
    """The navigation models of the project, loaded on the calling (worker) thread through its own
    store connection and cached until the project state changes."""

    def __init__(self, root: Any) -> None:
        self.root = root
        self._store: ProjectStore | None = None
        self._encoder: Any = None
        self._cached: dict[str, tuple[tuple[Any, ...], Any]] = {}
        self.last_load_s: float | None = None

    @property
    def store(self) -> ProjectStore:
        if self._store is None:
            self._store = ProjectStore.open(self.root)
        return self._store

    def cached(self, kind: str) -> bool:
        hit = self._cached.get(kind)
        return hit is not None and hit[0] == project_state(self.store)

    def get(self, kind: str) -> Any:
        """The loaded :class:`NavigationModels` for ``kind`` (raises NavigationError saying what to train)."""
        from tng_studio.learning.encoder import load_encoder
        from tng_studio.navigation.bundle import NavigationModels

        state = project_state(self.store)
        hit = self._cached.get(kind)
        if hit is not None and hit[0] == state:
            return hit[1]
        started = time.perf_counter()
        if self._encoder is None:
            self._encoder = load_encoder()
        # The studio drives to a goal as soon as the models its plan needs exist (the rest may still be training).
        models = NavigationModels.load(self.store, controller=kind, encoder=self._encoder, require_all=False)  # type: ignore[arg-type]
        self.last_load_s = time.perf_counter() - started
        self._cached = {kind: (state, models)}  # one set in memory at a time
        return models

    def close(self) -> None:
        if self._store is not None:
            self._store.close()
            self._store = None


# ---- the session: the navigator as the sim loop's autopilot ------------------------------------


@dataclass(frozen=True)
class NavSnapshot:
    """A consistent copy of a session's state for the UI thread."""

    event: Any  # NavEvent | None
    human_s: float
    total_s: float
    taken_over: bool
    takeovers: int
    outcome: str  # "" while it runs; else why it ended
    timeline: tuple[tuple[str, float], ...]  # (state, seconds in it), oldest first
    legs: tuple[Any, ...]  # the plan's legs (planner.Leg)
    step_ms: float | None = None  # the navigator's step time on the sim thread (moving average)

    @property
    def pa(self) -> float:
        from tng_studio.navigation.safety import percentage_autonomy

        return percentage_autonomy(self.human_s, self.total_s)


class NavSession:
    """One trip to one goal. Called by the sim loop on its thread once per control step; the
    navigation itself is :class:`~tng_studio.navigation.session.NavigationSession`, as in the
    experiments."""

    def __init__(self, navigator: Any, goal: Any, choice: GoalChoice, client_id: int | None, dt: float) -> None:
        from tng_studio.navigation.session import NavigationSession

        self.navigator, self.goal, self.choice, self.client_id, self.dt = navigator, goal, choice, client_id, dt
        self.session = NavigationSession(navigator, dt)
        self._lock = threading.Lock()
        self._outcome = ""
        self._stop_reason = ""
        self._step_ms: float | None = None  # the navigator's step on the sim thread (moving average)
        self.started = time.monotonic()

    def __call__(self, observation: Observation, human: bool) -> Command | None:
        if self._stop_reason:
            with self._lock:
                self._outcome = self._stop_reason
            return None
        started = time.perf_counter()
        try:
            command, _ = self.session.step(observation, human)
        except Exception as exc:
            log.exception("the navigator failed")
            with self._lock:
                self._outcome = f"stopped: the navigator failed ({type(exc).__name__}: {exc})"
            return None
        took_ms = (time.perf_counter() - started) * 1000.0
        with self._lock:
            self._step_ms = took_ms if self._step_ms is None else 0.9 * self._step_ms + 0.1 * took_ms
            if self.session.arrived and not human:
                self._outcome = "arrived"
        return None if self._outcome else command

    def stop(self, reason: str) -> None:
        """Ask the session to end at its next step (the panel also removes it from the loop)."""
        self._stop_reason = reason
        with self._lock:
            if not self._outcome:
                self._outcome = reason

    def snapshot(self) -> NavSnapshot:
        with self._lock:
            ses = self.session
            plan = self.navigator.plan
            return NavSnapshot(
                ses.event,
                ses.human_s,
                ses.total_s,
                ses.person,
                ses.takeovers,
                self._outcome,
                tuple((str(s), float(t)) for s, t in list(ses.timeline)[-TIMELINE_MAX:]),  # type: ignore[arg-type]
                tuple(plan.legs) if plan is not None else (),
                self._step_ms,
            )


# ---- drawing -----------------------------------------------------------------------------------


_CLI_TRAIN = re.compile(r"\(?tng-studio train --project \S+(?: --kind \w+)?(?: --trajectory \S+)?\)?")


def in_studio_words(message: str) -> str:
    """A refusal written for the command line, for the studio: the training commands it names are
    the Train tab's button here."""
    return _CLI_TRAIN.sub("train it in the Train tab (Train what navigation needs)", message)


def _b64_file(path: Any) -> str:
    try:
        return base64.b64encode(path.read_bytes()).decode()
    except OSError:
        return ""


def _b64_image(image: np.ndarray) -> str:
    ok, data = cv2.imencode(".jpg", image[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 85])
    return base64.b64encode(data.tobytes()).decode() if ok else ""


def card_html(key: str, title: str, src_b64: str, button_uuid: str, classes: str = "", tip: str = "") -> str:
    """A clickable goal card: a thumbnail that presses a hidden GUI button (viser's GUI images are
    not clickable; an inline handler is, and the button fires a normal Python callback)."""
    t = html.escape(title)
    return (
        f'<button type="button" class="tng-goal {classes}" data-goal="{html.escape(key)}" title="{html.escape(tip or title)}" '
        f"onclick=\"document.getElementById('{button_uuid}').click()\">"
        f'<img alt="goal image: {t}" src="data:image/jpeg;base64,{src_b64}"><span>{t}</span></button>'
    )


def hide_buttons_css(uuids: Sequence[str]) -> str:
    if not uuids:
        return ""
    sel = ", ".join(f"div:has(> button[id='{u}'])" for u in uuids)
    return f"<style>{sel} {{ display: none !important; }}</style>"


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


def status_html(snap: NavSnapshot | None, goal_title: str, preparing: str, models_note: str) -> str:
    """The navigation readout (``#tng-nav``; its data attributes are what the browser tests read)."""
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
    parts = [f'<div class="head">{head}</div>', f'<div class="say" id="tng-nav-say">{say}</div>']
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


# ---- the panel ---------------------------------------------------------------------------------


def _set_disabled(handle: Any, disabled: bool) -> None:
    """Assign only a change (each assignment is a message to every browser)."""
    if bool(handle.disabled) != disabled:
        handle.disabled = disabled


@dataclass
class _Strip:
    """One trajectory's frame picker: a slider in metres and five clickable frames around it."""

    name: str
    frames: list[Frame]
    distances: np.ndarray
    slider: Any
    html: Any
    buttons: list[Any]
    shown: list[Frame | None]


class NavigatePanel:
    def __init__(self, studio: Studio) -> None:
        self.studio = studio
        self.loop = studio.loop
        gui = studio.server.gui
        self._lock = threading.RLock()
        # One rebuild of the gallery's and strips' GUI elements at a time: the project can change from a
        # UI callback's thread and from the ticker's at once, and viser refuses a folder entered twice.
        self._rebuilding = threading.Lock()
        self._reader = ProjectStore.open(studio.store.root)  # this panel's reads (under self._lock)
        self._cache = ModelCache(studio.store.root)
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="tng-navigate")
        self._generation = 0
        self._session: NavSession | None = None
        self._preparing = ""
        self._uploads: list[GoalChoice] = []
        self._upload_count = 0
        self._goal_buttons: list[Any] = []
        self._goal_choices: list[GoalChoice] = []
        self._strips: dict[str, _Strip] = {}
        self._strip_names: tuple[str, ...] = ()
        self._last_status = ""
        self._last_highlight: tuple[Any, ...] | None = None
        self._announced: NavSession | None = None
        self._tracks: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._models_note = ""
        self._graph_view = None
        self._camera = CameraSpec()

        gui.add_html(CSS)
        self.status = gui.add_html(status_html(None, "", "", ""))
        self.stop_btn = gui.add_button("Stop navigating", icon=viser.Icon.PLAYER_STOP, color="red", disabled=True)
        self.hand_back_btn = gui.add_button("Hand back to the navigator", icon=viser.Icon.ROBOT, color="orange", disabled=True)
        # Shown when a goal was refused for models not trained yet: the Train tab's plan, from here.
        self.train_missing_btn = gui.add_button(
            "Train what navigation needs",
            icon=viser.Icon.SCHOOL,
            color="green",
            visible=False,
            hint="queues the missing models",
        )
        self.controller = gui.add_dropdown("Controller", CONTROLLERS, initial_value="regression")
        self.diagram = gui.add_html("")
        self.map_btn = gui.add_button(
            "Show the plan on the graph map", icon=viser.Icon.MAP_2, hint="The graph large, over the 3D view, with the plan in orange"
        )
        # The cards' hidden buttons are added to these folders later (after their other contents).
        with gui.add_folder("Goal images") as self._gallery_folder:
            self.gallery = gui.add_html("")
            self.upload = gui.add_upload_button(
                "Upload a goal image", icon=viser.Icon.UPLOAD, mime_type="image/png,image/jpeg", hint="PNG or JPEG, at most 2 MB"
            )
        with gui.add_folder("Pick a frame of a trajectory") as self._strips_folder:
            self._strips_empty = gui.add_html("")
        self._gallery_css = gui.add_html("")

        self.stop_btn.on_click(guarded("Stop navigating")(self._stop_clicked))
        self.hand_back_btn.on_click(guarded("Hand back")(self._hand_back))
        self.train_missing_btn.on_click(guarded("Train what navigation needs")(self._train_missing))
        self.map_btn.on_click(guarded("Graph map")(self._open_map))
        fix = f"upload a PNG or JPEG camera picture of at most {MAX_UPLOAD_BYTES // 1_000_000} MB"
        studio.uploads.limit(self.upload, UploadLimit(MAX_UPLOAD_BYTES, "Upload a goal image", fix))
        self.upload.on_upload(guarded("Upload a goal image")(self._uploaded))

        @studio.server.on_client_disconnect
        def _(client: viser.ClientHandle) -> None:
            s = self._session
            if s is not None and s.client_id == client.client_id and not s.snapshot().outcome:
                self._end(f"stopped: client {client.client_id}, who sent the robot, left")

        self.refresh()

    # ---- the gallery ------------------------------------------------------------------------

    def refresh(self, select: str | None = None) -> None:
        """Re-read goal snapshots and trajectories (the project changed)."""
        with self._rebuilding:
            self._refresh()

    def _refresh(self) -> None:
        with self._lock:
            store = self._reader
            goals = store.snapshots(kind="goal")
            names = {t.id: t.name for t in store.trajectories()}
            strips: dict[str, list[Frame]] = {}
            for t in store.trajectories():
                complete = [p for p in store.passes(t.id) if p.status == "complete"]
                if complete:
                    strips[t.name] = store.frames(complete[0].id)
            view = read_graph(store, self.studio.world)
        choices = []
        for s in goals[-MAX_GOAL_CARDS:]:
            if not s.images:
                continue
            label = s.label or f"goal {s.id}"
            where = f" at {s.at_m:.1f} m" if s.at_m is not None else ""
            choices.append(GoalChoice(f"goal:{s.id}", f"{label} · {names.get(s.trajectory_id, '?')}{where}", s.images[-1].image))
        self._graph_view = view  # type: ignore[assignment]
        self._tracks = {
            name: (
                np.array([f.odom_distance for f in frames]),
                np.array([(f.gt_x or 0.0, f.gt_y or 0.0) for f in frames]),
            )
            for name, frames in strips.items()
            if frames and frames[0].gt_x is not None
        }
        with self._lock:
            self._goal_choices = choices
        self._rebuild_goal_buttons()
        self._rebuild_strips(strips)
        self._draw_diagram(force=True)

    def _all_choices(self) -> list[GoalChoice]:
        with self._lock:
            return [*self._uploads, *self._goal_choices]

    def _rebuild_goal_buttons(self) -> None:
        choices = self._all_choices()
        for b in self._goal_buttons:
            b.remove()
        buttons = []
        with self._gallery_folder:
            for c in choices:
                b = self.studio.server.gui.add_button(f"go: {c.key}")
                b.on_click(guarded("Navigate")(self._go_handler(c)))
                buttons.append(b)
        self._goal_buttons = buttons
        self._draw_gallery()

    def _draw_gallery(self) -> None:
        choices = self._all_choices()
        current = self._session.choice.key if self._session is not None and not self._session.snapshot().outcome else None
        cards = []
        for c, b in zip(choices, self._goal_buttons, strict=False):
            src = _b64_image(c.image) if c.image is not None else _b64_file(self.studio.store.root / (c.path or ""))
            cards.append(
                card_html(c.key, c.title, src, b._impl.uuid, "current" if c.key == current else "", f"Send the robot to {c.title}")
            )
        if cards:
            body = f'<div class="tng-gallery" id="tng-gallery">{"".join(cards)}</div>'
        else:
            body = (
                '<div class="tng-empty" id="tng-gallery">No goal snapshots yet: mark one while recording (Teach → Mark goal), '
                "pick a frame of a trajectory below, or upload a picture.</div>"
            )
        self.gallery.content = body
        self._update_hidden_css()

    def _rebuild_strips(self, strips: dict[str, list[Frame]]) -> None:
        names = tuple(strips)
        gui = self.studio.server.gui
        if names != self._strip_names:
            for st in self._strips.values():
                st.slider.remove()
                st.html.remove()
                for b in st.buttons:
                    b.remove()
            self._strips = {}
            self._strips_empty.content = (
                "" if names else '<div class="tng-empty">No recorded trajectories yet: teach one in the Teach tab.</div>'
            )
            with self._strips_folder:
                for name in names:
                    frames = strips[name]
                    distances = np.array([f.odom_distance for f in frames])
                    length = float(distances[-1]) if len(distances) else 0.0
                    slider = gui.add_slider(
                        f"{name} (m along)", min=0.0, max=max(round(length, 1), 0.5), step=0.5, initial_value=round(length / 2 * 2) / 2
                    )
                    strip_html = gui.add_html("")
                    buttons = [gui.add_button(f"go: {name} strip {k}") for k in range(len(STRIP_OFFSETS_M))]
                    st = _Strip(name, frames, distances, slider, strip_html, buttons, [None] * len(STRIP_OFFSETS_M))
                    for k, b in enumerate(buttons):
                        b.on_click(guarded("Navigate")(self._strip_handler(st, k)))
                    slider.on_update(guarded(f"{name} (m along)")(self._slider_handler(st)))
                    self._strips[name] = st
            self._strip_names = names
        else:
            for name, st in self._strips.items():
                st.frames = strips[name]
                st.distances = np.array([f.odom_distance for f in st.frames])
                if len(st.distances):
                    st.slider.max = max(round(float(st.distances[-1]), 1), 0.5)
        for st in self._strips.values():
            self._draw_strip(st)
        self._update_hidden_css()

    def _slider_handler(self, st: _Strip) -> Callable[[viser.GuiEvent[Any]], None]:
        def moved(event: viser.GuiEvent[Any]) -> None:
            self._draw_strip(st)

        return moved

    def _draw_strip(self, st: _Strip) -> None:
        if not st.frames:
            return
        at = float(st.slider.value)
        cards = []
        for k, off in enumerate(STRIP_OFFSETS_M):
            want = at + off
            if want < st.distances[0] - 0.25 or want > st.distances[-1] + 0.25:
                st.shown[k] = None
                continue
            i = int(np.argmin(np.abs(st.distances - want)))
            f = st.frames[i]
            st.shown[k] = f
            title = f"{st.name} {f.odom_distance:.1f} m"
            tip = f"Send the robot to {st.name} at {f.odom_distance:.1f} m (frame {f.seq} of its first pass)"
            src = _b64_file(self.studio.store.root / f.image)
            cards.append(card_html(f"frame:{f.id}", title, src, st.buttons[k]._impl.uuid, "center" if off == 0 else "", tip))
        st.html.content = f'<div class="tng-gallery tng-strip" data-trajectory="{html.escape(st.name)}">{"".join(cards)}</div>'

    def _update_hidden_css(self) -> None:
        uuids = [b._impl.uuid for b in self._goal_buttons]
        for st in self._strips.values():
            uuids += [b._impl.uuid for b in st.buttons]
        self._gallery_css.content = hide_buttons_css(uuids)

    def _go_handler(self, choice: GoalChoice) -> Callable[[viser.GuiEvent[viser.GuiButtonHandle]], None]:
        def go(event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
            self.navigate_to(choice, event.client_id, event.client)

        return go

    def _strip_handler(self, st: _Strip, k: int) -> Callable[[viser.GuiEvent[viser.GuiButtonHandle]], None]:
        def go(event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
            f = st.shown[k]
            if f is None:
                raise UsageError(f"{st.name} (m along): no recorded frame there; move the slider onto the recorded route")
            self.navigate_to(GoalChoice(f"frame:{f.id}", f"{st.name} at {f.odom_distance:.1f} m", f.image), event.client_id, event.client)

        return go

    def _uploaded(self, event: viser.GuiEvent[viser.GuiUploadButtonHandle]) -> None:
        f = event.target.value
        image, note = read_upload(f.name, f.content, (self._camera.width, self._camera.height))
        with self._lock:
            self._upload_count += 1
            choice = GoalChoice(f"upload:{self._upload_count}", f"upload {f.name}", None, image)
            self._uploads = [choice, *self._uploads][:MAX_UPLOADS]
        with self._rebuilding:
            self._rebuild_goal_buttons()
        notify(event.client, "Goal image uploaded", f"{f.name} ({note}): sending the robot there", "blue", 5)
        self.navigate_to(choice, event.client_id, event.client)

    # ---- navigating -------------------------------------------------------------------------

    def navigate_to(self, choice: GoalChoice, client_id: int | None, client: viser.ClientHandle | None) -> None:
        """Send the robot to ``choice``: load the models and place the goal on the worker thread,
        then install the navigator as the sim loop's autopilot."""
        if client_id is None:
            return
        if not self.studio.lock.acquire(client_id):
            raise UsageError(
                f"Navigate: client {self.studio.lock.holder} is driving; press 'Take over driving' to send the robot from this browser"
            )
        if self.loop.state.recording is not None:
            raise UsageError(
                f"Navigate: a pass of {self.loop.state.recording} is being recorded; stop it first (Teach → Stop pass) "
                "so the navigator's driving does not become a demonstration"
            )
        kind = str(self.controller.value)
        self._end("stopped: a new goal was chosen", quiet=True)
        with self._lock:
            self._generation += 1
            generation = self._generation
            self._preparing = f"Preparing: {choice.title}"
        self._draw_status(force=True)
        self._worker.submit(self._prepare, choice, kind, generation, client_id, client)

    def _prepare(self, choice: GoalChoice, kind: str, generation: int, client_id: int, client: viser.ClientHandle | None) -> None:
        from tng_studio.navigation.bundle import NavigationError
        from tng_studio.navigation.navigator import Navigator

        note = None
        try:
            if client is not None:
                loading = "" if self._cache.cached(kind) else f"Loading the navigation models ({kind}) — a few seconds…"
                note = client.add_notification(
                    "Navigate", loading or f"Placing the goal: {choice.title}…", loading=True, with_close_button=False
                )
            models = self._cache.get(kind)
            if self._cache.last_load_s is not None:
                untrained = f"; not trained yet: {html.escape(', '.join(models.missing))}" if models.missing else ""
                self._models_note = (
                    f'<div class="sub">models: {kind}, {len(models.controllers)} vertices, {len(models.edges)} edges '
                    f"(loaded in {self._cache.last_load_s:.1f} s){untrained}</div>"
                )
            if note is not None:
                note.body = f"Placing the goal: {choice.title}…"
            with self._lock:
                if generation != self._generation:
                    return
            image = choice.load(self._cache.store)
            started = time.perf_counter()
            goal = models.goal(image)
            refused = models.needs(goal.vertex)
            if refused is not None:
                raise NavigationError(f"{refused}. Not trained yet: {', '.join(models.missing)}")
            log.info("goal placed in %.1f s: %s", time.perf_counter() - started, goal.describe())
            with self._lock:
                if generation != self._generation:
                    return
                session = NavSession(Navigator(models, goal), goal, choice, client_id, 1.0 / self.loop.control_hz)
                self._session = session
                self._preparing = ""
                self._last_highlight = None
            self.loop.set_autopilot(session, source="navigator")
            self.studio.panels["live"].overlay = lambda image: draw_overlay(image, session.snapshot())  # type: ignore[attr-defined]
            if note is not None:
                note.remove()
                note = None
            notify(client, "Navigating", f"{goal.describe()}; press Stop navigating to stop", "green", 6)
        except TngError as exc:
            self._failed(generation, client, str(exc))
        except Exception as exc:
            log.exception("preparing the navigation failed")
            self._failed(generation, client, f"internal error: {type(exc).__name__}: {exc} (see the server log)")
        finally:
            if note is not None:
                note.remove()
            self._draw_status(force=True)
            self._draw_gallery()

    def _failed(self, generation: int, client: viser.ClientHandle | None, message: str) -> None:
        with self._lock:
            if generation == self._generation:
                self._preparing = ""
        said = in_studio_words(message)
        self.train_missing_btn.visible = "Train what navigation needs" in said
        notify(client, "Navigate: goal refused", said, "red", 20)

    def _open_map(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        graph = self.studio.panels.get("Graph")
        graph_map = getattr(graph, "map", None)
        if graph_map is None:
            raise UsageError("Show the plan on the graph map: this studio has no Graph tab")
        graph_map.open()

    def _train_missing(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        train = self.studio.panels.get("Train")
        if train is None:
            raise UsageError("Train what navigation needs: this studio has no Train tab")
        train.train_needed(event.client)  # type: ignore[attr-defined]
        self.train_missing_btn.visible = False

    def _end(self, reason: str, quiet: bool = False) -> None:
        """Stop the current session (if any) and any goal being prepared."""
        with self._lock:
            self._generation += 1
            self._preparing = ""
            session = self._session
        if session is not None and not session.snapshot().outcome:
            session.stop(reason)
            self.loop.clear_autopilot(session)
        self.loop.stop_driving()
        if not quiet:
            self._draw_status(force=True)

    def _stop_clicked(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        s = self._session
        if (s is None or s.snapshot().outcome) and not self._preparing:
            raise UsageError("Stop navigating: the robot is not navigating")
        self._end(f"stopped by client {event.client_id}")
        notify(event.client, "Navigation stopped", "the robot stopped; click a goal image to go again", "gray", 4)

    def _hand_back(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        s = self._session
        if s is None or s.snapshot().outcome:
            raise UsageError("Hand back: the robot is not navigating; click a goal image to send it somewhere")
        if not self.loop.taken_over:
            raise UsageError("Hand back: the navigator is driving already (drive keys or buttons take over from it)")
        if event.client_id is not None and not self.studio.lock.acquire(event.client_id):
            raise UsageError(f"Hand back: client {self.studio.lock.holder} is driving; only they can hand back")
        self.loop.hand_back()
        notify(event.client, "Handed back", "the navigator drives again", "green", 3)

    # ---- refresh ----------------------------------------------------------------------------

    def tick(self) -> None:
        s = self._session
        snap = s.snapshot() if s is not None else None
        if s is not None and snap is not None and snap.outcome and self.loop.autopilot is s:
            self.loop.clear_autopilot(s)
        running = snap is not None and not snap.outcome
        live = self.studio.panels.get("live")
        if not running and live is not None and getattr(live, "overlay", None) is not None:
            live.overlay = None  # type: ignore[attr-defined]
        _set_disabled(self.stop_btn, not (running or bool(self._preparing)))
        _set_disabled(self.hand_back_btn, not (running and self.loop.taken_over != ""))
        if s is not None and snap is not None and snap.outcome and self._announced is not s:
            self._announced = s
            client = self.studio.server.get_clients().get(s.client_id) if s.client_id is not None else None
            if snap.outcome == "arrived":
                notify(client, "Arrived", f"{s.choice.title}: PA {snap.pa:.1f}% in {snap.total_s:.1f} s", "green", 8)
            elif not snap.outcome.startswith("stopped by") and not snap.outcome.startswith("stopped: a new goal"):
                notify(client, "Navigation ended", snap.outcome, "orange", 10)
            self._draw_gallery()
        self._draw_status()
        self._draw_diagram()

    def _draw_status(self, force: bool = False) -> None:
        s = self._session
        snap = s.snapshot() if s is not None else None
        title = s.choice.title if s is not None else ""
        with self._lock:
            preparing = self._preparing
        text = status_html(None if preparing else snap, title, preparing, self._models_note)
        if text == self._last_status and not force:
            return
        self._last_status = text
        self.status.content = text

    def _draw_diagram(self, force: bool = False) -> None:
        s = self._session
        snap = s.snapshot() if s is not None else None
        e = snap.event if snap is not None and not snap.outcome else None
        arrived = snap is not None and snap.outcome == "arrived" and snap.event is not None
        active = e.vertex if e is not None else (snap.event.vertex if arrived and snap is not None else None)
        plan = tuple(e.plan) if e is not None else ()
        legs = tuple((leg.vertex, round(leg.from_m, 1), round(leg.to_m, 1)) for leg in snap.legs) if e is not None and snap else ()
        goal = (s.goal.vertex, round(s.goal.at_m, 1)) if s is not None and (e is not None or arrived) else None
        key = (active, plan, legs, goal)
        if key == self._last_highlight and not force:
            return
        self._last_highlight = key
        view = self._graph_view
        if view is not None:
            self.diagram.content = (
                f'<div class="tng-graph" id="tng-nav-graph">{diagram_svg(view, None, height=220, active=active, plan=plan)}</div>'
            )
        graph = self.studio.panels.get("Graph")
        if graph is not None and hasattr(graph, "set_navigation"):
            graph.set_navigation(active, plan)
        self._draw_3d(active, legs, goal)

    def _draw_3d(self, active: str | None, legs: tuple[tuple[str, float, float], ...], goal: tuple[str, float] | None) -> None:
        scene = self.studio.server.scene
        scene.remove_by_name("/nav")
        view = self._graph_view
        if active is not None and view is not None:
            anchor = next((view.marker(v) for v in view.vertices if v.name == active), None)
            if anchor is not None:
                scene.add_icosphere("/nav/active", radius=0.8, color=hex_rgb(PLAN_COLOR), opacity=0.45, position=(*anchor, MARKER_Z))
                text = f"navigating on {active}" if legs else f"arrived on {active}"
                scene.add_label("/nav/active/label", text, position=(0.0, 0.0, 1.2))
        segments = []
        for vertex, a, b in legs:
            points = self._track(vertex, a, b)
            if len(points) >= 2:
                p = np.array([(x, y, NAV_Z) for x, y in points], np.float32)
                seg = np.stack([p[:-1], p[1:]], axis=1)
                segments.append(seg[np.linalg.norm(seg[:, 1, :2] - seg[:, 0, :2], axis=1) < 1.5])
        if segments:
            scene.add_line_segments("/nav/plan", np.concatenate(segments), colors=hex_rgb(PLAN_COLOR), thickness=0.22)
        if goal is not None:
            xy = self._track_point(*goal)
            if xy is not None:
                scene.add_icosphere("/nav/goal", radius=0.35, color=(47, 158, 68), position=(*xy, 0.6))
                scene.add_label("/nav/goal/label", "goal", position=(0.0, 0.0, 0.6))

    def _track(self, vertex: str, a: float, b: float) -> list[tuple[float, float]]:
        """Display positions (recorded ground truth) along ``vertex`` from ``a`` to ``b`` odometry
        metres (wrapping past the end of a loop)."""
        track = self._tracks.get(vertex)
        if track is None:
            return []
        dist, xy = track
        if b >= a:
            keep = (dist >= a) & (dist <= b)
            return [tuple(p) for p in xy[keep][::2]]
        return [tuple(p) for p in np.concatenate([xy[dist >= a], xy[dist <= b]])[::2]]

    def _track_point(self, vertex: str, at: float) -> tuple[float, float] | None:
        track = self._tracks.get(vertex)
        if track is None or not len(track[0]):
            return None
        i = int(np.argmin(np.abs(track[0] - at)))
        return (float(track[1][i][0]), float(track[1][i][1]))

    def close(self) -> None:
        self._end("stopped: the studio closed", quiet=True)
        self._worker.shutdown(wait=False, cancel_futures=True)
        self._cache.close()
        with self._lock:
            self._reader.close()


__all__ = ["GoalChoice", "NavSession", "NavigatePanel", "draw_overlay", "read_upload", "status_html"]
