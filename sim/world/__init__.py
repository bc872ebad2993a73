"""Worlds as data: the JSON schema, its validating loader and the frozen dataclasses it yields.

A world file (``sim/worlds/<name>.json``) describes an indoor environment in metres, with the
origin at the lower-left corner of its ``size`` rectangle, x to the east and y to the north.
Angles in files are degrees (people write them); angles in the dataclasses are radians. The schema
is documented in ``sim/worlds/README.md``. :mod:`~sim.world.model` holds the dataclasses and the
values the schema allows, :mod:`~sim.world.loader` reads and validates a file into them. Import
from ``sim.world``.
"""

from __future__ import annotations

from sim.world.loader import WORLDS_DIR, bundled_worlds, load_world, parse_world
from sim.world.model import (
    FLOOR_TEXTURES,
    FORMAT,
    MAX_SIZE_M,
    POSTER_STYLES,
    PROP_KINDS,
    VERSION,
    WALL_TEXTURES,
    Color,
    Door,
    Floor,
    Lighting,
    Opening,
    Pedestrian,
    Pose2D,
    Poster,
    Prop,
    Route,
    Side,
    Sign,
    Start,
    Vec2,
    Wall,
    World,
)

__all__ = [
    "FLOOR_TEXTURES",
    "FORMAT",
    "MAX_SIZE_M",
    "POSTER_STYLES",
    "PROP_KINDS",
    "VERSION",
    "WALL_TEXTURES",
    "WORLDS_DIR",
    "Color",
    "Door",
    "Floor",
    "Lighting",
    "Opening",
    "Pedestrian",
    "Pose2D",
    "Poster",
    "Prop",
    "Route",
    "Side",
    "Sign",
    "Start",
    "Vec2",
    "Wall",
    "World",
    "bundled_worlds",
    "load_world",
    "parse_world",
]
