"""One trip to one goal, as the experiments and the studio run it: the navigator, a person who may
take over, and the accounting of who drove.

:meth:`NavigationSession.step` is called once per control period with the observation and whether
a person drives during it (the studio's operator, the experiments' safety driver). It tells the
navigator when a person takes over and hands back, restarts the controllers' state on a hand-back
(a detection controller's PID must not carry the error it had before the person drove), and counts
the time each drove: percentage autonomy ``PA = 100 · (1 − τ_h / τ)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from sim.robot import STOP, Command, Observation
from tng_studio.navigation.navigator import Navigator
from tng_studio.navigation.states import NavEvent, State

TIMELINE_MAX = 200  # state runs kept for the live view


@dataclass(frozen=True)
class Outcome:
    arrived: bool
    reason: str


class NavigationSession:
    def __init__(self, navigator: Navigator, dt: float, on_event: Callable[[NavEvent, bool], None] | None = None) -> None:
        self.navigator, self.dt, self.on_event = navigator, dt, on_event
        self.person = False
        self.human_s = 0.0
        self.total_s = 0.0
        self.takeovers = 0
        self.timeline: list[list[object]] = []  # [state, seconds], oldest first
        self.event: NavEvent | None = None

    @property
    def state(self) -> State:
        return self.navigator.state

    @property
    def arrived(self) -> bool:
        return self.navigator.state == State.ARRIVED

    @property
    def needs_person(self) -> str | None:
        """Why the navigator asks for a person (stuck, lost), or None."""
        if self.navigator.state in (State.STUCK, State.LOST) and not self.person:
            return self.navigator.message
        return None

    @property
    def pa(self) -> float:
        return 100.0 * (1.0 - self.human_s / self.total_s) if self.total_s > 0 else 100.0

    def step(self, observation: Observation, person: bool) -> tuple[Command, NavEvent]:
        """The navigator's step for ``observation``; ``person``: a person drives this period (their
        command is used, not the one returned)."""
        nav = self.navigator
        if person and not self.person:
            nav.take_over()
            self.takeovers += 1
        command, event = nav.step(observation)
        if self.person and not person:
            nav.hand_back()
            for controller in nav.models.controllers.values():
                reset = getattr(controller, "reset", None)
                if callable(reset):
                    reset()
        self.person = person
        self.total_s += self.dt
        if person:
            self.human_s += self.dt
        if self.timeline and self.timeline[-1][0] == event.state:
            self.timeline[-1][1] = float(self.timeline[-1][1]) + self.dt  # type: ignore[arg-type]
        else:
            self.timeline.append([event.state, self.dt])
            del self.timeline[:-TIMELINE_MAX]
        self.event = event
        if self.on_event is not None:
            self.on_event(event, person)
        return (STOP if self.arrived else command), event
