"""One trip to one goal in the studio: the navigator installed as the simulator loop's autopilot
(:class:`NavSession`, stepped on the simulator thread) and the consistent copy of its state the UI
reads (:class:`NavSnapshot`)."""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Any

from sim.robot import Command, Observation
from tng_studio.studio.goal_cards import GoalChoice

log = logging.getLogger(__name__)

TIMELINE_MAX = 12  # the states shown in the readout's timeline (the newest)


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
