"""What the navigator perceives in one step, computed once: the decisions read this record.

:class:`Perception` encodes the frame (pooled features and the trajectory classifier ``g``),
measures the odometry's motion since the last step, moves and weighs the localiser's belief, and
asks :class:`ViewMotion` whether the robot is stuck.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from sim.geometry import wrap_angle
from sim.robot import CameraSpec, Command, Observation, Odometry
from tng_studio.navigation.localiser import Estimate, Localiser
from tng_studio.navigation.needs import NavigatorModels


@dataclass(frozen=True)
class PerceptionSettings:
    # Stuck: for at least stuck_s the navigator commanded at least stuck_min_v forward...
    stuck_s: float = 3.0
    stuck_min_v: float = 0.05
    # ...and the wheels moved less than this (motors that stall against an obstacle)...
    wheels_still_m: float = 0.05
    # ...or, within the last stuck_max_s, they turned at least wheels_turned_m while the camera's
    # view changed by less than view_change (median over the pixels of a 32x24 grey thumbnail, in
    # grey levels): wheels that slip against a wall. The median ignores a person walking across
    # part of the view; driving that far, even towards a plain wall, moves the floor's edge and the
    # walls' corners across most of the view.
    wheels_turned_m: float = 0.5
    stuck_max_s: float = 10.0
    view_change: float = 1.0
    # ...and that for this long without a break: driving along a plain stretch the view can change
    # that little for a moment (at most 0.5 s in 14 routes of three buildings), pressed against a
    # wall it does not change at all.
    still_confirm_s: float = 1.5
    # Turning in place faster than this (rad/s, with under 0.1 m/s forward) the camera sweeps
    # between corridors: the localiser does not weigh those views.
    turning_rate: float = 0.35


@dataclass(frozen=True)
class Percept:
    observation: Observation
    encoded: Any  # EncoderOutput
    pooled: np.ndarray  # (D,)
    probabilities: dict[str, float]  # g
    advance_m: float  # metres driven forward (negative: backward) since the last step, by odometry
    turned: float  # radians turned since the last step (+ left)
    estimate: Estimate
    stuck: str | None  # why the robot is stuck, or None
    people: tuple[Any, ...] = ()  # the people in view (learning.people.Person), when the models have a people head

    @property
    def odometry(self) -> Odometry:
        return self.observation.odometry

    @property
    def t(self) -> float:
        return self.observation.t


class ViewMotion:
    """Whether commanded motion moves the robot: its wheels (odometry) and its view (the camera)."""

    def __init__(self, settings: PerceptionSettings) -> None:
        self.settings = settings
        self._history: deque[tuple[float, float, np.ndarray, float]] = deque()
        self._still_since: float | None = None  # since when the wheels turn and the view does not change

    def forget(self) -> None:
        self._history.clear()
        self._still_since = None

    def update(self, t: float, distance: float, image: np.ndarray, commanded_v: float) -> str | None:
        """Add this step (``commanded_v``: the command that led to it); why the robot is stuck, or None."""
        s = self.settings
        thumb = cv2.resize(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), (32, 24), interpolation=cv2.INTER_AREA).astype(np.float32)
        self._history.append((t, distance, thumb, commanded_v))
        while t - self._history[0][0] > s.stuck_max_s:
            self._history.popleft()
        history = list(self._history)
        # the run of steps, newest first, during which forward motion was commanded
        run = 0
        while run < len(history) - 1 and history[-1 - run][3] >= s.stuck_min_v:
            run += 1
        oldest = history[-1 - run]
        if run == 0 or t - oldest[0] < s.stuck_s - 1e-6:
            self._still_since = None
            return None
        v = float(np.mean([h[3] for h in history[-run:]]))
        since = [h for h in history[-1 - run :] if t - h[0] >= s.stuck_s - 1e-6]
        moved = distance - since[-1][1]
        if moved < s.wheels_still_m:
            return f"commanded {v:.2f} m/s, the wheels moved {moved:.2f} m in {t - since[-1][0]:.0f} s"
        far = [h for h in since if distance - h[1] >= s.wheels_turned_m]
        if not far or float(np.median(np.abs(thumb - far[-1][2]))) >= s.view_change:
            self._still_since = None
            return None
        t0, d0 = far[-1][0], far[-1][1]  # the newest step the wheels have turned wheels_turned_m since
        self._still_since = t if self._still_since is None else self._still_since
        if t - self._still_since < s.still_confirm_s - 1e-6:
            return None
        return f"commanded {v:.2f} m/s, the wheels turned {distance - d0:.1f} m in {t - t0:.0f} s but the camera's view did not change"


class Perception:
    def __init__(
        self, models: NavigatorModels, localiser: Localiser, settings: PerceptionSettings | None = None, camera: CameraSpec | None = None
    ) -> None:
        self.models, self.localiser = models, localiser
        self.settings = settings or PerceptionSettings()
        self.motion = ViewMotion(self.settings)
        self.hfov_deg = (camera or CameraSpec()).hfov_deg  # the robot's camera: a goal's spread is an angle
        self.commanded = Command(0.0, 0.0)  # the navigator's last command (it sets it)
        self._odometry: Odometry | None = None
        self._t: float | None = None

    def forget_motion(self) -> None:
        """A person drives (or stopped driving): the stuck check starts again."""
        self.motion.forget()

    def perceive(self, observation: Observation) -> Percept:
        s = self.settings
        encoded = self.models.encoder.encode(observation.image[None])
        pooled = np.asarray(encoded.pooled[0])
        probs = self.models.probabilities(encoded)
        odo = observation.odometry
        advance = _advance(self._odometry, odo) if self._odometry is not None else 0.0
        turned = wrap_angle(odo.theta - self._odometry.theta) if self._odometry is not None else 0.0
        dt = max(observation.t - self._t, 1e-3) if self._t is not None else 0.1
        self._odometry, self._t = odo, observation.t
        in_place = abs(turned) / dt > s.turning_rate and abs(advance) / dt < 0.1
        self.localiser.move(advance)
        self.localiser.weigh(pooled, probs, observation.t, turning=in_place)
        stuck = self.motion.update(observation.t, odo.distance, observation.image, self.commanded.v) if observation.image.size else None
        head = self.models.people
        people = tuple(head.detect(encoded)[0]) if head is not None else ()
        return Percept(observation, encoded, pooled, probs, advance, turned, self.localiser.estimate(), stuck, people)


def _advance(before: Odometry, after: Odometry) -> float:
    """Metres driven forward (negative: backward) from one odometry reading to the next, along the
    heading between them."""
    theta = before.theta + wrap_angle(after.theta - before.theta) / 2.0
    return (after.x - before.x) * math.cos(theta) + (after.y - before.y) * math.sin(theta)
