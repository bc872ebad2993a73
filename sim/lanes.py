"""Driving from anywhere to the start of a route along the routes themselves.

A person teaching several trajectories drives the robot from the end of one to the start of the
next; the scripted operator of ``record --continuous`` does the same with :func:`lane_path`. The
routes' own lines are known to be drivable, so the path follows them, each in its own direction,
and changes from one line to another where they run within :data:`HOP_M` of each other (two lanes
of one corridor, or one route continuing where another ends).
"""

from __future__ import annotations

import math

import networkx as nx
import numpy as np

from sim.errors import SimError
from sim.geometry import Polyline, wrap_angle
from sim.world import Pose2D, Route, Vec2, World

STEP_M = 0.5  # spacing of the lane graph's nodes along each route
HOP_M = 1.3  # two routes' lines this close can be changed between
HOP_COST_M = 1.0  # extra cost of a change, so the path keeps to a line where it can
FACING = math.radians(60)  # the path starts on a line heading within this of the robot
HOP_TURN = math.radians(95)  # at most a corner's turn onto another line: sharper is a turn in place, which odometry miscounts


def _nodes(route: Route) -> list[tuple[np.ndarray, float]]:
    line = Polyline.of(route.waypoints, route.closed)
    n = max(2, int(line.length / STEP_M) + (0 if route.closed else 1))
    step = line.length / (n if route.closed else n - 1)
    return [(line.point_at(k * step), line.heading_at(k * step)) for k in range(n)]


def lane_graph(world: World) -> nx.DiGraph:
    """Nodes ``(route, k)`` with ``xy`` and ``heading``; edges along each route in its direction and
    between nearby nodes of different routes, forward and at most a corner's turn."""
    g = nx.DiGraph()
    for route in world.routes:
        nodes = _nodes(route)
        for k, (xy, h) in enumerate(nodes):
            g.add_node((route.name, k), xy=xy, heading=h)
        for k in range(len(nodes) - (0 if route.closed else 1)):
            a, b = (route.name, k), (route.name, (k + 1) % len(nodes))
            g.add_edge(a, b, weight=float(np.linalg.norm(nodes[b[1]][0] - nodes[k][0])))
    names = list(g.nodes)
    xy = np.array([g.nodes[n]["xy"] for n in names])
    heading = np.array([g.nodes[n]["heading"] for n in names])
    for i, a in enumerate(names):
        d = np.linalg.norm(xy - xy[i], axis=1)
        for j in np.flatnonzero(d < HOP_M):
            b = names[int(j)]
            if b[0] == a[0]:
                continue
            ahead = float((xy[j] - xy[i]) @ np.array([math.cos(heading[i]), math.sin(heading[i])]))
            after = next(iter(g.successors(b)), b)  # where the new line goes next: not back the way the robot came
            turns = [abs(wrap_angle(float(h - heading[i]))) for h in (heading[j], g.nodes[after]["heading"])]
            if ahead >= -0.1 and max(turns) <= HOP_TURN:
                g.add_edge(a, b, weight=float(d[j]) + HOP_COST_M)
    return g


def lane_path(world: World, pose: Pose2D, route: Route, graph: nx.DiGraph | None = None, lead_in: float = 0.0) -> tuple[Vec2, ...]:
    """Waypoints from ``pose`` to the start of ``route``, arriving along it (so the robot faces
    the way the route goes), the last ``lead_in`` metres on the route itself (a closed route's end:
    what the robot sees there, its passes see too)."""
    g = graph if graph is not None else lane_graph(world)
    here = np.array([pose.x, pose.y])
    starts = [
        n for n, d in g.nodes(data=True) if abs(wrap_angle(d["heading"] - pose.theta)) <= FACING and np.linalg.norm(d["xy"] - here) <= 2.0
    ]
    if not starts:
        raise SimError(f"no route passes within 2 m of ({pose.x:.2f}, {pose.y:.2f}) heading {math.degrees(pose.theta):.0f} degrees")
    first = min(starts, key=lambda n: float(np.linalg.norm(g.nodes[n]["xy"] - here)))
    ring = sum(1 for n in g.nodes if n[0] == route.name)
    back = min(round(lead_in / STEP_M), ring - 1) if route.closed else 0
    goal = (route.name, (ring - back) % ring)
    tail = [(route.name, (ring - back + k) % ring) for k in range(1, back + 1)]
    g = g.copy()
    for _ in range(20):
        try:
            nodes = nx.shortest_path(g, first, goal, weight="weight")
        except nx.NetworkXNoPath as exc:
            raise SimError(f"no way along the routes from ({pose.x:.2f}, {pose.y:.2f}) to the start of {route.name}") from exc
        sharp = _sharp_hops(g, nodes)
        if not sharp:
            break
        g.remove_edges_from(sharp)  # two changes in a row that turn the robot round: find another way
    # The path begins a lookahead ahead of the robot and ends where the route starts.
    pts = [(pose.x, pose.y)] + [tuple(float(c) for c in g.nodes[n]["xy"]) for n in [*nodes, *tail]]
    return tuple((float(x), float(y)) for x, y in _simplify(pts))


SHARP_WINDOW_M = 2.5  # the path may not turn more than SHARP_TURN within this distance
SHARP_TURN = math.radians(135)


def _sharp_hops(g: nx.DiGraph, nodes: list[tuple[str, int]]) -> list[tuple[tuple[str, int], tuple[str, int]]]:
    """The changes of line in a stretch of the path that turns the robot nearly round."""
    xy = np.array([g.nodes[n]["xy"] for n in nodes])
    seg = np.diff(xy, axis=0)
    length = np.linalg.norm(seg, axis=1)
    heading = np.arctan2(seg[:, 1], seg[:, 0])
    at = np.concatenate([[0.0], np.cumsum(length)])
    bad = []
    for i in range(len(seg)):
        turn, j = 0.0, i
        while j + 1 < len(seg) and at[j + 1] - at[i] <= SHARP_WINDOW_M:
            turn += wrap_angle(float(heading[j + 1] - heading[j]))
            j += 1
            if abs(turn) > SHARP_TURN:
                bad += [(nodes[k], nodes[k + 1]) for k in range(i, j + 1) if nodes[k][0] != nodes[k + 1][0]]
                break
    return list(dict.fromkeys(bad))


def _simplify(pts: list[tuple[float, ...]]) -> list[tuple[float, ...]]:
    """Drop points on a straight line between their neighbours, and repeats."""
    out = [pts[0]]
    for k in range(1, len(pts) - 1):
        a, b, c = np.array(out[-1]), np.array(pts[k]), np.array(pts[k + 1])
        if np.linalg.norm(b - a) < 1e-6:
            continue
        u, v = b - a, c - b
        cross = abs(float(u[0] * v[1] - u[1] * v[0]))
        if cross > 1e-3 * max(float(np.linalg.norm(u) * np.linalg.norm(v)), 1e-9):
            out.append(pts[k])
    if np.linalg.norm(np.array(pts[-1]) - np.array(out[-1])) > 1e-6:
        out.append(pts[-1])
    return out
