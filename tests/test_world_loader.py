"""Worlds are data: every bundled world loads, and broken worlds say precisely what is wrong."""

from __future__ import annotations

import copy
import json
import math
from typing import Any

import pytest

from sim.errors import WorldError
from sim.world import bundled_worlds, load_world, parse_world

MINIMAL: dict[str, Any] = {
    "format": "tng-world",
    "version": 1,
    "name": "tiny",
    "size": [10, 8],
    "walls": [
        {"name": "south", "from": [1, 1], "to": [9, 1]},
        {"name": "north", "from": [9, 7], "to": [1, 7]},
    ],
    "doors": [{"wall": "south", "side": "left", "at": 3.0, "sign": "Room 1"}],
    "posters": [{"wall": "north", "side": "left", "at": 4.0, "style": "chart", "seed": 3}],
    "props": [{"kind": "table", "pose": [5, 4, 90], "size": [1.2, 0.6, 0.75]}],
    "routes": [{"name": "R", "closed": True, "waypoints": [[2, 2], [8, 2], [8, 6], [2, 6]]}],
    "starts": [{"name": "home", "pose": [2, 2, 0]}],
    "pedestrians": [{"path": [[2, 3], [8, 3]], "speed": 1.2}],
    "lighting": {"direction": [0.3, 0.5, 1.0]},
}


def test_bundled_worlds_are_office_loops_ward_and_lab() -> None:
    assert {"office", "loops", "ward", "lab"} <= set(bundled_worlds())


@pytest.mark.parametrize("name", bundled_worlds())
def test_every_bundled_world_loads(name: str) -> None:
    world = load_world(name)
    assert world.routes and world.walls and world.floors


def test_office_matches_its_brief(office) -> None:  # type: ignore[no-untyped-def]
    xs = [p for w in office.walls for p in (w.start[0], w.end[0])]
    ys = [p for w in office.walls for p in (w.start[1], w.end[1])]
    assert max(xs) - min(xs) >= 40 and max(ys) - min(ys) >= 30
    assert [r.name for r in office.routes] == ["T1", "T2", "T3", "T4", "T5"]
    assert office.doors and office.posters and office.signs and office.openings and office.props


@pytest.mark.parametrize(("name", "routes"), [("ward", ["W1", "W2", "W3", "W4"]), ("lab", ["B1", "B2", "B3", "B4", "B5"])])
def test_evaluation_worlds_match_their_brief(name: str, routes: list[str]) -> None:
    """ward and lab (issue 26): closed routes of 40-110 m, right and left turns, a pair of routes
    that meets more than once, every route reachable from every other, people and a description."""
    from collections import Counter

    import networkx as nx

    from sim.geometry import Polyline, wrap_angle
    from tng_studio.teach import route_meetings

    world = load_world(name)
    assert [r.name for r in world.routes] == routes
    assert world.description and world.pedestrians and world.doors and world.posters and world.signs and world.props
    turns = []
    for r in world.routes:
        assert r.closed
        assert 40.0 <= Polyline.of(r.waypoints, True).length <= 110.0, r.name
        p = r.waypoints
        for i in range(len(p)):
            (ax, ay), (bx, by), (cx, cy) = p[i - 1], p[i], p[(i + 1) % len(p)]
            turns.append(wrap_angle(math.atan2(cy - by, cx - bx) - math.atan2(by - ay, bx - ax)))
    assert any(t < -0.5 for t in turns) and any(t > 0.5 for t in turns)  # right and left turns
    meetings = Counter((m.src, m.dst) for m in route_meetings(world))
    assert max(meetings.values()) >= 2
    graph = nx.DiGraph(list(meetings))
    assert set(graph.nodes) == set(routes) and nx.is_strongly_connected(graph)


def test_loops_has_four_closed_routes(loops) -> None:  # type: ignore[no-untyped-def]
    assert [r.name for r in loops.routes] == ["L1", "L2", "L3", "L4"]
    assert all(r.closed for r in loops.routes)


def test_minimal_world_parses_into_radians_and_colours() -> None:
    world = parse_world(MINIMAL)
    assert world.props[0].pose.theta == pytest.approx(math.pi / 2)
    assert world.walls[0].left_color == pytest.approx((217 / 255, 212 / 255, 199 / 255))
    assert world.doors[0].sign == "Room 1"
    assert world.pedestrians[0].speed == 1.2


def _broken(path: str, value: Any) -> dict[str, Any]:
    doc = copy.deepcopy(MINIMAL)
    *parents, last = path.split(".")
    node: Any = doc
    for key in parents:
        node = node[int(key)] if key.isdigit() else node[key]
    if value is _DELETE:
        del node[last]
    elif last.isdigit():
        node[int(last)] = value
    else:
        node[last] = value
    return doc


_DELETE = object()

BROKEN = [
    ("walls.1.to", "a", 'walls[1].to: expected [x, y] in metres, got "a"'),
    ("walls.0.from", [1, 2, 3], "walls[0].from: expected [x, y] in metres, got [1, 2, 3]"),
    ("walls.0.to", [50, 1], "walls[0].to: expected [x, y] inside the world's size [10.0, 8.0], got [50, 1]"),
    ("walls.0.thickness", -0.1, "walls[0].thickness: expected a positive number in metres, at most 1000, got -0.1"),
    (
        "walls.0.texture",
        "marble",
        'walls[0].texture: expected one of "paint", "brick", "panel", "glass", "shopfront", got "marble"',
    ),
    ("walls.0.colour", "#ffffff", "walls[0].colour: unknown key; allowed keys here are:"),
    ("walls.0.color", "red", 'walls[0].color: expected a colour "#rrggbb", got "red"'),
    ("walls.1.name", "south", "walls[1].name: duplicate name 'south'; names must be unique"),
    ("doors.0.wall", "east", "doors[0].wall: expected the name of a wall in 'walls', got \"east\""),
    ("doors.0.at", 20.0, "doors[0].at: expected a number in metres along the wall between 0.45 and 7.55, got 20.0"),
    ("doors.0.side", "front", 'doors[0].side: expected one of "left", "right", got "front"'),
    ("props.0.kind", "piano", 'props[0].kind: expected one of "table", "couch"'),
    (
        "props.0.size",
        [1, 0, 1],
        "props[0].size: expected [length, width, height] in metres, all positive and at most 1000, got [1, 0, 1]",
    ),
    ("props.0.pose", [5, 4], "props[0].pose: expected [x, y, yaw] in metres and degrees, got [5, 4]"),
    ("routes.0.waypoints", [[2, 2]], "routes[0].waypoints: expected a list of at least 2 items, got [[2, 2]]"),
    ("routes.0.speed", 9, "routes[0].speed: expected a number in m/s between 0.05 and 2, got 9"),
    ("routes.0.closed", "yes", 'routes[0].closed: expected true or false, got "yes"'),
    ("lighting.direction", [0, 0, 0], "lighting.direction: expected [x, y, z], not all zero, got [0, 0, 0]"),
    ("lighting.ambient", 1.5, "lighting.ambient: expected a number between 0 and 1, got 1.5"),
    (
        "routes.0.waypoints.3",
        [2, 2],
        "routes[0].waypoints[3]: expected a last point at least 0.05 m from the first (closed lines join them), got [2, 2]",
    ),
    ("pedestrians.0.path.1", [80, 3], "pedestrians[0].path[1]: expected [x, y] inside the world's size [10.0, 8.0], got [80, 3]"),
    ("pedestrians.0.speed", 0, "pedestrians[0].speed: expected a number in m/s between 0.05 and 3, got 0"),
    ("version", 2, "version: this simulator reads world version 1, the file says 2"),
    ("format", "gazebo", 'format: expected "tng-world", got "gazebo"'),
    ("routes", _DELETE, "routes: missing (required)"),
    ("weather", "rain", "weather: unknown key; allowed keys here are:"),
]


@pytest.mark.parametrize(("path", "value", "message"), BROKEN, ids=[b[0] for b in BROKEN])
def test_broken_world_names_field_value_and_expectation(path: str, value: Any, message: str) -> None:
    with pytest.raises(WorldError) as err:
        parse_world(_broken(path, value), source="w.json")
    assert str(err.value).startswith("w.json: " + message), str(err.value)


def test_world_file_errors_name_the_file(tmp_path) -> None:  # type: ignore[no-untyped-def]
    bad = tmp_path / "bad.json"
    bad.write_text("{ not json")
    with pytest.raises(WorldError, match=r"bad\.json: not valid JSON at line 1 column 3"):
        load_world(bad)
    with pytest.raises(WorldError, match=r"no such bundled world; choose one of .*office"):
        load_world("atlantis")
    good = tmp_path / "good.json"
    good.write_text(json.dumps(MINIMAL))
    assert load_world(good).name == "tiny"


@pytest.mark.parametrize("name", ["ward", "lab"])
def test_the_generator_writes_the_bundled_world_exactly(name: str) -> None:
    """``python -m sim.worldgen`` is how ward.json and lab.json are made: from their layouts it
    writes the bundled files byte for byte (a change to a layout shows in the JSON's diff)."""
    from sim.world import WORLDS_DIR
    from sim.worldgen.__main__ import LAYOUTS
    from sim.worldgen.builder import Builder

    assert json.dumps(Builder(LAYOUTS[name]()).build(), indent=1) + "\n" == (WORLDS_DIR / f"{name}.json").read_text()
