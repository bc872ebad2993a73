"""The topological graph as the studio draws it: what is read from the store (:func:`read_graph`)
and the SVG diagram laid out like the map, north up (:func:`diagram_svg`), in the Graph tab's
sidebar, in the Navigate tab and, large, in the graph map window (``graph_map.py``)."""

from __future__ import annotations

import html
import itertools
import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from sim.world import World
from tng_studio.store import ProjectStore

# The navigator's planned path and active vertex: a hue no trajectory gets (store.PALETTE: red, green,
# blue, orange, purple, cyan, magenta, lime, teal, brown), so the plan never reads as one of them.
PLAN_COLOR = "#b44b87"
PROPOSED_COLOR = "#9c36b5"  # proposed edges still to review (Propose graph)
EDGE_COLOR = "#495057"
WARN_COLOR = "#e8590c"  # an edge without a snapshot
SELECTED_COLOR = "#1971c2"  # the edge selected in the graph map window


@dataclass(frozen=True)
class VertexView:
    id: int
    name: str
    color: str
    display: tuple[float, float] | None  # where the operator put its marker: 0..1 across the map, x east, y north
    anchor: tuple[float, float] | None  # a point on its recorded route (metres), if recorded
    passes: int


@dataclass(frozen=True)
class EdgeView:
    src: str
    dst: str
    weight: float
    snapshots: int
    images: tuple[str, ...]  # snapshot image paths relative to the project
    places: tuple[tuple[float, float], ...]  # where its snapshots were taken (metres; display only)

    @property
    def label(self) -> str:
        return f"{self.src} → {self.dst}"


@dataclass(frozen=True)
class GraphView:
    vertices: tuple[VertexView, ...]
    edges: tuple[EdgeView, ...]
    warnings: tuple[str, ...]
    walls: tuple[tuple[tuple[float, float], tuple[float, float]], ...] = ()  # the world's solid wall spans (metres), drawn faintly
    size: tuple[float, float] = (1.0, 1.0)  # the world's extent (metres)

    def marker(self, v: VertexView) -> tuple[float, float] | None:
        """Where ``v``'s marker stands on the map (metres): where the operator put it, else on its route."""
        if v.display is not None:
            return (v.display[0] * self.size[0], v.display[1] * self.size[1])
        return v.anchor


# Two vertices' markers, and the names shown over them in 3D, stand at least this far apart where
# their trajectories allow it: a name spans a few metres at the whole-building view, and two
# trajectories that meet often reach the same corridor a quarter of the way along.
MARKERS_APART_M = 6.0
MARKER_ALONG = 0.25  # a marker's preferred place: this fraction of its trajectory's first pass


def spread_markers(
    tracks: Mapping[str, np.ndarray], fixed: Sequence[tuple[float, float]] = (), apart_m: float = MARKERS_APART_M
) -> dict[str, tuple[float, float]]:
    """A marker position on each track (``(N, 2)`` positions in metres, in recorded order), in the
    order given: the recorded point nearest :data:`MARKER_ALONG` of the way along that is ``apart_m``
    from every marker placed before it and from ``fixed`` (markers the operator put); when no point
    of a track is that far, the one furthest from them."""
    placed = [tuple(map(float, f)) for f in fixed]
    out: dict[str, tuple[float, float]] = {}
    for name, xy in tracks.items():
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        if not len(xy):
            continue
        preference = np.abs(np.arange(len(xy)) - MARKER_ALONG * (len(xy) - 1))
        others = np.array(placed).reshape(-1, 2)
        gap = np.min(np.linalg.norm(xy[:, None, :] - others[None, :, :], axis=2), axis=1, initial=np.inf)
        ok = np.flatnonzero(gap >= apart_m)
        i = int(ok[np.argmin(preference[ok])]) if len(ok) else int(np.argmax(gap - 1e-9 * preference))
        out[name] = (float(xy[i, 0]), float(xy[i, 1]))
        placed.append(out[name])
    return out


def map_walls(world: World) -> tuple[tuple[tuple[float, float], tuple[float, float]], ...]:
    """The world's walls as segments (metres), openings left out: the diagram's backdrop."""
    out = []
    for wall in world.walls:
        (x0, y0), (x1, y1) = wall.start, wall.end
        length = wall.length or 1.0
        ux, uy = (x1 - x0) / length, (y1 - y0) / length
        for a, b in world.solid_spans(wall):
            out.append(((x0 + ux * a, y0 + uy * a), (x0 + ux * b, y0 + uy * b)))
    return tuple(out)


def read_graph(store: ProjectStore, world: World) -> GraphView:
    """What the graph panel draws, read in one go from the store; the diagram is laid out on
    ``world``'s map."""
    size = (float(world.size[0]), float(world.size[1]))
    counts = store.counts()
    trajectories = store.trajectories()
    tracks = {}
    for t in trajectories:
        complete = [p for p in store.passes(t.id) if p.status == "complete"]
        if complete and t.display is None:
            tracks[t.name] = np.array([(f.gt_x, f.gt_y) for f in store.frames(complete[0].id) if f.gt_x is not None and f.gt_y is not None])
    fixed = [(t.display[0] * size[0], t.display[1] * size[1]) for t in trajectories if t.display is not None]
    anchors = spread_markers(tracks, fixed)
    vertices = [VertexView(t.id, t.name, t.color, t.display, anchors.get(t.name), counts[t.name]["passes"]) for t in trajectories]
    names = {v.id: v.name for v in vertices}
    edges = []
    for e in store.edges():
        snaps = store.snapshots(kind="intersection", edge=(e.src, e.dst))
        images = tuple(i.image for s in snaps for i in s.images)
        places = tuple((i.gt_x, i.gt_y) for s in snaps for i in s.images[-1:] if i.gt_x is not None and i.gt_y is not None)
        edges.append(EdgeView(names[e.src], names[e.dst], e.weight, len(snaps), images, places))
    return GraphView(tuple(vertices), tuple(edges), tuple(store.validate().lines()), map_walls(world), size)


@dataclass(frozen=True)
class Look:
    """Sizes of a diagram (SVG user units, drawn at about that many pixels): the sidebar's is small,
    the graph map window's large. ``margin``: room around the map for the names under the circles."""

    width: int = 440
    height: int = 320
    radius: float = 14.0
    font: float = 10.0
    lane: float = 4.0  # i -> j and j -> i run side by side this far apart (each off the centre line)
    margin: tuple[float, float] = (40.0, 30.0)


SMALL = Look()


def large_look(view: GraphView, width: int = 960) -> Look:
    """The graph map window's sizes: ``width`` wide, as tall as the world's aspect asks (within reason)."""
    aspect = view.size[1] / view.size[0] if view.size[0] > 0 else 0.7
    return Look(width, int(min(max(width * aspect, 0.45 * width), 0.85 * width)), 20.0, 14.0, 6.0, (60.0, 40.0))


def text_width(text: str, font: float) -> float:
    """A generous estimate of a label's width (bold sans-serif), to keep it inside the diagram."""
    return 0.64 * font * len(text) + 4


def diagram_svg(
    view: GraphView,
    selected: str | None = None,
    width: int = 440,
    height: int = 320,
    active: str | None = None,
    plan: Sequence[str] = (),
    proposed: Sequence[tuple[str, str, float]] = (),
    *,
    look: Look | None = None,
    svg_id: str = "tng-graph-svg",
    selected_edge: tuple[str, str] | None = None,
    selected_vertices: Collection[str] = (),
    vertex_buttons: Mapping[str, str] | None = None,
    edge_buttons: Mapping[tuple[str, str], str] | None = None,
) -> str:
    """The graph as an SVG diagram laid out like the map: each vertex where its marker stands on the
    3D map (north up; a circle layout for vertices with neither a marker position nor a recorded
    pass), pushed apart where markers are too close to read, over the map's walls; its full name
    under its circle (never cut; moved inside the diagram at its edges). Directed edges are straight
    arrows; i -> j and j -> i run side by side as two lanes, each arrow pointing its way (dashed
    orange when the edge has no snapshot; the counts are in the tooltips).
    While navigating, the planned path (``plan``: vertex names in order) is drawn thick in
    ``PLAN_COLOR`` and the ``active`` vertex gets a ring (``class="vertex active"``). Proposed edges
    still to review (``proposed``: source, target, confidence) are dotted purple arcs
    (``class="edge proposed"``). ``selected_edge`` is drawn thicker, ``selected_vertices`` ringed
    like ``selected``. ``vertex_buttons`` / ``edge_buttons`` map a vertex name / an edge
    (source, target) to the id of a GUI button that a click on it presses."""
    lk = look or Look(width, height)
    width, height = lk.width, lk.height
    mx0, my0 = lk.margin
    planned_edges = set(itertools.pairwise(plan))
    n = len(view.vertices)
    pos: dict[str, tuple[float, float]] = {}
    for k, v in enumerate(view.vertices):
        at = view.marker(v)
        if at is not None:
            x = min(max(at[0] / view.size[0], 0.0), 1.0)
            y = 1.0 - min(max(at[1] / view.size[1], 0.0), 1.0)
        else:
            a = 2 * math.pi * k / max(n, 1) - math.pi / 2
            x, y = 0.5 + 0.36 * math.cos(a), 0.5 + 0.36 * math.sin(a)
        pos[v.name] = (mx0 + x * (width - 2 * mx0), my0 + y * (height - 2 * my0))
    r = lk.radius
    pos = spread(pos, 2 * r + 3.3 * lk.font, (mx0, my0, width - mx0, height - my0))
    arrow = max(6.0, lk.font * 0.75)
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {width} {height}" id="{svg_id}" role="img" '
        f'aria-label="graph with {n} vertices and {len(view.edges)} edges">',
        "<defs>",
        *(
            f'<marker id="{svg_id}-{name}" viewBox="0 0 10 10" refX="9" refY="5" markerWidth="{arrow:.0f}" '
            f'markerHeight="{arrow:.0f}" markerUnits="userSpaceOnUse" orient="auto"><path d="M0,0 L10,5 L0,10 z" fill="{color}"/></marker>'
            for name, color in (
                ("arrow", EDGE_COLOR),
                ("warn", WARN_COLOR),
                ("plan", PLAN_COLOR),
                ("proposed", PROPOSED_COLOR),
                ("selected", SELECTED_COLOR),
            )
        ),
        "</defs>",
        _backdrop(view, lk),
    ]
    if n == 0:
        parts.append(f'<text x="{width / 2}" y="{height / 2}" text-anchor="middle" fill="#868e96" font-size="{lk.font + 4}">')
        parts.append("no trajectories yet: record one in the Teach tab</text>")
    pairs = {(e.src, e.dst) for e in view.edges}
    for e in view.edges:
        (x1, y1), (x2, y2) = pos[e.src], pos[e.dst]
        d = math.hypot(x2 - x1, y2 - y1) or 1.0
        ux, uy = (x2 - x1) / d, (y2 - y1) / d
        # Its lane: to the right of the direction of travel when the reverse edge is drawn too (SVG y points down).
        off = lk.lane if (e.dst, e.src) in pairs else 0.0
        ox, oy = -uy * off, ux * off
        inset = math.sqrt(max(r * r - off * off, 0.0))
        sx, sy = x1 + ux * (inset + 1) + ox, y1 + uy * (inset + 1) + oy
        ex, ey = x2 - ux * (inset + 2) + ox, y2 - uy * (inset + 2) + oy
        warn = e.snapshots == 0
        on_plan = (e.src, e.dst) in planned_edges
        chosen = selected_edge == (e.src, e.dst)
        stroke = SELECTED_COLOR if chosen else PLAN_COLOR if on_plan else WARN_COLOR if warn else EDGE_COLOR
        dash = ' stroke-dasharray="6 4"' if warn and not on_plan else ""
        marker = "selected" if chosen else "plan" if on_plan else "warn" if warn else "arrow"
        widths = (4.0 if on_plan else 1.8) * (lk.font / 10) + (2.0 if chosen else 0.0)
        classes = "edge" + (" planned" if on_plan else "") + (" selected" if chosen else "")
        button = (edge_buttons or {}).get((e.src, e.dst))
        click = _onclick(button)
        tip = f"{e.label}: {e.snapshots} snapshot(s), weight {e.weight:.1f} m{' (planned)' if on_plan else ''}"
        if button:
            tip += " (click to select it)"
        parts.append(
            f'<path class="{classes}" data-src="{html.escape(e.src)}" data-dst="{html.escape(e.dst)}" '
            f'data-snapshots="{e.snapshots}" d="M{sx:.1f},{sy:.1f} L{ex:.1f},{ey:.1f}" fill="none" '
            f'stroke="{stroke}" stroke-width="{widths:.1f}"{dash} marker-end="url(#{svg_id}-{marker})"{click}>'
            f"<title>{html.escape(tip)}</title></path>"
        )
        if button:  # a wider invisible line takes the clicks (a thin one is hard to hit)
            parts.append(
                f'<path class="edge-hit" data-src="{html.escape(e.src)}" data-dst="{html.escape(e.dst)}" '
                f'd="M{sx:.1f},{sy:.1f} L{ex:.1f},{ey:.1f}" stroke="transparent" stroke-width="{2 * lk.lane:.0f}"'
                f' fill="none"{click}><title>{html.escape(tip)}</title></path>'
            )
    for src, dst, confidence in proposed:
        if src not in pos or dst not in pos:
            continue
        (x1, y1), (x2, y2) = pos[src], pos[dst]
        d = math.hypot(x2 - x1, y2 - y1) or 1.0
        ux, uy = (x2 - x1) / d, (y2 - y1) / d
        cx, cy = (x1 + x2) / 2 + uy * 0.3 * d, (y1 + y2) / 2 - ux * 0.3 * d  # an arc: apart from the marked edges' lanes
        sx, sy = _toward(x1, y1, cx, cy, r + 2)
        ex, ey = _toward(x2, y2, cx, cy, r + 4)
        parts.append(
            f'<path class="edge proposed" data-src="{html.escape(src)}" data-dst="{html.escape(dst)}" '
            f'd="M{sx:.1f},{sy:.1f} Q{cx:.1f},{cy:.1f} {ex:.1f},{ey:.1f}" fill="none" stroke="{PROPOSED_COLOR}" stroke-width="2" '
            f'stroke-dasharray="2 3" marker-end="url(#{svg_id}-proposed)"><title>proposed {html.escape(src)} → {html.escape(dst)}: '
            f"confidence {confidence:.2f}</title></path>"
        )
    for v in view.vertices:
        x, y = pos[v.name]
        ring = (
            ' stroke="#212529" stroke-width="3"'
            if v.name == selected or v.name in selected_vertices
            else ' stroke="white" stroke-width="2"'
        )
        classes = "vertex" + (" planned" if v.name in plan else "") + (" active" if v.name == active else "")
        halo = ""
        if v.name == active:
            halo = f'<circle cx="{x:.1f}" cy="{y:.1f}" r="{r + 7}" fill="none" stroke="{PLAN_COLOR}" stroke-width="5"/>'
        elif v.name in plan:
            halo = (
                f'<circle cx="{x:.1f}" cy="{y:.1f}" r="{r + 5}" fill="none" stroke="{PLAN_COLOR}" stroke-width="2" stroke-dasharray="4 3"/>'
            )
        on_it = " (the robot is on it)" if v.name == active else ""
        button = (vertex_buttons or {}).get(v.name)
        tip = f"{v.name}: {v.passes} complete pass(es){on_it}" + (" (click: add an edge from / to it)" if button else "")
        # The full name under the circle, on a white halo; moved inward at the diagram's edges, never cut.
        half = text_width(v.name, lk.font) / 2
        lx = min(max(x, half + 2), width - half - 2)
        ly = min(y + r + lk.font + 2, height - 3)
        parts.append(
            f'<g class="{classes}" data-name="{html.escape(v.name)}"{_onclick(button)}><title>{html.escape(tip)}</title>{halo}'
            f'<circle cx="{x:.1f}" cy="{y:.1f}" r="{r}" fill="{v.color}"{ring}/>'
            f'<text class="name" x="{lx:.1f}" y="{ly:.1f}" text-anchor="middle" font-size="{lk.font}" font-weight="700" fill="#212529" '
            f'stroke="white" stroke-width="3" paint-order="stroke" stroke-linejoin="round">{html.escape(v.name)}</text></g>'
        )
    parts.append("</svg>")
    return "".join(parts)


def _onclick(button_uuid: str | None) -> str:
    """An inline handler that presses the (hidden) GUI button ``button_uuid``: viser runs no
    scripts, but inline handlers in GUI HTML do run, and the button fires a Python callback."""
    if not button_uuid:
        return ""
    return f' style="cursor:pointer" onclick="document.getElementById(\'{html.escape(button_uuid)}\').click()"'


def spread(
    pos: dict[str, tuple[float, float]], gap: float, bounds: tuple[float, float, float, float], rounds: int = 80
) -> dict[str, tuple[float, float]]:
    """Push circles that stand closer than ``gap`` (centre to centre) apart, each by half of what is
    missing, within ``bounds`` (x0, y0, x1, y1): vertices whose markers are close on the map stay
    near their places and stay readable. Coincident ones part along a fixed direction per pair."""
    names = list(pos)
    xy = np.array([pos[n] for n in names], float).reshape(-1, 2)
    for _ in range(rounds):
        moved = False
        for i, j in itertools.combinations(range(len(names)), 2):
            d = xy[j] - xy[i]
            dist = float(np.hypot(*d))
            if dist >= gap:
                continue
            a = 2 * math.pi * (i * 7 + j * 3) / 17
            u = d / dist if dist > 1e-6 else np.array([math.cos(a), math.sin(a)])
            push = u * (gap - dist) / 2
            xy[i] -= push
            xy[j] += push
            moved = True
        xy[:, 0] = np.clip(xy[:, 0], bounds[0], bounds[2])
        xy[:, 1] = np.clip(xy[:, 1], bounds[1], bounds[3])
        if not moved:
            break
    return {n: (float(x), float(y)) for n, (x, y) in zip(names, xy, strict=True)}


def _backdrop(view: GraphView, lk: Look) -> str:
    """The map's walls, faint, under the graph (the same placement as the vertices)."""
    if not view.walls:
        return ""
    w, h = view.size
    mx0, my0 = lk.margin

    def px(p: tuple[float, float]) -> str:
        return f"{mx0 + p[0] / w * (lk.width - 2 * mx0):.1f},{my0 + (1 - p[1] / h) * (lk.height - 2 * my0):.1f}"

    d = " ".join(f"M{px(a)} L{px(b)}" for a, b in view.walls)
    return f'<path class="map" d="{d}" fill="none" stroke="#dee2e6" stroke-width="1.5" stroke-linecap="round"/>'


def _toward(x: float, y: float, tx: float, ty: float, dist: float) -> tuple[float, float]:
    d = math.hypot(tx - x, ty - y) or 1.0
    return x + (tx - x) / d * dist, y + (ty - y) / d * dist
