"""Writes the bundled worlds ``ward.json`` and ``lab.json`` from the layouts in this file.

    .venv/bin/python sim/worlds/generate.py            # rewrite both
    .venv/bin/python sim/worlds/generate.py ward       # one of them

A layout is a building outline, solid blocks (rooms, cores, glass boxes: their walls are built
where they face a floor) and floor rectangles that cover the rest; the walls are found as the
boundary between floors and blocks (or the outline), each with the free side on its left, so
decorations are placed on their ``left`` side. Routes are drawn on corridor centre lines and
shifted :data:`LANE_M` to their right (keep-right lanes). Decorations are placed by seeded rules
plus a few named ones (signs at junctions, the nurses' station). Edit this file and run it again
rather than editing the JSON (the JSON is what the simulator reads; this is how it was made).
"""

from __future__ import annotations

import json
import math
import random
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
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


def _r(v: float) -> float:
    return round(v + 0.0, 3)


def inside(p: Pt, r: Rect) -> bool:
    return r[0] - 1e-9 <= p[0] <= r[2] + 1e-9 and r[1] - 1e-9 <= p[1] <= r[3] + 1e-9


def offset_right(points: list[Pt], d: float = LANE_M) -> list[Pt]:
    """A closed polyline shifted ``d`` metres to its right, mitred corners (as sim.geometry.offset_polyline)."""
    n, out = len(points), []
    for i in range(n):
        p, a, b = points[i], points[i - 1], points[(i + 1) % n]
        d0 = _unit((p[0] - a[0], p[1] - a[1]))
        d1 = _unit((b[0] - p[0], b[1] - p[1]))
        n0, n1 = (d0[1] * d, -d0[0] * d), (d1[1] * d, -d1[0] * d)
        det = d0[0] * -d1[1] - d0[1] * -d1[0]
        if abs(det) < 1e-9:
            q = (p[0] + n0[0], p[1] + n0[1])
        else:
            rhs = (n1[0] - n0[0], n1[1] - n0[1])
            t = (rhs[0] * -d1[1] - rhs[1] * -d1[0]) / det
            q = (p[0] + n0[0] + t * d0[0], p[1] + n0[1] + t * d0[1])
        out.append((_r(q[0]), _r(q[1])))
    return out


def _unit(v: Pt) -> Pt:
    n = math.hypot(*v)
    return (v[0] / n, v[1] / n)


def closed_length(points: list[Pt]) -> float:
    return sum(math.dist(points[i - 1], points[i]) for i in range(len(points)))


def seg_dist(p: Pt, a: Pt, b: Pt) -> float:
    ax, ay = b[0] - a[0], b[1] - a[1]
    t = max(0.0, min(1.0, ((p[0] - a[0]) * ax + (p[1] - a[1]) * ay) / (ax * ax + ay * ay)))
    return math.dist(p, (a[0] + t * ax, a[1] + t * ay))


# ---- walls from blocks and floors ------------------------------------------------------------------


@dataclass
class WallRun:
    start: Pt
    end: Pt
    area: str  # the floor it faces (on its left)
    block: str  # the block behind it, or "outer-<side>"


def boundary(layout: Layout) -> list[WallRun]:
    """Every wall between a floor and a block (or the outline), free side on the left, merged into
    maximal straight runs with the same floor and block."""
    rects = [a.rect for a in layout.areas] + [r for b in layout.blocks for r in b.rects] + [layout.outline]
    xs = sorted({_r(v) for r in rects for v in (r[0], r[2])})
    ys = sorted({_r(v) for r in rects for v in (r[1], r[3])})

    def cell(i: int, j: int) -> tuple[str, str]:  # ("area"|"block", name) of the cell east/north of (xs[i], ys[j])
        if not (0 <= i < len(xs) - 1 and 0 <= j < len(ys) - 1):
            return ("solid", "outside")
        c = ((xs[i] + xs[i + 1]) / 2, (ys[j] + ys[j + 1]) / 2)
        if not inside(c, layout.outline):
            return ("solid", "outside")
        found = [("area", a.name) for a in layout.areas if inside(c, a.rect)]
        found += [("solid", b.name) for b in layout.blocks if any(inside(c, r) for r in b.rects)]
        if len(found) != 1:
            raise ValueError(f"{layout.name}: cell at {c} is covered by {found or 'nothing'}")
        return found[0]

    ox0, oy0, ox1, oy1 = layout.outline

    def outer(p: Pt, q: Pt) -> str:
        if abs(p[1] - q[1]) < 1e-9:
            return "outer-s" if abs(p[1] - oy0) < 1e-6 else "outer-n" if abs(p[1] - oy1) < 1e-6 else "outside"
        return "outer-w" if abs(p[0] - ox0) < 1e-6 else "outer-e" if abs(p[0] - ox1) < 1e-6 else "outside"

    edges: list[WallRun] = []
    for j in range(len(ys)):  # horizontal edges at y = ys[j]
        for i in range(len(xs) - 1):
            below, above = cell(i, j - 1), cell(i, j)
            a, b = (xs[i], ys[j]), (xs[i + 1], ys[j])
            if above[0] == "area" and below[0] == "solid":
                edges.append(WallRun(a, b, above[1], below[1] if below[1] != "outside" else outer(a, b)))
            elif below[0] == "area" and above[0] == "solid":
                edges.append(WallRun(b, a, below[1], above[1] if above[1] != "outside" else outer(a, b)))
    for i in range(len(xs)):  # vertical edges at x = xs[i]
        for j in range(len(ys) - 1):
            west, east = cell(i - 1, j), cell(i, j)
            a, b = (xs[i], ys[j]), (xs[i], ys[j + 1])
            if west[0] == "area" and east[0] == "solid":  # free to the west: walk north
                edges.append(WallRun(a, b, west[1], east[1] if east[1] != "outside" else outer(a, b)))
            elif east[0] == "area" and west[0] == "solid":
                edges.append(WallRun(b, a, east[1], west[1] if west[1] != "outside" else outer(a, b)))
    # Merge consecutive collinear edges with the same floor and block.
    merged: list[WallRun] = []
    for e in sorted(edges, key=lambda e: (e.area, e.block, *min(e.start, e.end))):
        for m in merged:
            if m.area == e.area and m.block == e.block and m.end == e.start and _collinear(m, e):
                m.end = e.end
                break
            if m.area == e.area and m.block == e.block and m.start == e.end and _collinear(m, e):
                m.start = e.start
                break
        else:
            merged.append(WallRun(e.start, e.end, e.area, e.block))
    changed = True
    while changed:  # runs built from both ends may now touch
        changed = False
        for m in merged:
            for k in merged:
                if k is not m and m.area == k.area and m.block == k.block and m.end == k.start and _collinear(m, k):
                    m.end = k.end
                    merged.remove(k)
                    changed = True
                    break
            if changed:
                break
    return merged


def _collinear(a: WallRun, b: WallRun) -> bool:
    da = _unit((a.end[0] - a.start[0], a.end[1] - a.start[1]))
    db = _unit((b.end[0] - b.start[0], b.end[1] - b.start[1]))
    return abs(da[0] - db[0]) < 1e-9 and abs(da[1] - db[1]) < 1e-9


# ---- building the document ----------------------------------------------------------------------


class Builder:
    def __init__(self, layout: Layout) -> None:
        self.layout = layout
        self.rng = random.Random(layout.seed)
        self.areas = {a.name: a for a in layout.areas}
        self.blocks = {b.name: b for b in layout.blocks}
        self.walls: list[dict[str, Any]] = []
        self.runs: dict[str, WallRun] = {}
        self.used: dict[str, list[tuple[float, float]]] = {}  # wall -> occupied [a, b] metres
        self.doors: list[dict[str, Any]] = []
        self.posters: list[dict[str, Any]] = []
        self.signs: list[dict[str, Any]] = []

    def build(self) -> dict[str, Any]:
        L = self.layout
        counts: dict[str, int] = {}
        runs = boundary(L)
        runs.sort(key=lambda r: (r.block, r.area, -math.dist(r.start, r.end)))
        for run in runs:
            base = f"{run.block}|{run.area}"
            counts[base] = counts.get(base, 0) + 1
            # Names become texture file names in the simulator: letters, digits and dashes only.
            name = f"{run.block}-{run.area}".replace(" ", "-") + (f"-{counts[base]}" if counts[base] > 1 else "")
            self.runs[name] = run
            area = self.areas[run.area]
            if run.block.startswith("outer-"):
                side = run.block[-1]
                texture = L.outline_texture.get(f"{side}|{run.area}", L.outline_texture.get(side, "paint"))
                color, thick = L.outline_color.get(f"{side}|{run.area}", L.outline_color[side]), L.outline_thickness
                height = 2.6
            else:
                b = self.blocks[run.block]
                texture, color, thick, height = b.texture, b.color, b.thickness, b.height
            if area.wall_color and texture not in ("glass",):
                color = area.wall_color
            self.walls.append(
                {
                    "name": name,
                    "from": [_r(run.start[0]), _r(run.start[1])],
                    "to": [_r(run.end[0]), _r(run.end[1])],
                    "texture": texture,
                    "left_color": color,
                    "right_color": "#9a9a9a",
                    "thickness": thick,
                    "height": height,
                }
            )
        for w in L.extra_walls:
            self.walls.append(dict(w))
        # Named decorations first, then the rules fill in around them.
        for p, facing, text, z in L.signs:
            wall, at = self.wall_at(p, facing)
            width = max(0.32, 0.09 * len(text))
            self.signs.append({"wall": wall, "side": "left", "at": _r(at), "z": z, "text": text})
            self.occupy(wall, at - width / 2 - 0.1, at + width / 2 + 0.1)
        for p, facing, fields in L.doors:
            wall, at = self.wall_at(p, facing)
            width = fields.get("width", 0.9)
            self.doors.append({"wall": wall, "side": "left", "at": _r(at), **fields})
            self.occupy(wall, at - width / 2 - 0.2, at + width / 2 + 0.7)
        for p, facing, fields in L.posters:
            wall, at = self.wall_at(p, facing)
            width = fields.get("size", [0.6, 0.8])[0]
            self.posters.append({"wall": wall, "side": "left", "at": _r(at), **fields})
            self.occupy(wall, at - width / 2 - 0.15, at + width / 2 + 0.15)
        for name, run in self.runs.items():
            if not run.block.startswith("outer-"):
                self.rule_doors(name, run)
        for name, run in self.runs.items():
            self.rule_posters(name, run)
        return {
            "format": "tng-world",
            "version": 1,
            "name": L.name,
            "description": L.description,
            "seed": L.seed,
            "size": list(L.size),
            "wall_defaults": {"height": 2.6, "thickness": 0.15, "texture": "paint", "color": "#d9d4c7"},
            "lighting": L.lighting,
            "floors": [
                {"name": a.name, "min": [a.rect[0], a.rect[1]], "max": [a.rect[2], a.rect[3]], "texture": a.texture, "color": a.color}
                for a in L.areas
            ],
            "walls": self.walls,
            "openings": [],
            "doors": sorted(self.doors, key=lambda d: (d["wall"], d["at"])),
            "posters": sorted(self.posters, key=lambda d: (d["wall"], d["at"])),
            "signs": self.signs,
            "props": L.props,
            "routes": L.routes,
            "starts": L.starts,
            "pedestrians": L.pedestrians,
        }

    def wall_at(self, p: Pt, area: str) -> tuple[str, float]:
        """The boundary wall facing ``area`` through point ``p`` and the metres along it."""
        for name, run in self.runs.items():
            if run.area == area and seg_dist(p, run.start, run.end) < 1e-6:
                return name, math.dist(run.start, p)
        raise ValueError(f"{self.layout.name}: no wall facing {area} through {p}")

    def occupy(self, wall: str, a: float, b: float) -> None:
        self.used.setdefault(wall, []).append((a, b))

    def free(self, wall: str, a: float, b: float) -> bool:
        return all(b <= u0 or a >= u1 for u0, u1 in self.used.get(wall, []))

    def quiet(self, run: WallRun, a: float, b: float) -> bool:
        """Whether the stretch [a, b] of ``run`` lies in a no-decoration zone."""
        d = _unit((run.end[0] - run.start[0], run.end[1] - run.start[1]))
        for s in (a, (a + b) / 2, b):
            p = (run.start[0] + d[0] * s, run.start[1] + d[1] * s)
            if any(inside(p, r) for r in self.layout.no_decor):
                return True
        return False

    def rule_doors(self, name: str, run: WallRun) -> None:
        b = self.blocks[run.block]
        if not b.doors:
            return
        length = math.dist(run.start, run.end)
        n = int((length - 2.0) // b.door_every)
        if n <= 0:
            return
        margin = (length - n * b.door_every) / 2
        for k in range(n):
            at = margin + b.door_every * (k + 0.5) + self.rng.uniform(-0.4, 0.4)
            a, c = at - b.door_width / 2 - 0.2, at + b.door_width / 2 + 0.75  # the sign sits to the viewer's right
            if a < 0.8 or c > length - 0.6 or not self.free(name, a, c) or self.quiet(run, a, c):
                continue
            sign = f"{b.doors}{b.first_room}"
            b.first_room += 1
            self.doors.append({"wall": name, "side": "left", "at": _r(at), "width": b.door_width, "color": b.door_color, "sign": sign})
            self.occupy(name, a, c)

    def rule_posters(self, name: str, run: WallRun) -> None:
        area = self.areas[run.area]
        length = math.dist(run.start, run.end)
        n = int(length * area.posters + self.rng.random())
        for _ in range(n):
            for _try in range(12):
                w, h = self.rng.choice([(0.6, 0.8), (0.8, 0.6), (0.5, 0.7), (1.0, 0.7)])
                at = self.rng.uniform(0.9 + w / 2, length - 0.9 - w / 2) if length > 1.8 + w else -1
                if at < 0 or not self.free(name, at - w / 2 - 0.3, at + w / 2 + 0.3) or self.quiet(run, at - w / 2, at + w / 2):
                    continue
                self.posters.append(
                    {
                        "wall": name,
                        "side": "left",
                        "at": _r(at),
                        "z": _r(self.rng.uniform(1.35, 1.55)),
                        "size": [w, h],
                        "style": self.rng.choice(area.poster_styles),
                        "seed": self.rng.randrange(10000),
                    }
                )
                self.occupy(name, at - w / 2 - 0.3, at + w / 2 + 0.3)
                break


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
    return {"kind": kind, "pose": [_r(x), _r(y), yaw], "size": list(size), "color": color}


# ---- the ward ---------------------------------------------------------------------------------------


def ward() -> Layout:
    """A hospital ward: plain corridors round three blocks of rooms, a nurses' station at a
    T-junction, a day room with windows at the north-east."""
    X0, Y0, X1, Y1 = 2.0, 2.0, 36.4, 25.6
    w = 2.6
    xw, yn = X0 + w, Y1 - w  # inner faces of the west and north corridors
    xe, ys = X1 - w, Y0 + w
    xc0, xc1 = 14.0, 14.0 + w  # corridor C (south to M)
    ym0, ym1 = 12.0, 12.0 + w  # corridor M (west to the day room)
    xd = 22.0  # the day room's west wall
    st0, st1, sty = 12.3, 18.3, ym1 + 2.4  # the nurses' station alcove
    cl = {"W": X0 + w / 2, "S": Y0 + w / 2, "N": Y1 - w / 2, "E": X1 - w / 2, "C": (xc0 + xc1) / 2, "M": (ym0 + ym1) / 2}
    dr_w = xd + 1.6  # the day room's west lane pair (centre line)

    mint, cream, blue, grey, sand = "#dfe9e1", "#ece6d6", "#dce6ee", "#e3e3dc", "#efe2c4"
    blocks = [
        Block(
            "rooms-sw", [(xw, ys, xc0, ym0)], color=mint, doors="Room ", door_every=4.2, door_width=1.2, door_color="#c9b48f", first_room=1
        ),
        Block(
            "rooms-se", [(xc1, ys, xe, ym0)], color=mint, doors="Room ", door_every=4.2, door_width=1.2, door_color="#c9b48f", first_room=7
        ),
        Block(
            "rooms-n",
            [(xw, ym1, st0, yn), (st0, sty, st1, yn), (st1, ym1, xd, yn)],
            color=cream,
            doors="Bay ",
            door_every=5.0,
            door_width=1.2,
            door_color="#b7c9c2",
            first_room=1,
        ),
    ]
    areas = [
        Area("corridor S", (X0, Y0, X1, ys), "concrete", "#b9c2bd", wall_color=mint, posters=0.02, poster_styles=("notice",)),
        Area("corridor W", (X0, ys, xw, yn), "concrete", "#bcc0c4", wall_color=blue, posters=0.02, poster_styles=("notice",)),
        Area("corridor N", (X0, yn, xd, Y1), "concrete", "#c2bfb5", wall_color=cream, posters=0.02, poster_styles=("notice",)),
        Area("corridor C", (xc0, ys, xc1, ym0), "concrete", "#b9c2bd", wall_color=grey),
        Area("corridor M", (xw, ym0, xd, ym1), "tiles", "#c6cbc4", wall_color=grey, posters=0.03, poster_styles=("notice", "photo")),
        Area("corridor E", (xe, ys, X1, ym0), "concrete", "#b9c2bd", wall_color=mint),
        Area("nurses station", (st0, ym1, st1, sty), "tiles", "#a9b9c6", wall_color="#c8dbe6"),
        Area("day room", (xd, ym0, X1, Y1), "wood", "#a67c52", wall_color=sand, posters=0.06, poster_styles=("photo", "abstract")),
    ]
    # Routes on centre lines (lanes are added by `route`); each corridor leg is driven at most once each way.
    A = [
        (cl["W"], 8.0),
        (cl["W"], cl["N"]),
        (dr_w, cl["N"]),
        (dr_w, cl["M"]),
        (cl["C"], cl["M"]),
        (cl["C"], cl["S"]),
        (cl["W"], cl["S"]),
    ]
    B = [(cl["C"], 8.0), (cl["C"], cl["M"]), (cl["E"], cl["M"]), (cl["E"], cl["S"]), (cl["C"], cl["S"])]
    C = [(dr_w, 18.5), (dr_w, cl["N"]), (cl["E"], cl["N"]), (cl["E"], cl["M"]), (dr_w, cl["M"])]
    D = [(10.0, cl["S"]), (cl["E"], cl["S"]), (cl["E"], cl["N"]), (cl["W"], cl["N"]), (cl["W"], cl["S"])]
    routes = [
        route("W1", "#e6194b", "clockwise round the south-west rooms and the north bays: north on W, east on N, "
              "south down the day room, west on M, left at the nurses' station, south on C, west on S", A),
        route("W2", "#3cb44b", "clockwise round the south-east rooms: north on C to the nurses' station, east on M "
              "along the day room's south side, south on E, west on S", B),
        route("W3", "#4363d8", "clockwise round the day room's furniture", C, speed=0.6),
        route("W4", "#f58231", "counter-clockwise round the whole ward: east on S, north on E and up the day room, "
              "west along its windows and on N, south on W", D),
    ]  # fmt: skip
    props = [
        # nurses' station: a counter across the alcove's mouth, cabinets and a desk behind it
        prop("counter", (st0 + st1) / 2, ym1 + 0.55, 180, (4.2, 0.6, 1.05), "#e8e4dc"),
        prop("cabinet", st0 + 1.2, sty - 0.3, 0, (1.8, 0.45, 1.9), "#9fb3c4"),
        prop("shelf", st1 - 1.3, sty - 0.25, 0, (2.0, 0.4, 1.8), "#c9c1b0"),
        prop("chair", st0 + 0.5, ym1 + 1.4, -90, (0.5, 0.5, 0.9), "#2f4f6f"),
        prop("plant", st1 - 0.35, ym1 + 0.35, 0, (0.45, 0.45, 1.2), "#3f7a3a"),
        # day room: a sitting group round a coffee table, a TV, dining tables, a bookcase, plants
        prop("couch", 27.0, 17.2, 0, (2.2, 0.9, 0.85), "#6b8f71"),
        prop("couch", 25.4, 19.3, -90, (2.0, 0.9, 0.85), "#6b8f71"),
        prop("table", 27.0, 19.2, 0, (1.2, 0.7, 0.45), "#d9c7a3"),
        prop("chair", 28.4, 19.9, -155, (0.6, 0.6, 0.95), "#8c6a4f"),
        prop("cabinet", 27.0, 21.6, 180, (1.8, 0.5, 0.7), "#5a4a3a"),
        prop("box", 27.0, 21.6, 0, (1.1, 0.12, 1.45), "#1e2226"),
        prop("table", 31.6, 16.6, 0, (1.4, 0.9, 0.75), "#c8a878"),
        prop("chair", 31.0, 15.85, 90, (0.5, 0.5, 0.9), "#5b6f7a"),
        prop("chair", 32.2, 15.85, 90, (0.5, 0.5, 0.9), "#5b6f7a"),
        prop("chair", 31.0, 17.35, -90, (0.5, 0.5, 0.9), "#5b6f7a"),
        prop("chair", 32.2, 17.35, -90, (0.5, 0.5, 0.9), "#5b6f7a"),
        prop("table", 31.6, 20.6, 90, (1.4, 0.9, 0.75), "#c8a878"),
        prop("chair", 30.85, 20.0, 0, (0.5, 0.5, 0.9), "#5b6f7a"),
        prop("chair", 32.35, 21.2, 180, (0.5, 0.5, 0.9), "#5b6f7a"),
        prop("shelf", 33.35, 18.6, 90, (2.0, 0.4, 1.6), "#8a6a48"),
        prop("plant", 29.3, 22.7, 0, (0.6, 0.6, 1.5), "#2f6d32"),
        prop("plant", 25.4, 15.2, 0, (0.5, 0.5, 1.2), "#4f8a3a"),
        # corridor things, kept 0.7 m or more from every lane
        prop("bench", 9.0, ym0 + 0.3, 0, (1.8, 0.45, 0.45), "#7d8b94"),
        prop("box", 7.0, ym1 - 0.3, 0, (0.9, 0.5, 1.0), "#8fa3b5"),
        prop("box", 11.0, ym1 - 0.35, 0, (0.7, 0.6, 1.0), "#4a5560"),  # a wheelchair's bulk, parked
    ]
    pedestrians = [
        {"name": "nurse", "path": [[st0 + 1.1, ym1 + 1.4], [st1 - 1.0, ym1 + 1.4]], "speed": 0.6},
        {"name": "visitor", "path": [[6.2, cl["M"]], [12.6, cl["M"]]], "speed": 0.8},
        {"name": "patient", "path": [[29.2, 15.9], [29.2, 21.6]], "speed": 0.35},
    ]
    starts = [
        {"name": "station", "pose": [cl["C"] + LANE_M, 8.0, 90]},
        {"name": "south", "pose": [10.0, cl["S"] - LANE_M, 0]},
        {"name": "west", "pose": [cl["W"] + LANE_M, 8.0, 90]},
        {"name": "dayroom", "pose": [dr_w + LANE_M, 18.5, 90]},
        {"name": "east", "pose": [cl["E"] - LANE_M, 8.0, -90]},
    ]
    signs = [
        (((st0 + st1) / 2, sty), "nurses station", "NURSES' STATION", 2.05),
        ((21.2, ym1), "corridor M", "DAY ROOM", 2.0),
        ((xd, 19.3), "day room", "QUIET PLEASE", 1.8),
        ((X1, 8.0), "corridor E", "EXIT", 2.3),
        ((X0, 20.0), "corridor W", "WARD 7 WEST", 2.0),
        ((20.0, ys), "corridor S", "WARD 7", 2.0),
        ((8.0, Y1), "corridor N", "LIFTS", 2.0),
    ]
    doors = [
        ((X1, 8.0), "corridor E", {"width": 1.4, "color": "#4f7a5a"}),  # fire exit
        ((6.0, Y1), "corridor N", {"width": 1.8, "color": "#8b949c", "sign": "Lifts"}),
        ((26.0, Y0), "corridor S", {"width": 1.2, "color": "#c9b48f", "sign": "Sluice"}),
        ((X0, 8.0), "corridor W", {"width": 1.2, "color": "#c9b48f", "sign": "Linen"}),
    ]
    posters = [
        ((xd, 17.0), "day room", {"size": [1.2, 0.8], "style": "photo", "seed": 41, "z": 1.5}),
        ((xd, 21.6), "day room", {"size": [0.9, 0.7], "style": "photo", "seed": 42, "z": 1.5}),
        ((19.3, ym1), "corridor M", {"size": [0.5, 0.7], "style": "notice", "seed": 7, "text": "WASH HANDS", "z": 1.4}),
        ((xc0, 7.0), "corridor C", {"size": [0.5, 0.7], "style": "notice", "seed": 8, "z": 1.45}),
    ]
    return Layout(
        name="ward",
        description=(
            "A hospital ward (34.4 m x 23.6 m): plain 2.6 m corridors with few posters round three blocks of rooms, a nurses' "
            "station at the T-junction of corridors C and M, and a 14.4 m x 13.6 m day room with windows at the north-east, "
            "furnished in its middle. Routes W1-W4: three clockwise (W1 L-shaped with one left turn), W4 counter-clockwise "
            "round the whole ward. Evaluation world: the navigator was not tuned on it."
        ),
        seed=23,
        size=(38.4, 27.6),
        outline=(X0, Y0, X1, Y1),
        outline_color={"s": mint, "e": mint, "n": cream, "w": blue, "e|day room": "#b9d3e0", "n|day room": "#b9d3e0"},
        outline_texture={"e|day room": "glass", "n|day room": "glass"},
        outline_thickness=0.2,
        blocks=blocks,
        areas=areas,
        lighting={"direction": [-0.4, 0.3, 1.0], "color": "#f4f8ff", "ambient": 0.6, "diffuse": 0.36, "specular": 0.03},
        props=props,
        signs=signs,
        doors=doors,
        posters=posters,
        routes=routes,
        starts=starts,
        pedestrians=pedestrians,
    )


# ---- the lab ----------------------------------------------------------------------------------------


def desk_pod(
    x0: float, y0: float, n: int, along_x: bool, screen: str, chair: str, top: str
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """``n`` pairs of 1.6 m x 0.8 m desks facing each other across a low screen, with chairs;
    (x0, y0) is the pod's lower-left corner. Returns (props, screen walls)."""
    props: list[dict[str, Any]] = []
    for k in range(n):
        for side in (-1, 1):
            if along_x:
                cx, cy = x0 + 0.8 + 1.6 * k, y0 + 0.8 + side * 0.4
                props.append(prop("table", cx, cy, 0, (1.6, 0.8, 0.75), top))
                props.append(prop("chair", cx, cy + side * 0.75, -90 if side > 0 else 90, (0.5, 0.5, 0.9), chair))
            else:
                cx, cy = x0 + 0.8 + side * 0.4, y0 + 0.8 + 1.6 * k
                props.append(prop("table", cx, cy, 90, (1.6, 0.8, 0.75), top))
                props.append(prop("chair", cx + side * 0.75, cy, 180 if side > 0 else 0, (0.5, 0.5, 0.9), chair))
    a, b = ((x0, y0 + 0.8), (x0 + 1.6 * n, y0 + 0.8)) if along_x else ((x0 + 0.8, y0), (x0 + 0.8, y0 + 1.6 * n))
    name = f"screen-{x0:g}-{y0:g}".replace(".", "_")
    walls = [
        {
            "name": name,
            "from": list(a),
            "to": list(b),
            "height": 1.25,
            "thickness": 0.04,
            "texture": "panel",
            "left_color": screen,
            "right_color": screen,
        }
    ]
    return props, walls


def lab() -> Layout:
    """An open-plan lab floor: desk rows, glass-walled labs and meeting rooms, a core and an open
    breakout area, in a grid of aisles with two four-way crossings and six T-junctions."""
    X0, Y0, X1, Y1 = 2.0, 2.0, 42.0, 28.0
    vx = [(2.0, 4.8), (15.0, 18.0), (27.0, 30.0), (39.2, 42.0)]  # north-south aisles V0..V3
    hy = [(2.0, 4.8), (13.5, 16.5), (25.2, 28.0)]  # east-west aisles H0..H2
    V = [(a + b) / 2 for a, b in vx]
    H = [(a + b) / 2 for a, b in hy]
    glass, glass2, core = "#cfe3ee", "#d6e8e2", "#7c8794"
    white, warm = "#eeeeea", "#e9e4d8"
    blocks = [
        Block("lab-a", [(vx[1][1], hy[0][1], vx[2][0], hy[1][0])], texture="glass", color=glass, thickness=0.08),
        Block("meeting-1", [(vx[0][1], hy[1][1], 9.9, hy[2][0])], texture="glass", color=glass2, thickness=0.08),
        Block("meeting-2", [(9.9, hy[1][1], vx[1][0], hy[2][0])], texture="glass", color=glass, thickness=0.08),
        Block("core", [(vx[1][1], hy[1][1], vx[2][0], hy[2][0])], texture="panel", color=core, thickness=0.2),
    ]
    aisle, aisle2 = "#6f7780", "#7d7a72"
    areas = [
        Area("aisle H0", (X0, Y0, X1, hy[0][1]), "concrete", "#9a9c98", wall_color=None),
        Area("aisle H1", (X0, hy[1][0], X1, hy[1][1]), "carpet", aisle, posters=0.05, poster_styles=("chart", "notice")),
        Area(
            "aisle H2",
            (X0, hy[2][0], X1, Y1),
            "carpet",
            aisle2,
            wall_color=white,
            posters=0.16,
            poster_styles=("chart", "notice", "abstract"),
        ),
    ]
    for i, (a, b) in enumerate(vx):
        for j, (lo, hi) in enumerate(((hy[0][1], hy[1][0]), (hy[1][1], hy[2][0]))):
            areas.append(Area(f"aisle V{i} {'south' if j == 0 else 'north'}", (a, lo, b, hi), "carpet", aisle,
                              wall_color=white if i == 0 else None, posters=0.12 if i in (0, 1) else 0.05,
                              poster_styles=("chart", "notice", "photo")))  # fmt: skip
    areas += [
        Area("desks A", (vx[0][1], hy[0][1], vx[1][0], hy[1][0]), "carpet", "#4f6a80"),
        Area("desks B", (vx[2][1], hy[0][1], vx[3][0], hy[1][0]), "carpet", "#5d6e5a"),
        Area("breakout", (vx[2][1], hy[1][1], vx[3][0], hy[2][0]), "wood", "#b08a5e"),
    ]
    # Routes on aisle centre lines (lanes added by `route`).
    B1 = [(V[0], 9.0), (V[0], H[1]), (V[1], H[1]), (V[1], H[2]), (V[2], H[2]), (V[2], H[0]), (V[0], H[0])]
    B2 = [(V[0], 20.0), (V[0], H[2]), (V[1], H[2]), (V[1], H[1]), (V[0], H[1])]
    B3 = [(V[2], 9.0), (V[2], H[1]), (V[3], H[1]), (V[3], H[0]), (V[2], H[0])]
    B4 = [(V[2], 19.0), (V[2], H[2] - 4.0), (V[2] + 4.0, H[2]), (V[3], H[2]), (V[3], H[1]), (V[2], H[1])]
    B5 = [(22.0, H[0]), (V[3], H[0]), (V[3], H[1]), (V[1], H[1]), (V[1], H[0])]
    routes = [
        route("B1", "#e6194b", "clockwise round desks A, lab A and the core: north on V0, east on H1, left at the crossing "
              "up V1, east on H2, south on V2 straight over the crossing, west along the windows", B1),
        route("B2", "#3cb44b", "clockwise round the glass meeting rooms: north on V0, east on H2, south on V1, west on H1", B2),
        route("B3", "#4363d8", "clockwise round desks B: north on V2, east on H1, south on V3, west along the windows", B3),
        route("B4", "#f58231", "clockwise round the breakout area, cutting its north-west corner: north on V2, "
              "diagonally to H2, east, south on V3, west on H1", B4),
        route("B5", "#911eb4", "counter-clockwise round lab A and desks B: east along the windows, north on V3, "
              "west on H1 over the crossing (beside B4 to V2), south on V1", B5),
    ]  # fmt: skip
    props: list[dict[str, Any]] = []
    extra: list[dict[str, Any]] = []
    for x0, y0, n in ((5.6, 6.1, 2), (10.6, 6.1, 2), (5.6, 10.6, 2), (10.6, 10.6, 2)):
        p, w = desk_pod(x0, y0, n, True, "#6f8294", "#2b2f36", "#e8e6e0")
        props += p
        extra += w
    for x0, y0, n in ((31.4, 5.8, 2), (35.8, 5.8, 2), (31.4, 9.4, 2), (35.8, 9.4, 2)):
        p, w = desk_pod(x0, y0, n, False, "#8a7f6e", "#2f4f8f", "#dcd6c8")
        props += p
        extra += w
    props += [
        prop("cabinet", 9.7, 6.9, 90, (1.2, 0.5, 1.1), "#c9ccd0"),
        prop("cabinet", 9.7, 11.4, 90, (1.2, 0.5, 1.1), "#c9ccd0"),
        prop("plant", 14.4, 9.1, 0, (0.5, 0.5, 1.4), "#3f7a3a"),
        prop("plant", 5.4, 9.1, 0, (0.45, 0.45, 1.1), "#4f8a3a"),
        prop("shelf", 34.6, 5.6, 0, (1.6, 0.4, 1.8), "#8d8070"),
        prop("plant", 34.6, 13.0, 0, (0.5, 0.5, 1.3), "#2f6d32"),
        # breakout: kitchenette, a high table, a sitting group, a bookcase, plants
        prop("counter", 35.2, 24.35, 180, (3.2, 0.6, 0.95), "#f0efe9"),
        prop("cabinet", 37.3, 24.3, 180, (0.7, 0.7, 1.9), "#b7bcc2"),
        prop("table", 35.2, 21.0, 0, (1.6, 0.8, 1.05), "#d8d0c0"),
        prop("chair", 34.6, 20.25, 90, (0.45, 0.45, 1.05), "#3b3b3b"),
        prop("chair", 35.8, 20.25, 90, (0.45, 0.45, 1.05), "#3b3b3b"),
        prop("chair", 34.6, 21.75, -90, (0.45, 0.45, 1.05), "#3b3b3b"),
        prop("chair", 35.8, 21.75, -90, (0.45, 0.45, 1.05), "#3b3b3b"),
        prop("couch", 32.6, 17.6, 0, (2.2, 0.9, 0.85), "#c0563b"),
        prop("couch", 30.9, 19.6, -90, (1.8, 0.85, 0.85), "#3b6ea5"),
        prop("table", 32.6, 19.4, 0, (1.1, 0.7, 0.42), "#6b4a2e"),
        prop("chair", 34.0, 19.3, 180, (0.7, 0.7, 0.9), "#c0563b"),
        prop("shelf", 38.5, 20.6, 90, (2.0, 0.4, 1.7), "#8a6a48"),
        prop("plant", 38.5, 17.3, 0, (0.6, 0.6, 1.6), "#2f6d32"),
        prop("plant", 31.0, 23.0, 0, (0.5, 0.5, 1.2), "#4f8a3a"),
        # aisles: a printer and recycling bins against the core, clear of the lanes
        prop("box", 21.5, hy[1][1] + 0.3, 0, (1.0, 0.6, 1.0), "#d9d9d9"),
    ]
    extra.append(
        {"name": "breakout-glass", "from": [35.2, 16.75], "to": [38.9, 16.75], "height": 2.2, "thickness": 0.05,
         "texture": "glass", "left_color": glass, "right_color": glass}
    )  # fmt: skip
    pedestrians = [
        {"name": "researcher A", "path": [[5.4, 9.15], [13.8, 9.15]], "speed": 0.9},
        {"name": "researcher B", "path": [[34.4, 5.2], [34.4, 12.6]], "speed": 0.7},
        {"name": "coffee", "path": [[32.2, 22.9], [37.8, 22.9]], "speed": 0.6},
    ]
    starts = [
        {"name": "west", "pose": [V[0] + LANE_M, 9.0, 90]},
        {"name": "meeting", "pose": [V[0] + LANE_M, 20.0, 90]},
        {"name": "desks", "pose": [V[2] + LANE_M, 9.0, 90]},
        {"name": "breakout", "pose": [V[2] + LANE_M, 19.0, 90]},
        {"name": "windows", "pose": [22.0, H[0] - LANE_M, 0]},
    ]
    signs = [
        ((22.5, hy[0][1]), "aisle H0", "LAB A - OPTICS", 2.2),
        ((vx[1][1], 20.0), "aisle V1 north", "LIFTS", 2.2),
        ((vx[2][0], 21.0), "aisle V2 north", "STAIRS", 2.2),
        ((X1, 21.0), "aisle V3 north", "BREAKOUT", 2.1),
        ((X0, 20.0), "aisle V0 north", "MEETING ROOMS", 2.1),
        ((X0, 9.0), "aisle V0 south", "ZONE A", 2.1),
        ((X1, 9.0), "aisle V3 south", "ZONE B", 2.1),
        ((34.0, Y1), "aisle H2", "KITCHEN", 2.1),
        ((X0, 26.6), "aisle H2", "EXIT", 2.2),
    ]
    doors = [
        ((7.35, hy[1][1]), "aisle H1", {"width": 0.9, "color": "#d0d8dc", "sign": "Meeting 1"}),
        ((12.45, hy[1][1]), "aisle H1", {"width": 0.9, "color": "#d0d8dc", "sign": "Meeting 2"}),
        ((vx[1][1], 8.0), "aisle V1 south", {"width": 1.0, "color": "#d0d8dc", "sign": "Lab A"}),
        ((vx[2][0], 10.5), "aisle V2 south", {"width": 1.0, "color": "#d0d8dc", "sign": "Lab A"}),
        ((vx[1][1], 22.8), "aisle V1 north", {"width": 1.8, "color": "#9aa3ab"}),
        ((vx[1][1], 18.4), "aisle V1 north", {"width": 1.8, "color": "#9aa3ab"}),
        ((vx[2][0], 19.3), "aisle V2 north", {"width": 1.0, "color": "#5e6b78", "sign": "Stairs"}),
        ((23.5, hy[2][0]), "aisle H2", {"width": 0.9, "color": "#5e6b78", "sign": "WC"}),
        ((20.0, hy[2][0]), "aisle H2", {"width": 0.9, "color": "#5e6b78", "sign": "Comms"}),
        ((25.0, hy[1][1]), "aisle H1", {"width": 0.9, "color": "#5e6b78", "sign": "Store"}),
        ((X0, 26.6), "aisle H2", {"width": 1.4, "color": "#4f7a5a"}),
    ]
    posters = [
        ((19.5, hy[1][1]), "aisle H1", {"size": [1.2, 0.9], "style": "chart", "seed": 5, "z": 1.5}),
        ((vx[2][0], 23.5), "aisle V2 north", {"size": [0.9, 1.1], "style": "notice", "seed": 6, "z": 1.45}),
    ]
    return Layout(
        name="lab",
        description=(
            "An open-plan lab floor (40 m x 26 m): two zones of desk rows with low screens, a glass-walled lab and two glass "
            "meeting rooms, a core with lifts and stairs, and an open breakout area with a kitchenette, in a grid of "
            "2.8-3 m aisles with two four-way crossings and six T-junctions; windows along the south and east. Routes "
            "B1-B5: B1 L-shaped with a left turn, B4 cuts a corner diagonally, B5 counter-clockwise and beside B4 on H1. "
            "Evaluation world: the navigator was not tuned on it."
        ),
        seed=31,
        size=(44.0, 30.0),
        outline=(X0, Y0, X1, Y1),
        outline_color={"s": "#b8d0dc", "e": "#b8d0dc", "n": white, "w": warm},
        outline_texture={"s": "glass", "e": "glass"},
        outline_thickness=0.2,
        blocks=blocks,
        areas=areas,
        lighting={"direction": [0.25, -0.55, 1.0], "color": "#ffffff", "ambient": 0.6, "diffuse": 0.36, "specular": 0.05},
        extra_walls=extra,
        props=props,
        signs=signs,
        doors=doors,
        posters=posters,
        routes=routes,
        starts=starts,
        pedestrians=pedestrians,
    )


LAYOUTS = {"ward": ward, "lab": lab}


def main(argv: list[str]) -> int:
    for name in argv or list(LAYOUTS):
        doc = Builder(LAYOUTS[name]()).build()
        path = HERE / f"{name}.json"
        path.write_text(json.dumps(doc, indent=1) + "\n")
        lengths = ", ".join(f"{r['name']} {closed_length([tuple(p) for p in r['waypoints']]):.1f} m" for r in doc["routes"])
        counts = ", ".join(f"{len(doc[k])} {k}" for k in ("walls", "doors", "posters", "props"))
        print(f"{path}: {counts}; {lengths}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
