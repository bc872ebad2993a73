"""Planning on the TNG: Dijkstra over places, with the recorded travel distances as costs.

The paper plans on the vertex graph, blind to where along a trajectory the robot is, where an
intersection lies and where the goal is. Here a plan is a sequence of *legs*: drive along vertex
``v`` from where the robot is (or where it entered ``v``) to the point where the next edge is
marked (or to the goal). Costs are odometry metres along each trajectory, from the recording:

* an edge ``i -> j`` is left at ``at_m`` on ``i`` (where it was marked) and entered at ``entry_m``
  on ``j`` (when known; otherwise at ``j``'s start);
* distance along a closed trajectory of length ``L`` from ``a`` to ``b`` is ``(b - a) mod L``.

So Dijkstra runs on a graph whose nodes are the start, every edge and the goal (networkx).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import networkx as nx

from tng_studio.errors import TngError
from tng_studio.store.records import Edge


class PlanError(TngError):
    """No plan: the message names the vertices and what is missing."""


@dataclass(frozen=True)
class GraphEdge:
    """What planning needs of an edge ``src -> dst`` (trajectory names)."""

    src: str
    dst: str
    at_m: float  # odometry metres along src where it is left
    entry_m: float  # odometry metres along dst where it is entered
    turn: float  # radians from src's heading to dst's at the switch (0 when unknown)
    approach_m: float = 0.0  # its recogniser is confirmed this many metres before the place (from the recording)

    @classmethod
    def of(cls, edge: Edge, names: Mapping[int, str], approach_m: float = 0.0) -> GraphEdge:
        """What planning needs of a stored edge that has a position along its source (``names``:
        trajectory ids to names); an unknown entry is ``dst``'s start, an unknown turn 0."""
        assert edge.at_m is not None, "an edge is planned only once it has a position along its source"
        return cls(names[edge.src], names[edge.dst], float(edge.at_m), float(edge.entry_m or 0.0), float(edge.turn or 0.0), approach_m)


@dataclass(frozen=True)
class Leg:
    """Drive along ``vertex`` for ``distance_m`` from ``from_m``; then take ``edge`` (None: the goal)."""

    vertex: str
    from_m: float
    to_m: float
    distance_m: float
    edge: GraphEdge | None


@dataclass(frozen=True)
class Plan:
    legs: tuple[Leg, ...]

    @property
    def vertices(self) -> list[str]:
        return [leg.vertex for leg in self.legs]

    @property
    def distance_m(self) -> float:
        return sum(leg.distance_m for leg in self.legs)

    def describe(self) -> str:
        return " -> ".join(f"{leg.vertex} ({leg.distance_m:.0f} m)" for leg in self.legs)


def along(a: float, b: float, length: float) -> float:
    """Metres from ``a`` forward to ``b`` on a closed trajectory of ``length`` metres."""
    return (b - a) % length if length > 0 else max(b - a, 0.0)


def plan(
    edges: Sequence[GraphEdge],
    lengths: Mapping[str, float],
    start: tuple[str, float],
    goal: tuple[str, float],
) -> Plan:
    """The shortest sequence of legs from ``start`` = (vertex, metres along it) to ``goal``.

    Raises:
        PlanError: a vertex is unknown, or the goal's vertex cannot be reached from the start's
            (the message names the vertices reachable from the start and those that are not).
    """
    for what, (v, _) in (("start", start), ("goal", goal)):
        if v not in lengths:
            raise PlanError(f"{what} vertex {v!r} is not a trajectory of this graph (known: {', '.join(sorted(lengths))})")
    g = nx.DiGraph()
    s_v, s_m = start
    t_v, t_m = goal
    if s_v == t_v:
        g.add_edge("start", "goal", weight=along(s_m, t_m, lengths[s_v]))
    for k, e in enumerate(edges):
        if e.src == s_v:
            g.add_edge("start", k, weight=along(s_m, e.at_m, lengths[e.src]))
        if e.dst == t_v:
            g.add_edge(k, "goal", weight=along(e.entry_m, t_m, lengths[e.dst]))
        for k2, e2 in enumerate(edges):
            if e2.src == e.dst and k2 != k:
                g.add_edge(k, k2, weight=along(e.entry_m, e2.at_m, lengths[e.dst]))
    if "goal" not in g or "start" not in g or not nx.has_path(g, "start", "goal"):
        reach = nx.DiGraph([(e.src, e.dst) for e in edges])
        reach.add_nodes_from(lengths)
        reachable = sorted(nx.descendants(reach, s_v) | {s_v})
        unreachable = sorted(set(lengths) - set(reachable))
        raise PlanError(
            f"no path from {s_v} to {t_v}: from {s_v} the graph reaches {', '.join(reachable)}; "
            f"unreachable: {', '.join(unreachable)}. Add an edge into {t_v} (mark an intersection) or start elsewhere"
        )
    nodes = nx.dijkstra_path(g, "start", "goal", weight="weight")
    legs: list[Leg] = []
    vertex, from_m = s_v, s_m
    for node in nodes[1:]:
        if node == "goal":
            legs.append(Leg(vertex, from_m, t_m, along(from_m, t_m, lengths[vertex]), None))
        else:
            e = edges[int(node)]
            legs.append(Leg(vertex, from_m, e.at_m, along(from_m, e.at_m, lengths[vertex]), e))
            vertex, from_m = e.dst, e.entry_m
    return Plan(tuple(legs))
