"""Reading a world file: :func:`load_world` (a bundled world by name, or any file by path) and
:func:`parse_world` (a decoded document) validate the whole document into the dataclasses of
:mod:`sim.world.model`. Every error names the field path, the bad value and what was expected, e.g.
``walls[3].to: expected [x, y] in metres, got "a"``; the schema is in ``sim/worlds/README.md``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

from sim.errors import WorldError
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

WORLDS_DIR = Path(__file__).resolve().parents[1] / "worlds"


def bundled_worlds() -> list[str]:
    """Names of the worlds shipped in ``sim/worlds/``."""
    return sorted(p.stem for p in WORLDS_DIR.glob("*.json"))


def load_world(name_or_path: str | Path) -> World:
    """Load a bundled world by name (``"office"``) or any world file by path, validated."""
    path = Path(name_or_path)
    if path.suffix != ".json":
        path = WORLDS_DIR / f"{name_or_path}.json"
        if not path.exists():
            raise WorldError(
                f"world {str(name_or_path)!r}: no such bundled world; "
                f"choose one of {', '.join(bundled_worlds())} or give a path to a .json file"
            )
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise WorldError(f"{path}: cannot read world file ({exc.strerror})") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise WorldError(f"{path}: not valid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from exc
    except RecursionError:
        raise WorldError(f"{path}: JSON nested too deeply to be a world file; see sim/worlds/README.md for the schema") from None
    return parse_world(data, source=str(path))


def parse_world(data: Any, source: str = "<world>") -> World:
    """Validate a decoded world document into a :class:`World`."""
    try:
        return _Parser().world(data)
    except WorldError as exc:
        raise WorldError(f"{source}: {exc}") from None
    except RecursionError:  # every field is checked by type before use; this is the last guard
        raise WorldError(f"{source}: nested too deeply to be a world; see sim/worlds/README.md for the schema") from None


T = TypeVar("T")


def _show(value: Any) -> str:
    """A short rendering of a bad value for an error message; a deeply nested one is named by its
    type, since rendering it would itself exhaust the stack."""
    if isinstance(value, float | int) and not isinstance(value, bool):
        text = repr(value) if not isinstance(value, int) or abs(value) < 10**30 else f"an integer of {len(str(abs(value)))} digits"
    else:
        try:
            text = json.dumps(value, default=lambda v: f"<{type(v).__name__}>")
        except (RecursionError, ValueError, TypeError):
            text = f"a deeply nested {type(value).__name__}"
    return text if len(text) <= 60 else text[:57] + "..."


def _finite(value: Any) -> bool:
    """A finite JSON number (bool excluded); an int too large for a float is not finite."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


class _Parser:
    """Walks the document, keeping the field path for error messages."""

    def fail(self, path: str, expected: str, value: Any) -> WorldError:
        return WorldError(f"{path}: expected {expected}, got {_show(value)}")

    def obj(self, value: Any, path: str, required: Sequence[str], optional: Sequence[str]) -> dict[str, Any]:
        if not isinstance(value, dict):
            return self._raise(path, "an object", value)
        allowed = set(required) | set(optional)
        for key in value:
            if key not in allowed:
                where = f"{path}.{key}" if path else key
                raise WorldError(f"{where}: unknown key; allowed keys here are: {', '.join(sorted(allowed))}")
        for key in required:
            if key not in value:
                where = f"{path}.{key}" if path else key
                raise WorldError(f"{where}: missing (required)")
        return value

    def _raise(self, path: str, expected: str, value: Any) -> Any:
        raise self.fail(path, expected, value)

    def num(self, value: Any, path: str, lo: float | None = None, hi: float | None = None, unit: str = "") -> float:
        what = f"a number{(' in ' + unit) if unit else ''}"
        if lo is not None and hi is not None:
            what += f" between {lo:g} and {hi:g}"
        elif lo is not None:
            what += f" of at least {lo:g}"
        if not _finite(value):
            return self._raise(path, what, value)
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            return self._raise(path, what, value)
        return float(value)

    def positive(self, value: Any, path: str, unit: str = "metres", hi: float = MAX_SIZE_M) -> float:
        if _finite(value) and 0 < value <= hi:
            return float(value)
        return self._raise(path, f"a positive number in {unit}, at most {hi:g}", value)

    def integer(self, value: Any, path: str) -> int:
        # Seeds feed numpy's generators, which take unsigned 32-bit integers.
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**32:
            return self._raise(path, "an integer from 0 to 4294967295", value)
        return value

    def string(self, value: Any, path: str) -> str:
        if not isinstance(value, str) or not value.strip():
            return self._raise(path, "a non-empty string", value)
        return value

    def text(self, value: Any, path: str) -> str:
        if not isinstance(value, str):
            return self._raise(path, "a string", value)
        return value

    def boolean(self, value: Any, path: str) -> bool:
        if not isinstance(value, bool):
            return self._raise(path, "true or false", value)
        return value

    def choice(self, value: Any, path: str, options: Sequence[str]) -> str:
        if value not in options:
            return self._raise(path, "one of " + ", ".join(f'"{o}"' for o in options), value)
        return str(value)

    def point(self, value: Any, path: str) -> Vec2:
        ok = isinstance(value, list) and len(value) == 2 and all(_finite(v) and abs(v) <= MAX_SIZE_M for v in value)
        if not ok:
            return self._raise(path, "[x, y] in metres", value)
        return (float(value[0]), float(value[1]))

    def pose(self, value: Any, path: str) -> Pose2D:
        ok = isinstance(value, list) and len(value) == 3 and all(_finite(v) and abs(v) <= MAX_SIZE_M for v in value)
        if not ok:
            return self._raise(path, "[x, y, yaw] in metres and degrees", value)
        return Pose2D(float(value[0]), float(value[1]), math.radians(float(value[2])))

    def color(self, value: Any, path: str) -> Color:
        if isinstance(value, str) and len(value) == 7 and value[0] == "#":
            try:
                rgb = int(value[1:], 16)
            except ValueError:
                pass
            else:
                return ((rgb >> 16 & 255) / 255.0, (rgb >> 8 & 255) / 255.0, (rgb & 255) / 255.0)
        return self._raise(path, 'a colour "#rrggbb"', value)

    def items(self, value: Any, path: str, parse: Callable[[Any, str], T], min_len: int = 0) -> tuple[T, ...]:
        if not isinstance(value, list):
            return self._raise(path, "a list", value)
        if len(value) < min_len:
            return self._raise(path, f"a list of at least {min_len} items", value)
        return tuple(parse(item, f"{path}[{i}]") for i, item in enumerate(value))

    def unique(self, names: Sequence[str], path: str) -> None:
        seen: set[str] = set()
        for i, name in enumerate(names):
            if name in seen:
                raise WorldError(f"{path}[{i}].name: duplicate name {name!r}; names must be unique")
            seen.add(name)

    # ---- the document ----------------------------------------------------------------------

    def world(self, data: Any) -> World:
        doc = self.obj(
            data,
            "",
            required=("format", "version", "name", "size", "walls", "routes", "lighting"),
            optional=(
                "description",
                "seed",
                "wall_defaults",
                "floors",
                "openings",
                "doors",
                "posters",
                "signs",
                "props",
                "starts",
                "pedestrians",
            ),
        )
        if doc["format"] != FORMAT:
            raise self.fail("format", f'"{FORMAT}"', doc["format"])
        version = self.integer(doc["version"], "version")
        if version != VERSION:
            raise WorldError(
                f"version: this simulator reads world version {VERSION}, the file says {version}; update TNG Studio or convert the file"
            )
        size_raw = doc["size"]
        size_ok = isinstance(size_raw, list) and len(size_raw) == 2 and all(_finite(v) and 0 < v <= MAX_SIZE_M for v in size_raw)
        if not size_ok:
            raise self.fail("size", f"[width, depth] in metres, both positive and at most {MAX_SIZE_M:g}", size_raw)
        size = (float(size_raw[0]), float(size_raw[1]))
        self.size = size
        defaults = self.obj(doc.get("wall_defaults", {}), "wall_defaults", (), ("height", "thickness", "texture", "color"))
        self.wall_height = self.positive(defaults.get("height", 2.6), "wall_defaults.height")
        self.wall_thickness = self.positive(defaults.get("thickness", 0.15), "wall_defaults.thickness")
        self.wall_texture = self.choice(defaults.get("texture", "paint"), "wall_defaults.texture", WALL_TEXTURES)
        self.wall_color = self.color(defaults.get("color", "#d9d4c7"), "wall_defaults.color")

        walls = self.items(doc["walls"], "walls", self.wall_, min_len=1)
        self.unique([w.name for w in walls], "walls")
        self.walls = {w.name: w for w in walls}
        routes = self.items(doc["routes"], "routes", self.route_, min_len=1)
        self.unique([r.name for r in routes], "routes")
        starts = self.items(doc.get("starts", []), "starts", self.start_)
        self.unique([s.name for s in starts], "starts")
        pedestrians = self.items(doc.get("pedestrians", []), "pedestrians", self.pedestrian_)
        return World(
            name=self.string(doc["name"], "name"),
            description=self.text(doc.get("description", ""), "description"),
            seed=self.integer(doc.get("seed", 0), "seed"),
            size=size,
            floors=self.items(doc.get("floors", []), "floors", self.floor_),
            walls=walls,
            openings=self.items(doc.get("openings", []), "openings", self.opening_),
            doors=self.items(doc.get("doors", []), "doors", self.door_),
            posters=self.items(doc.get("posters", []), "posters", self.poster_),
            signs=self.items(doc.get("signs", []), "signs", self.sign_),
            props=self.items(doc.get("props", []), "props", self.prop_),
            lighting=self.lighting_(doc["lighting"], "lighting"),
            routes=routes,
            starts=starts,
            pedestrians=pedestrians,
        )

    def inside(self, p: Vec2, path: str, raw: Any) -> Vec2:
        if not (0 <= p[0] <= self.size[0] and 0 <= p[1] <= self.size[1]):
            raise self.fail(path, f"[x, y] inside the world's size {list(self.size)}", raw)
        return p

    def floor_(self, value: Any, path: str) -> Floor:
        d = self.obj(value, path, ("min", "max", "texture"), ("name", "color"))
        lo = self.inside(self.point(d["min"], f"{path}.min"), f"{path}.min", d["min"])
        hi = self.inside(self.point(d["max"], f"{path}.max"), f"{path}.max", d["max"])
        if hi[0] <= lo[0] or hi[1] <= lo[1]:
            raise self.fail(f"{path}.max", f"a corner above and right of min {list(lo)}", d["max"])
        return Floor(
            name=self.string(d.get("name", path), f"{path}.name"),
            min=lo,
            max=hi,
            texture=self.choice(d["texture"], f"{path}.texture", FLOOR_TEXTURES),
            color=self.color(d.get("color", "#b8b2a6"), f"{path}.color"),
        )

    def wall_(self, value: Any, path: str) -> Wall:
        d = self.obj(
            value,
            path,
            ("name", "from", "to"),
            ("thickness", "height", "texture", "color", "left_color", "right_color"),
        )
        start = self.inside(self.point(d["from"], f"{path}.from"), f"{path}.from", d["from"])
        end = self.inside(self.point(d["to"], f"{path}.to"), f"{path}.to", d["to"])
        if math.dist(start, end) < 0.05:
            raise self.fail(f"{path}.to", "a point at least 0.05 m from 'from'", d["to"])
        color = self.color(d["color"], f"{path}.color") if "color" in d else self.wall_color
        return Wall(
            name=self.string(d["name"], f"{path}.name"),
            start=start,
            end=end,
            thickness=self.positive(d.get("thickness", self.wall_thickness), f"{path}.thickness"),
            height=self.positive(d.get("height", self.wall_height), f"{path}.height"),
            texture=self.choice(d.get("texture", self.wall_texture), f"{path}.texture", WALL_TEXTURES),
            left_color=self.color(d["left_color"], f"{path}.left_color") if "left_color" in d else color,
            right_color=self.color(d["right_color"], f"{path}.right_color") if "right_color" in d else color,
        )

    def on_wall(self, d: dict[str, Any], path: str, width: float = 0.0) -> tuple[str, float]:
        name = d["wall"]
        if not isinstance(name, str) or name not in self.walls:
            raise self.fail(f"{path}.wall", "the name of a wall in 'walls'", name)
        wall = self.walls[name]
        at = self.num(d["at"], f"{path}.at", width / 2, wall.length - width / 2, "metres along the wall")
        return name, at

    def opening_(self, value: Any, path: str) -> Opening:
        d = self.obj(value, path, ("wall", "at", "width"), ())
        width = self.positive(d["width"], f"{path}.width")
        name, at = self.on_wall(d, path, width)
        return Opening(wall=name, at=at, width=width)

    def door_(self, value: Any, path: str) -> Door:
        d = self.obj(value, path, ("wall", "side", "at"), ("width", "color", "sign"))
        width = self.positive(d.get("width", 0.9), f"{path}.width")
        name, at = self.on_wall(d, path, width)
        sign = d.get("sign")
        return Door(
            wall=name,
            side=self.side(d["side"], f"{path}.side"),
            at=at,
            width=width,
            color=self.color(d.get("color", "#8a5a32"), f"{path}.color"),
            sign=None if sign is None else self.string(sign, f"{path}.sign"),
        )

    def side(self, value: Any, path: str) -> Side:
        return "left" if self.choice(value, path, ("left", "right")) == "left" else "right"

    def poster_(self, value: Any, path: str) -> Poster:
        d = self.obj(value, path, ("wall", "side", "at"), ("z", "size", "style", "seed", "text"))
        size = self.point(d.get("size", [0.6, 0.8]), f"{path}.size")
        if size[0] <= 0 or size[1] <= 0:
            raise self.fail(f"{path}.size", "[width, height] in metres, both positive", d["size"])
        name, at = self.on_wall(d, path, size[0])
        z = self.num(d.get("z", 1.4), f"{path}.z", 0.0, self.walls[name].height, "metres above the floor")
        text = d.get("text")
        return Poster(
            wall=name,
            side=self.side(d["side"], f"{path}.side"),
            at=at,
            z=z,
            size=size,
            style=self.choice(d.get("style", "abstract"), f"{path}.style", POSTER_STYLES),
            seed=self.integer(d.get("seed", 0), f"{path}.seed"),
            text=None if text is None else self.string(text, f"{path}.text"),
        )

    def sign_(self, value: Any, path: str) -> Sign:
        d = self.obj(value, path, ("wall", "side", "at", "text"), ("z",))
        name, at = self.on_wall(d, path)
        return Sign(
            wall=name,
            side=self.side(d["side"], f"{path}.side"),
            at=at,
            z=self.num(d.get("z", 1.6), f"{path}.z", 0.0, self.walls[name].height, "metres above the floor"),
            text=self.string(d["text"], f"{path}.text"),
        )

    def prop_(self, value: Any, path: str) -> Prop:
        d = self.obj(value, path, ("kind", "pose", "size"), ("color",))
        pose = self.pose(d["pose"], f"{path}.pose")
        self.inside(pose.xy, f"{path}.pose", d["pose"])
        size = d["size"]
        ok = isinstance(size, list) and len(size) == 3 and all(_finite(v) and 0 < v <= MAX_SIZE_M for v in size)
        if not ok:
            raise self.fail(f"{path}.size", f"[length, width, height] in metres, all positive and at most {MAX_SIZE_M:g}", size)
        return Prop(
            kind=self.choice(d["kind"], f"{path}.kind", PROP_KINDS),
            pose=pose,
            size=(float(size[0]), float(size[1]), float(size[2])),
            color=self.color(d.get("color", "#7a6a58"), f"{path}.color"),
        )

    def lighting_(self, value: Any, path: str) -> Lighting:
        d = self.obj(value, path, ("direction",), ("color", "ambient", "diffuse", "specular"))
        direction = d["direction"]
        ok = isinstance(direction, list) and len(direction) == 3 and all(_finite(v) and abs(v) <= 1e6 for v in direction)
        if not ok or not any(direction):
            raise self.fail(f"{path}.direction", "[x, y, z], not all zero", direction)
        color = self.color(d.get("color", "#ffffff"), f"{path}.color")
        return Lighting(
            direction=(float(direction[0]), float(direction[1]), float(direction[2])),
            color=color,
            ambient=self.num(d.get("ambient", 0.6), f"{path}.ambient", 0.0, 1.0),
            diffuse=self.num(d.get("diffuse", 0.4), f"{path}.diffuse", 0.0, 1.0),
            specular=self.num(d.get("specular", 0.05), f"{path}.specular", 0.0, 1.0),
        )

    def route_(self, value: Any, path: str) -> Route:
        d = self.obj(value, path, ("name", "waypoints"), ("closed", "speed", "color", "description"))
        pts = self.items(d["waypoints"], f"{path}.waypoints", self.point, min_len=2)
        for i, p in enumerate(pts):
            self.inside(p, f"{path}.waypoints[{i}]", d["waypoints"][i])
        closed = self.boolean(d.get("closed", False), f"{path}.closed")
        self.spaced(pts, closed, f"{path}.waypoints", d["waypoints"])
        return Route(
            name=self.string(d["name"], f"{path}.name"),
            closed=closed,
            speed=self.num(d.get("speed", 0.6), f"{path}.speed", 0.05, 2.0, "m/s"),
            waypoints=pts,
            color=self.color(d.get("color", "#e6194b"), f"{path}.color"),
            description=self.text(d.get("description", ""), f"{path}.description"),
        )

    def spaced(self, pts: tuple[Vec2, ...], closed: bool, path: str, raw: list[Any]) -> None:
        """Consecutive points (and, on a closed line, the last and the first) at least 5 cm apart."""
        for i in range(1, len(pts)):
            if math.dist(pts[i - 1], pts[i]) < 0.05:
                raise self.fail(f"{path}[{i}]", "a point at least 0.05 m from the previous one", raw[i])
        if closed and math.dist(pts[-1], pts[0]) < 0.05:
            raise self.fail(f"{path}[{len(pts) - 1}]", "a last point at least 0.05 m from the first (closed lines join them)", raw[-1])

    def start_(self, value: Any, path: str) -> Start:
        d = self.obj(value, path, ("name", "pose"), ())
        pose = self.pose(d["pose"], f"{path}.pose")
        self.inside(pose.xy, f"{path}.pose", d["pose"])
        return Start(name=self.string(d["name"], f"{path}.name"), pose=pose)

    def pedestrian_(self, value: Any, path: str) -> Pedestrian:
        d = self.obj(value, path, ("path",), ("name", "speed", "closed"))
        pts = self.items(d["path"], f"{path}.path", self.point, min_len=2)
        for i, p in enumerate(pts):
            self.inside(p, f"{path}.path[{i}]", d["path"][i])
        closed = self.boolean(d.get("closed", False), f"{path}.closed")
        self.spaced(pts, closed, f"{path}.path", d["path"])
        return Pedestrian(
            name=self.string(d.get("name", path), f"{path}.name"),
            path=pts,
            speed=self.num(d.get("speed", 1.0), f"{path}.speed", 0.05, 3.0, "m/s"),
            closed=closed,
        )
