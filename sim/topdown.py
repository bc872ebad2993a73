"""Top-down maps of worlds (PNG-ready RGB arrays): floors, walls, doors, furniture, posters,
routes with direction arrows, start poses, pedestrians and optional driven paths."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from sim.errors import WorldError
from sim.geometry import Polyline, rectangle_corners
from sim.world import Color, World

# A map is one RGB array in memory: 100 Mpx is 300 MB, more than a map of any building needs.
MAX_MAP_PIXELS = 100_000_000
MAX_PX_PER_M = 1000.0


@dataclass(frozen=True)
class PathOverlay:
    """A driven path to draw: points in metres and a colour (RGB 0..1)."""

    points: Sequence[tuple[float, float]]
    color: Color
    thickness: int = 2


class MapCanvas:
    """Converts world metres to pixels (y up in the world, down in the image)."""

    def __init__(self, world: World, px_per_m: float = 20.0, margin_px: int = 30) -> None:
        self.world, self.scale, self.margin = world, px_per_m, margin_px
        if not (isinstance(px_per_m, int | float) and math.isfinite(px_per_m) and 0 < px_per_m <= MAX_PX_PER_M):
            raise WorldError(f"map scale {px_per_m!r} pixels per metre: expected a number above 0 and at most {MAX_PX_PER_M:g}")
        w = int(world.size[0] * px_per_m) + 2 * margin_px
        h = int(world.size[1] * px_per_m) + 2 * margin_px + 40
        if w * h > MAX_MAP_PIXELS:
            raise WorldError(
                f"map of {world.name!r}: {w}×{h} pixels at {px_per_m:g} px/m is over {MAX_MAP_PIXELS / 1e6:g} Mpx; "
                f"lower the scale (at most {math.sqrt(MAX_MAP_PIXELS / (world.size[0] * world.size[1])):.1f} px/m for this world)"
            )
        self.image = np.full((h, w, 3), 250, np.uint8)

    def px(self, x: float, y: float) -> tuple[int, int]:
        return (
            round(self.margin + x * self.scale),
            round(self.margin + (self.world.size[1] - y) * self.scale),
        )

    def poly(self, pts: np.ndarray) -> np.ndarray:
        return np.array([self.px(float(x), float(y)) for x, y in pts], np.int32)


def _rgb(color: Color, k: float = 1.0) -> tuple[int, int, int]:
    return tuple(int(np.clip(c * 255 * k, 0, 255)) for c in color)  # type: ignore[return-value]


def render_map(
    world: World,
    px_per_m: float = 20.0,
    paths: Sequence[PathOverlay] = (),
    show_routes: bool = True,
    title: str | None = None,
) -> np.ndarray:
    """Draw ``world`` from above. Returns an RGB uint8 image."""
    cv = MapCanvas(world, px_per_m)
    img = cv.image
    for f in world.floors:
        corners = np.array([f.min, (f.max[0], f.min[1]), f.max, (f.min[0], f.max[1])])
        cv2.fillPoly(img, [cv.poly(corners)], _rgb(f.color, 1.15), cv2.LINE_AA)
    for prop in world.props:
        corners = rectangle_corners(prop.pose.x, prop.pose.y, prop.pose.theta, prop.size[0], prop.size[1])
        cv2.fillPoly(img, [cv.poly(corners)], _rgb(prop.color), cv2.LINE_AA)
        cv2.polylines(img, [cv.poly(corners)], True, (60, 60, 60), 1, cv2.LINE_AA)
    for wall in world.walls:
        yaw = math.atan2(wall.direction[1], wall.direction[0])
        for s0, s1 in world.solid_spans(wall):
            cx, cy = wall.point_at((s0 + s1) / 2)
            corners = rectangle_corners(cx, cy, yaw, s1 - s0, max(wall.thickness, 2.5 / px_per_m))
            cv2.fillPoly(img, [cv.poly(corners)], (40, 40, 45), cv2.LINE_AA)
    for door in world.doors:
        wall = world.wall(door.wall)
        nx, ny = -wall.direction[1], wall.direction[0]
        side = 1 if door.side == "left" else -1
        a = np.array(wall.point_at(door.at - door.width / 2)) + side * 0.12 * np.array([nx, ny])
        b = np.array(wall.point_at(door.at + door.width / 2)) + side * 0.12 * np.array([nx, ny])
        cv2.line(img, cv.px(*a), cv.px(*b), _rgb(door.color), max(2, int(px_per_m * 0.12)), cv2.LINE_AA)
    for poster in world.posters:
        wall = world.wall(poster.wall)
        nx, ny = -wall.direction[1], wall.direction[0]
        side = 1 if poster.side == "left" else -1
        c = np.array(wall.point_at(poster.at)) + side * 0.12 * np.array([nx, ny])
        cv2.circle(img, cv.px(*c), max(1, int(px_per_m * 0.08)), (200, 60, 160), -1, cv2.LINE_AA)
    if show_routes:
        for route in world.routes:
            _draw_route(cv, route.waypoints, route.closed, route.color, route.name)
    for start in world.starts:
        p = start.pose
        tip = (p.x + 0.7 * math.cos(p.theta), p.y + 0.7 * math.sin(p.theta))
        cv2.circle(img, cv.px(p.x, p.y), 5, (20, 20, 20), 1, cv2.LINE_AA)
        cv2.arrowedLine(img, cv.px(p.x, p.y), cv.px(*tip), (20, 20, 20), 1, cv2.LINE_AA, tipLength=0.4)
    for ped in world.pedestrians:
        cv2.polylines(img, [cv.poly(np.array(ped.path))], ped.closed, (150, 150, 150), 1, cv2.LINE_AA)
        cv2.circle(img, cv.px(*ped.path[0]), 4, (90, 90, 90), -1, cv2.LINE_AA)
    for path in paths:
        if len(path.points) > 1:
            cv2.polylines(img, [cv.poly(np.array(path.points))], False, _rgb(path.color), path.thickness, cv2.LINE_AA)
    _scale_bar(cv, title or f"{world.name}: {world.size[0]:g} m x {world.size[1]:g} m")
    return img


def _draw_route(cv: MapCanvas, waypoints: Sequence[tuple[float, float]], closed: bool, color: Color, name: str) -> None:
    line = Polyline.of(list(waypoints), closed)
    img = cv.image
    pts = cv.poly(line.points)
    cv2.polylines(img, [pts], False, _rgb(color), 3, cv2.LINE_AA)
    spacing = 6.0
    for s in np.arange(spacing / 2, line.length, spacing):
        a, b = line.point_at(float(s) - 0.4), line.point_at(float(s) + 0.4)
        cv2.arrowedLine(img, cv.px(*a), cv.px(*b), _rgb(color, 0.7), 2, cv2.LINE_AA, tipLength=0.9)
    x, y = line.point_at(0.0)
    cv2.circle(img, cv.px(x, y), 7, _rgb(color), -1, cv2.LINE_AA)
    org = cv.px(x, y)
    cv2.putText(img, name, (org[0] + 9, org[1] - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 4, cv2.LINE_AA)
    cv2.putText(img, name, (org[0] + 9, org[1] - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.6, _rgb(color, 0.8), 2, cv2.LINE_AA)


def _scale_bar(cv: MapCanvas, title: str) -> None:
    img = cv.image
    h = img.shape[0]
    x0, y0 = cv.margin, h - 22
    x1 = x0 + int(5 * cv.scale)
    cv2.line(img, (x0, y0), (x1, y0), (20, 20, 20), 3)
    cv2.putText(img, "5 m", (x1 + 6, y0 + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (20, 20, 20), 1, cv2.LINE_AA)
    cv2.putText(img, title, (x1 + 60, y0 + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (20, 20, 20), 1, cv2.LINE_AA)


def save_png(image: np.ndarray, path: str) -> None:
    """Write an RGB image as PNG."""
    if not cv2.imwrite(path, image[:, :, ::-1]):
        raise OSError(f"could not write {path}")
