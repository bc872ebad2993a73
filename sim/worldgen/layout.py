"""What a layout is drawn with: solid blocks, floor areas and the layout of a building
(:class:`Layout`), the plane geometry they use, and the document pieces (routes, props) a layout
writes directly. Lengths in metres, angles in degrees (as the world file has them)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

LANE_M = 0.3  # keep-right: route lines are this far right of the corridor's centre line
Rect = tuple[float, float, float, float]  # x0, y0, x1, y1
Pt = tuple[float, float]


@dataclass
class Block:
    """Solid: a block of rooms, a core or a glass box. Its walls are built where it faces a floor."""

    name: str
    rects: list[Rect]
    texture: str = "paint"
    color: str = "#d9d4c7"  # the side facing the floor
    thickness: float = 0.15
    height: float = 2.6
    doors: str = ""  # door sign prefix ("Room ", "Lab 1.0"), numbered from first_room; empty: no doors by rule
    door_every: float = 4.5
    door_width: float = 0.9
    door_color: str = "#8a5a32"
    first_room: int = 1


@dataclass
class Area:
    """A floor rectangle (corridor, room, open area); walls facing it are painted ``wall_color``."""

    name: str
    rect: Rect
    texture: str
    color: str
    wall_color: str | None = None  # None: the block's colour
    posters: float = 0.0  # posters per metre of wall facing it (rule-placed)
    poster_styles: tuple[str, ...] = ("abstract", "chart", "photo", "notice")


@dataclass
class Layout:
    name: str
    description: str
    seed: int
    size: Pt
    outline: Rect
    outline_color: dict[str, str]  # side ("s", "e", "n", "w"), or "side|area", -> colour of the outer wall's inside
    outline_texture: dict[str, str]  # the same keys -> texture (default paint)
    outline_thickness: float
    blocks: list[Block]
    areas: list[Area]
    lighting: dict[str, Any]
    extra_walls: list[dict[str, Any]] = field(default_factory=list)
    props: list[dict[str, Any]] = field(default_factory=list)
    signs: list[tuple[Pt, str, str, float]] = field(default_factory=list)  # (point on a wall, facing area, text, z)
    posters: list[tuple[Pt, str, dict[str, Any]]] = field(default_factory=list)  # (point, facing area, poster fields)
    doors: list[tuple[Pt, str, dict[str, Any]]] = field(default_factory=list)  # (point, facing area, door fields)
    routes: list[dict[str, Any]] = field(default_factory=list)
    starts: list[dict[str, Any]] = field(default_factory=list)
    pedestrians: list[dict[str, Any]] = field(default_factory=list)
    no_decor: list[Rect] = field(default_factory=list)  # wall stretches inside these get no rule-placed decoration


# ---- geometry -----------------------------------------------------------------------------------


def rounded(v: float) -> float:
    return round(v + 0.0, 3)


def inside(p: Pt, r: Rect) -> bool:
    return r[0] - 1e-9 <= p[0] <= r[2] + 1e-9 and r[1] - 1e-9 <= p[1] <= r[3] + 1e-9


def offset_right(points: list[Pt], d: float = LANE_M) -> list[Pt]:
    """A closed polyline shifted ``d`` metres to its right, mitred corners (as sim.geometry.offset_polyline)."""
    n, out = len(points), []
    for i in range(n):
        p, a, b = points[i], points[i - 1], points[(i + 1) % n]
        d0 = unit((p[0] - a[0], p[1] - a[1]))
        d1 = unit((b[0] - p[0], b[1] - p[1]))
        n0, n1 = (d0[1] * d, -d0[0] * d), (d1[1] * d, -d1[0] * d)
        det = d0[0] * -d1[1] - d0[1] * -d1[0]
        if abs(det) < 1e-9:
            q = (p[0] + n0[0], p[1] + n0[1])
        else:
            rhs = (n1[0] - n0[0], n1[1] - n0[1])
            t = (rhs[0] * -d1[1] - rhs[1] * -d1[0]) / det
            q = (p[0] + n0[0] + t * d0[0], p[1] + n0[1] + t * d0[1])
        out.append((rounded(q[0]), rounded(q[1])))
    return out


def unit(v: Pt) -> Pt:
    n = math.hypot(*v)
    return (v[0] / n, v[1] / n)


def closed_length(points: list[Pt]) -> float:
    return sum(math.dist(points[i - 1], points[i]) for i in range(len(points)))


def seg_dist(p: Pt, a: Pt, b: Pt) -> float:
    ax, ay = b[0] - a[0], b[1] - a[1]
    t = max(0.0, min(1.0, ((p[0] - a[0]) * ax + (p[1] - a[1]) * ay) / (ax * ax + ay * ay)))
    return math.dist(p, (a[0] + t * ax, a[1] + t * ay))


# ---- document pieces ----------------------------------------------------------------------------


def route(name: str, color: str, description: str, centre: list[Pt], speed: float = 0.7) -> dict[str, Any]:
    """A closed route on keep-right lanes of the centre-line loop ``centre`` (its first point should be mid-straight)."""
    return {
        "name": name,
        "closed": True,
        "speed": speed,
        "color": color,
        "description": description,
        "waypoints": [list(p) for p in offset_right(centre)],
    }


def prop(kind: str, x: float, y: float, yaw: float, size: tuple[float, float, float], color: str) -> dict[str, Any]:
    return {"kind": kind, "pose": [rounded(x), rounded(y), yaw], "size": list(size), "color": color}
