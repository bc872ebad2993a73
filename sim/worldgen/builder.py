"""A layout built into a world document: its walls found as the boundary between floors and blocks
(or the outline), each with the free side on its left, then doors, posters and signs placed on
them by seeded rules plus the layout's named ones."""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from typing import Any

from sim.worldgen.layout import Layout, Pt, inside, rounded, seg_dist, unit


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
    xs = sorted({rounded(v) for r in rects for v in (r[0], r[2])})
    ys = sorted({rounded(v) for r in rects for v in (r[1], r[3])})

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
    da = unit((a.end[0] - a.start[0], a.end[1] - a.start[1]))
    db = unit((b.end[0] - b.start[0], b.end[1] - b.start[1]))
    return abs(da[0] - db[0]) < 1e-9 and abs(da[1] - db[1]) < 1e-9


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
                    "from": [rounded(run.start[0]), rounded(run.start[1])],
                    "to": [rounded(run.end[0]), rounded(run.end[1])],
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
            self.signs.append({"wall": wall, "side": "left", "at": rounded(at), "z": z, "text": text})
            self.occupy(wall, at - width / 2 - 0.1, at + width / 2 + 0.1)
        for p, facing, fields in L.doors:
            wall, at = self.wall_at(p, facing)
            width = fields.get("width", 0.9)
            self.doors.append({"wall": wall, "side": "left", "at": rounded(at), **fields})
            self.occupy(wall, at - width / 2 - 0.2, at + width / 2 + 0.7)
        for p, facing, fields in L.posters:
            wall, at = self.wall_at(p, facing)
            width = fields.get("size", [0.6, 0.8])[0]
            self.posters.append({"wall": wall, "side": "left", "at": rounded(at), **fields})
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
        d = unit((run.end[0] - run.start[0], run.end[1] - run.start[1]))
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
            self.doors.append({"wall": name, "side": "left", "at": rounded(at), "width": b.door_width, "color": b.door_color, "sign": sign})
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
                        "at": rounded(at),
                        "z": rounded(self.rng.uniform(1.35, 1.55)),
                        "size": [w, h],
                        "style": self.rng.choice(area.poster_styles),
                        "seed": self.rng.randrange(10000),
                    }
                )
                self.occupy(name, at - w / 2 - 0.3, at + w / 2 + 0.3)
                break
