"""The scripted operator's drive from one route's start to the next's (``record --continuous``):
along the routes' own lines, arriving along the target route, never turning round on the spot."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from sim.errors import SimError
from sim.geometry import Polyline, wrap_angle
from sim.lanes import _sharp_hops, lane_graph, lane_path
from sim.world import World


def test_every_office_route_start_is_reached_from_every_other_arriving_along_it(office: World) -> None:
    g = lane_graph(office)
    for a in office.routes:
        here = Polyline.of(a.waypoints, a.closed).pose_at(0.0)
        for b in office.routes:
            if b.name == a.name:
                continue
            path = np.array(lane_path(office, here, b, g))
            assert np.allclose(path[-1], b.waypoints[0]), f"{a.name} -> {b.name} ends at {path[-1]}"
            last = path[-1] - path[-2]
            start = Polyline.of(b.waypoints, b.closed).heading_at(0.0)
            assert abs(wrap_angle(math.atan2(last[1], last[0]) - start)) < math.radians(30), f"{a.name} -> {b.name} arrives across {b.name}"
            seg = np.diff(path, axis=0)
            headings = np.arctan2(seg[:, 1], seg[:, 0])
            turns = [abs(wrap_angle(float(y - x))) for x, y in itertools.pairwise(headings)]
            sharpest = math.degrees(max(turns, default=0.0))
            assert sharpest <= 100, f"{a.name} -> {b.name} turns {sharpest:.0f} degrees at once"


def test_a_path_that_would_turn_round_is_found_and_avoided(office: World) -> None:
    g = lane_graph(office)
    t1 = Polyline.of(office.route("T1").waypoints, True).pose_at(0.0)
    path = lane_path(office, t1, office.route("T2"), g)
    # T2 starts heading north on C, which T1 drives south: the way round, not a U-turn where they pass.
    assert Polyline.of(path, False).length > 60.0
    nodes = [min(g.nodes, key=lambda n, p=p: float(np.linalg.norm(g.nodes[n]["xy"] - np.array(p)))) for p in path]
    assert not _sharp_hops(g, nodes)


def test_separate_loops_cannot_be_driven_between(loops: World) -> None:
    here = Polyline.of(loops.route("L1").waypoints, True).pose_at(0.0)
    with pytest.raises(SimError, match=r"no way along the routes .* to the start of L2"):
        lane_path(loops, here, loops.route("L2"))
