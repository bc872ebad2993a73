"""What a world is, as frozen dataclasses (metres and radians): walls, openings, doors, posters,
signs, props, light, routes, start poses and pedestrians, and the values the schema allows. The
world file format they are read from is documented in ``sim/worlds/README.md``; the loader is
:mod:`sim.world.loader`."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from sim.errors import WorldError

FORMAT = "tng-world"
VERSION = 1
# The largest world side: the simulator and the top-down map rasterise the whole floor, and no
# indoor building is a kilometre across; larger sizes are typos that would exhaust memory.
MAX_SIZE_M = 1000.0

Vec2 = tuple[float, float]
Color = tuple[float, float, float]
Side = Literal["left", "right"]

WALL_TEXTURES = ("paint", "brick", "panel", "glass", "shopfront")
FLOOR_TEXTURES = ("tiles", "carpet", "concrete", "wood")
PROP_KINDS = ("table", "couch", "cabinet", "plant", "box", "chair", "shelf", "counter", "bench")
POSTER_STYLES = ("abstract", "chart", "photo", "notice", "shop")


@dataclass(frozen=True)
class Pose2D:
    """A planar pose: position in metres, heading in radians (0 = east, counter-clockwise)."""

    x: float
    y: float
    theta: float

    @property
    def xy(self) -> Vec2:
        return (self.x, self.y)


@dataclass(frozen=True)
class Floor:
    name: str
    min: Vec2
    max: Vec2
    texture: str
    color: Color


@dataclass(frozen=True)
class Wall:
    """A straight wall between two points; ``left`` is the side to the left of from→to."""

    name: str
    start: Vec2
    end: Vec2
    thickness: float
    height: float
    texture: str
    left_color: Color
    right_color: Color

    @property
    def length(self) -> float:
        return math.dist(self.start, self.end)

    @property
    def direction(self) -> Vec2:
        length = self.length
        return ((self.end[0] - self.start[0]) / length, (self.end[1] - self.start[1]) / length)

    def point_at(self, s: float) -> Vec2:
        """The point ``s`` metres along the wall's centre line."""
        dx, dy = self.direction
        return (self.start[0] + dx * s, self.start[1] + dy * s)


@dataclass(frozen=True)
class Opening:
    """A gap cut through a wall, centred ``at`` metres from the wall's start."""

    wall: str
    at: float
    width: float


@dataclass(frozen=True)
class Door:
    """A closed door drawn on one side of a wall (the wall stays solid), with an optional sign."""

    wall: str
    side: Side
    at: float
    width: float
    color: Color
    sign: str | None


@dataclass(frozen=True)
class Poster:
    wall: str
    side: Side
    at: float
    z: float
    size: Vec2
    style: str
    seed: int
    text: str | None


@dataclass(frozen=True)
class Sign:
    wall: str
    side: Side
    at: float
    z: float
    text: str


@dataclass(frozen=True)
class Prop:
    """Furniture as an oriented box footprint: ``size`` is (length along heading, width, height)."""

    kind: str
    pose: Pose2D
    size: tuple[float, float, float]
    color: Color


@dataclass(frozen=True)
class Lighting:
    """The renderer's single directional light (TinyRenderer supports one) plus ambient."""

    direction: tuple[float, float, float]
    color: Color
    ambient: float
    diffuse: float
    specular: float


@dataclass(frozen=True)
class Route:
    name: str
    closed: bool
    speed: float
    waypoints: tuple[Vec2, ...]
    color: Color
    description: str


@dataclass(frozen=True)
class Start:
    name: str
    pose: Pose2D


@dataclass(frozen=True)
class Pedestrian:
    name: str
    path: tuple[Vec2, ...]
    speed: float
    closed: bool


@dataclass(frozen=True)
class World:
    name: str
    description: str
    seed: int
    size: Vec2
    floors: tuple[Floor, ...]
    walls: tuple[Wall, ...]
    openings: tuple[Opening, ...]
    doors: tuple[Door, ...]
    posters: tuple[Poster, ...]
    signs: tuple[Sign, ...]
    props: tuple[Prop, ...]
    lighting: Lighting
    routes: tuple[Route, ...]
    starts: tuple[Start, ...]
    pedestrians: tuple[Pedestrian, ...]

    def wall(self, name: str) -> Wall:
        for wall in self.walls:
            if wall.name == name:
                return wall
        raise WorldError(f"world {self.name!r} has no wall named {name!r}")

    def route(self, name: str) -> Route:
        for route in self.routes:
            if route.name == name:
                return route
        known = ", ".join(r.name for r in self.routes)
        raise WorldError(f"world {self.name!r} has no route {name!r}; its routes are: {known}")

    def start(self, name: str) -> Start:
        for start in self.starts:
            if start.name == name:
                return start
        known = ", ".join(s.name for s in self.starts)
        raise WorldError(f"world {self.name!r} has no start pose {name!r}; its starts are: {known}")

    def solid_spans(self, wall: Wall) -> list[tuple[float, float]]:
        """The [s0, s1] intervals (metres along the wall) that are not cut by an opening."""
        cuts = sorted((o.at - o.width / 2, o.at + o.width / 2) for o in self.openings if o.wall == wall.name)
        spans, s = [], 0.0
        for a, b in cuts:
            if a > s:
                spans.append((s, a))
            s = max(s, b)
        if s < wall.length:
            spans.append((s, wall.length))
        return spans
