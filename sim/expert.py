"""The scripted expert: pure-pursuit driving along a route, optionally with human-like noise.

It sees the simulator's ground-truth pose (it plays the person who knows the building). Later
it records demonstrations, acts as the safety driver and labels states for DAgger. Told that the
robot is stuck (:meth:`Expert.back_out`), it backs out of the contact before following on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.errors import SimError
from sim.geometry import Polyline, wrap_angle
from sim.robot import Command
from sim.world import Pose2D, Route


@dataclass(frozen=True)
class HumanNoise:
    """Slowly varying deviations, as a person driving with a joystick makes them.

    Both are Ornstein-Uhlenbeck processes: ``lateral_sigma`` metres of sideways offset from the
    route and ``speed_jitter`` (a fraction of the route speed), with correlation times in seconds.
    """

    lateral_sigma: float = 0.12  # m; the off-centre states it produces teach recovery (less leaves too few of them)
    lateral_tau: float = 4.0
    speed_jitter: float = 0.08
    speed_tau: float = 2.0

    def __post_init__(self) -> None:
        if not 0 <= self.lateral_sigma <= 0.5:
            raise SimError(f"lateral_sigma={self.lateral_sigma}: expected 0 to 0.5 metres")
        if not 0 <= self.speed_jitter < 0.5:
            raise SimError(f"speed_jitter={self.speed_jitter}: expected a fraction from 0 to 0.5")


@dataclass(frozen=True)
class ExpertConfig:
    lookahead: float = 0.9  # m
    max_w: float = 1.5  # rad/s
    turn_in_place_above: float = math.radians(60)  # heading error that stops forward motion
    preview: float = 1.6  # m of route ahead read to slow down before corners
    min_speed_factor: float = 0.4  # speed fraction in the sharpest corner
    rejoin_distance: float = 1.5  # m off the route: search the whole route again
    # Getting clear of a contact (:meth:`Expert.back_out`): pushing on toward the lane turns the
    # wheels and nothing else, so the expert backs straight out the way it came, far enough to turn
    # on the spot (the Husky's half-diagonal is 0.6 m), then turns toward its target and drives on.
    back_out_m: float = 0.7  # m of true travel backwards
    back_out_speed: float = 0.3  # m/s: slow, the camera does not see behind
    back_out_s: float = 5.0  # s: backing is blocked too (something behind): stop backing and turn
    realign: float = math.radians(15)  # heading error to the target at which it drives on after turning
    realign_s: float = 6.0  # s: a turn that cannot finish (blocked) hands back to pure pursuit


class Expert:
    """Follows one route. Call :meth:`act` with the true pose every control step."""

    def __init__(self, route: Route, config: ExpertConfig | None = None, noise: HumanNoise | None = None, seed: int = 0) -> None:
        self.route = route
        self.line = Polyline.of(route.waypoints, route.closed)
        self.config = config or ExpertConfig()
        self.noise = noise
        self._rng = np.random.default_rng(seed)
        self._s: float | None = None
        self.progress = 0.0  # metres along the route since reset (laps accumulate)
        self._lateral = 0.0
        self._speed = 0.0
        self._recovery: tuple[str, tuple[float, float], float] | None = None  # ("back" | "turn", from xy, seconds in it)

    @property
    def s(self) -> float:
        """Current arc length along the route in metres (wrapped on closed routes)."""
        return 0.0 if self._s is None else self._s

    def reset(self, pose: Pose2D) -> None:
        """Locate the robot on the route anywhere (e.g. to rejoin after a detour)."""
        self._s, _ = self.line.project(pose.xy)
        self.progress = 0.0
        self._recovery = None

    def back_out(self, pose: Pose2D) -> None:
        """The robot is stuck (its caller saw it make no progress): back straight out
        :attr:`ExpertConfig.back_out_m`, turn toward the target, then follow the route again."""
        self._recovery = ("back", pose.xy, 0.0)

    @property
    def recovering(self) -> bool:
        """Backing out of a contact or turning back toward the route (:meth:`back_out`)."""
        return self._recovery is not None

    @property
    def done(self) -> bool:
        """An open route is done at its end; a closed one never is (count laps by progress)."""
        return not self.route.closed and self._s is not None and self._s >= self.line.length - 0.3

    def distance_to_route(self, pose: Pose2D) -> float:
        return self.line.project(pose.xy, near=self._s, window=3.0)[1]

    def act(self, pose: Pose2D, dt: float) -> Command:
        cfg = self.config
        if self._s is None:
            self.reset(pose)
        assert self._s is not None
        s, dist = self.line.project(pose.xy, near=self._s, window=2.0)
        if dist > cfg.rejoin_distance:
            s, dist = self.line.project(pose.xy)
        step = s - self._s
        if self.route.closed:
            step = (step + self.line.length / 2) % self.line.length - self.line.length / 2
        self.progress += step
        self._s = s
        self._advance_noise(dt)
        if self.done:
            return Command(0.0, 0.0)
        target_s = s + cfg.lookahead
        if not self.route.closed:
            target_s = min(target_s, self.line.length)
        target = self.line.point_at(target_s)
        heading = self.line.heading_at(target_s)
        target = target + self._lateral * np.array([-math.sin(heading), math.cos(heading)])
        dx, dy = float(target[0] - pose.x), float(target[1] - pose.y)
        alpha = wrap_angle(math.atan2(dy, dx) - pose.theta)
        distance = max(math.hypot(dx, dy), 1e-3)
        # Slow down ahead of corners: heading change over the preview distance.
        turn = abs(wrap_angle(self.line.heading_at(s + cfg.preview) - self.line.heading_at(s)))
        factor = max(cfg.min_speed_factor, 1.0 - (1.0 - cfg.min_speed_factor) * turn / (math.pi / 2))
        v = self.route.speed * factor * (1.0 + self._speed)
        if self._recovery is not None:
            recovery = self._recover(pose, alpha, dt)
            if recovery is not None:
                return recovery
        if abs(alpha) > cfg.turn_in_place_above:
            return Command(0.0, math.copysign(cfg.max_w * 0.7, alpha))
        # Pure pursuit: curvature of the arc through the target point.
        curvature = 2.0 * math.sin(alpha) / distance
        w = max(-cfg.max_w, min(cfg.max_w, v * curvature))
        if abs(v * curvature) > cfg.max_w:  # keep on the arc when the turn rate saturates
            v = abs(w / curvature)
        return Command(v, w)

    def _recover(self, pose: Pose2D, alpha: float, dt: float) -> Command | None:
        """The command of the recovery under way, or None once it is over."""
        assert self._recovery is not None
        cfg = self.config
        phase, start, seconds = self._recovery
        if phase == "back":
            if math.dist(pose.xy, start) < cfg.back_out_m and seconds < cfg.back_out_s:
                self._recovery = (phase, start, seconds + dt)
                return Command(-cfg.back_out_speed, 0.0)
            phase, seconds = "turn", 0.0
        if abs(alpha) > cfg.realign and seconds < cfg.realign_s:
            self._recovery = (phase, start, seconds + dt)
            return Command(0.0, math.copysign(cfg.max_w * 0.7, alpha))
        self._recovery = None
        return None

    def _advance_noise(self, dt: float) -> None:
        if self.noise is None:
            return
        n = self.noise
        for attr, sigma, tau in (("_lateral", n.lateral_sigma, n.lateral_tau), ("_speed", n.speed_jitter, n.speed_tau)):
            x = getattr(self, attr)
            x += -x * dt / tau + sigma * math.sqrt(2 * dt / tau) * float(self._rng.normal())
            setattr(self, attr, max(-2.5 * sigma, min(2.5 * sigma, x)))
