"""The robot as the navigation framework sees it: what it senses (:class:`Observation`: the camera
image and wheel odometry), what it is told (:class:`Command`), its camera (:class:`CameraSpec`) and
footprint, and the interface that drives it (:class:`Robot`). Plain data and a protocol, no
simulator: the framework imports these from here, and only an experiment or a recorder, which runs
the simulator, imports :mod:`sim.sim` (:class:`sim.sim.Sim` implements :class:`Robot`; a real robot's
driver would too).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

ROBOT_LENGTH, ROBOT_WIDTH = 0.99, 0.67  # the Husky's footprint in metres, wheels and bumpers included
ROBOT_FOOTPRINT = (ROBOT_LENGTH, ROBOT_WIDTH)


@dataclass(frozen=True)
class Command:
    """A motion command: forward speed ``v`` in m/s and turn rate ``w`` in rad/s (left positive)."""

    v: float = 0.0
    w: float = 0.0


STOP = Command(0.0, 0.0)


@dataclass(frozen=True)
class Odometry:
    """Wheel odometry integrated from the wheel encoders, in the frame the robot had at reset."""

    x: float
    y: float
    theta: float
    distance: float  # metres travelled (path length)
    v: float  # m/s, over the last control period
    w: float  # rad/s


@dataclass(frozen=True)
class Observation:
    """What the robot senses after a step."""

    image: np.ndarray  # (height, width, 3) uint8 RGB
    odometry: Odometry
    t: float  # seconds since reset
    step: int


@dataclass(frozen=True)
class CameraSpec:
    """The onboard camera: ``width`` x ``height`` pixels, horizontal field of view in degrees,
    mounted ``forward`` metres ahead of the robot's centre at ``height_m`` above the floor."""

    width: int = 160
    height: int = 120
    hfov_deg: float = 70.58
    height_m: float = 0.5
    forward: float = 0.42
    pitch_deg: float = 0.0
    near: float = 0.05
    far: float = 60.0

    @property
    def vfov_deg(self) -> float:
        return math.degrees(2 * math.atan(math.tan(math.radians(self.hfov_deg) / 2) * self.height / self.width))


@runtime_checkable
class Robot(Protocol):
    """A robot the framework can drive: one :meth:`step` per control period of ``dt`` seconds, each
    returning what the robot then senses, through a camera described by ``camera``."""

    @property
    def dt(self) -> float: ...

    @property
    def camera(self) -> CameraSpec: ...

    def step(self, command: Command) -> Observation: ...
