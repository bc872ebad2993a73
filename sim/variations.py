"""Variations: "four weeks later" and other named changes applied to any world without editing
its file. Lighting changes, furniture is moved, removed or added, posters are replaced and people
walk the corridors; walls, doors and routes stay where they are.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from sim.errors import WorldError
from sim.geometry import Polyline, offset_polyline, rectangle_corners, rectangles_clearance
from sim.world import POSTER_STYLES, Color, Lighting, Pedestrian, Pose2D, Poster, Prop, World

ROUTE_KEEP_CLEAR = 0.75  # metres from a route's line to any moved or added furniture
PEDESTRIAN_OFFSET = 0.85  # metres to the left of a route: people meet the robot keeping right


@dataclass(frozen=True)
class Variation:
    """A named set of changes; every field's zero value leaves that aspect alone."""

    name: str
    description: str
    light_direction: tuple[float, float, float] | None = None
    light_color: Color | None = None
    ambient_scale: float = 1.0
    diffuse_scale: float = 1.0
    prop_shift: float = 0.0  # metres, largest displacement of a piece of furniture
    prop_turn_deg: float = 0.0  # degrees, largest rotation
    remove_props: float = 0.0  # fraction of furniture taken away
    add_props: int = 0  # pieces of furniture (boxes, plants, chairs) brought in
    replace_posters: float = 0.0  # fraction of posters replaced by new ones
    pedestrians: int = 0  # people walking along the routes (opposite direction, to the robot's left)
    pedestrian_speed: float = 1.1  # m/s


PRESETS: dict[str, Variation] = {
    v.name: v
    for v in (
        Variation("none", "the world as authored"),
        Variation(
            "four-weeks-later",
            "the paper's revisit: low warm sun, furniture moved and some of it gone or new, posters changed, a few people walking",
            light_direction=(-0.6, 0.2, 0.5),
            light_color=(1.0, 0.88, 0.72),
            ambient_scale=0.85,
            diffuse_scale=1.25,
            prop_shift=0.5,
            prop_turn_deg=25.0,
            remove_props=0.15,
            add_props=4,
            replace_posters=0.4,
            pedestrians=3,
        ),
        Variation(
            "workday",
            "office hours: people walking the corridors, slightly brighter light",
            ambient_scale=1.05,
            pedestrians=6,
        ),
        Variation(
            "evening",
            "lighting only: dim, orange light from the other side",
            light_direction=(-0.3, -0.7, 0.6),
            light_color=(1.0, 0.78, 0.55),
            ambient_scale=0.7,
            diffuse_scale=0.9,
        ),
        Variation(
            "rearranged",
            "furniture only: moved, some removed, some added",
            prop_shift=0.6,
            prop_turn_deg=35.0,
            remove_props=0.2,
            add_props=5,
        ),
    )
}


def variation_names() -> list[str]:
    return list(PRESETS)


def apply_variation(world: World, variation: str | Variation, seed: int = 0) -> World:
    """A copy of ``world`` changed by a preset name or a :class:`Variation`, deterministic for a seed."""
    if isinstance(variation, str):
        if variation not in PRESETS:
            raise WorldError(f"variation {variation!r}: unknown; choose one of {', '.join(PRESETS)}")
        variation = PRESETS[variation]
    rng = np.random.default_rng([seed, len(variation.name), *variation.name.encode()])
    guard = _Guard(world)
    return dataclasses.replace(
        world,
        lighting=_lighting(world.lighting, variation),
        props=_props(world, variation, rng, guard),
        posters=_posters(world.posters, variation, rng),
        pedestrians=world.pedestrians + _pedestrians(world, variation, rng),
    )


def _lighting(light: Lighting, v: Variation) -> Lighting:
    return Lighting(
        direction=v.light_direction or light.direction,
        color=v.light_color or light.color,
        ambient=float(np.clip(light.ambient * v.ambient_scale, 0.0, 1.0)),
        diffuse=float(np.clip(light.diffuse * v.diffuse_scale, 0.0, 1.0)),
        specular=light.specular,
    )


class _Guard:
    """Checks that furniture stays off the routes and out of the walls."""

    def __init__(self, world: World) -> None:
        self.world = world
        pts = []
        for route in world.routes:
            line = Polyline.of(route.waypoints, route.closed)
            pts += [line.point_at(float(s)) for s in np.arange(0.0, line.length, 0.25)]
        self.route_points = np.array(pts) if pts else np.zeros((0, 2))
        walls = []
        for wall in world.walls:
            yaw = math.atan2(wall.direction[1], wall.direction[0])
            for s0, s1 in world.solid_spans(wall):
                cx, cy = wall.point_at((s0 + s1) / 2)
                walls.append(rectangle_corners(cx, cy, yaw, s1 - s0, wall.thickness))
        self.walls = np.array(walls)

    def route_distance(self, prop: Prop) -> float:
        if len(self.route_points) == 0:
            return math.inf
        # Distance from route points to the prop's rectangle, in the prop's frame.
        c, s = math.cos(prop.pose.theta), math.sin(prop.pose.theta)
        rel = self.route_points - np.array(prop.pose.xy)
        local = np.stack([rel[:, 0] * c + rel[:, 1] * s, -rel[:, 0] * s + rel[:, 1] * c], axis=1)
        half = np.array(prop.size[:2]) / 2
        outside = np.maximum(np.abs(local) - half, 0.0)
        return float(np.linalg.norm(outside, axis=1).min())

    def fits(self, prop: Prop, keep_clear: float, others: list[Prop]) -> bool:
        rect = rectangle_corners(prop.pose.x, prop.pose.y, prop.pose.theta, prop.size[0], prop.size[1])
        if not (rect[:, 0].min() >= 0 and rect[:, 0].max() <= self.world.size[0]):
            return False
        if not (rect[:, 1].min() >= 0 and rect[:, 1].max() <= self.world.size[1]):
            return False
        if len(self.walls) and rectangles_clearance(rect, self.walls) < 0.02:
            return False
        if others:
            rects = np.array([rectangle_corners(o.pose.x, o.pose.y, o.pose.theta, o.size[0], o.size[1]) for o in others])
            if rectangles_clearance(rect, rects) < 0.05:
                return False
        return self.route_distance(prop) >= keep_clear and self._on_floor(prop)

    def _on_floor(self, prop: Prop) -> bool:
        if not self.world.floors:
            return True
        x, y = prop.pose.xy
        return any(f.min[0] <= x <= f.max[0] and f.min[1] <= y <= f.max[1] for f in self.world.floors)


def _props(world: World, v: Variation, rng: np.random.Generator, guard: _Guard) -> tuple[Prop, ...]:
    kept = [p for p in world.props if rng.random() >= v.remove_props]
    out: list[Prop] = []
    for i, prop in enumerate(kept):
        moved = prop
        if v.prop_shift > 0 or v.prop_turn_deg > 0:
            # Never closer to a route than the author put it, nor closer than ROUTE_KEEP_CLEAR.
            keep = min(guard.route_distance(prop), ROUTE_KEEP_CLEAR)
            others = out + kept[i + 1 :]
            for _ in range(20):
                angle, r = rng.uniform(0, 2 * math.pi), rng.uniform(0, v.prop_shift)
                trial = dataclasses.replace(
                    prop,
                    pose=Pose2D(
                        prop.pose.x + r * math.cos(angle),
                        prop.pose.y + r * math.sin(angle),
                        prop.pose.theta + math.radians(rng.uniform(-v.prop_turn_deg, v.prop_turn_deg)),
                    ),
                )
                if guard.fits(trial, keep, others):
                    moved = trial
                    break
        out.append(moved)
    if v.add_props and world.floors:
        areas = np.array([(f.max[0] - f.min[0]) * (f.max[1] - f.min[1]) for f in world.floors])
        kinds = [
            ("box", (0.5, 0.4, 0.45)),
            ("plant", (0.45, 0.45, 1.2)),
            ("chair", (0.5, 0.5, 0.9)),
            ("cabinet", (0.9, 0.45, 1.0)),
        ]
        added, attempts = 0, 0
        while added < v.add_props and attempts < 400:
            attempts += 1
            f = world.floors[int(rng.choice(len(areas), p=areas / areas.sum()))]
            kind, size = kinds[int(rng.integers(len(kinds)))]
            pose = Pose2D(rng.uniform(f.min[0], f.max[0]), rng.uniform(f.min[1], f.max[1]), rng.uniform(-math.pi, math.pi))
            color: Color = tuple(float(c) for c in rng.uniform(0.2, 0.8, 3))  # type: ignore[assignment]
            prop = Prop(kind=kind, pose=pose, size=size, color=color)
            if guard.fits(prop, ROUTE_KEEP_CLEAR, out):
                out.append(prop)
                added += 1
    return tuple(out)


def _posters(posters: tuple[Poster, ...], v: Variation, rng: np.random.Generator) -> tuple[Poster, ...]:
    out = []
    for p in posters:
        if rng.random() < v.replace_posters:
            p = dataclasses.replace(p, seed=int(rng.integers(1 << 30)), style=str(rng.choice(POSTER_STYLES[:4])), text=None)
        out.append(p)
    return tuple(out)


def _pedestrians(world: World, v: Variation, rng: np.random.Generator) -> tuple[Pedestrian, ...]:
    if v.pedestrians <= 0 or not world.routes:
        return ()
    people = []
    for k in range(v.pedestrians):
        route = world.routes[k % len(world.routes)]
        # Walk against the route's direction, offset to its left, as people keeping right do.
        path = offset_polyline(route.waypoints[::-1], route.closed, -PEDESTRIAN_OFFSET)
        people.append(
            Pedestrian(
                name=f"{v.name}-person-{k + 1}",
                path=path,
                speed=float(v.pedestrian_speed * rng.uniform(0.85, 1.15)),
                closed=route.closed,
            )
        )
    return tuple(people)
