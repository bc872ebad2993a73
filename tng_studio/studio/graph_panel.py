"""The Graph tab: the topological graph drawn two ways that agree — an SVG diagram in the panel and
markers in the 3D view (a clickable sphere on each trajectory's route, an arrow at each marked
intersection) — with editing (add / remove edges, snapshots from the camera or from recorded
frames, renaming vertices), validation warnings, and JSON import / export."""

from __future__ import annotations

import base64
import html
import itertools
import json
import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser

from sim.world import World
from tng_studio import graph_file
from tng_studio.errors import UsageError
from tng_studio.store import ProjectStore
from tng_studio.studio.proposals_panel import ProposalsPanel
from tng_studio.studio.scene import hex_rgb
from tng_studio.studio.server import Studio, guarded, notify, set_value
from tng_studio.studio.uploads import UploadLimit
from tng_studio.teach import TeachingService

NONE = "(choose)"  # the placeholder of every dropdown here: none changes its value on its own
MARKER_Z = 1.6  # vertex markers float above the cut-away walls (metres)
ARROW_Z = 1.3
PROPOSED_COLOR = "#9c36b5"  # proposed edges still to review (Propose graph)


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
    vertices = []
    for t in store.trajectories():
        anchor = None
        complete = [p for p in store.passes(t.id) if p.status == "complete"]
        if complete:
            frames = store.frames(complete[0].id)
            if frames:
                f = frames[len(frames) // 4]
                anchor = (f.gt_x, f.gt_y) if f.gt_x is not None and f.gt_y is not None else None
        vertices.append(VertexView(t.id, t.name, t.color, t.display, anchor, counts[t.name]["passes"]))
    names = {v.id: v.name for v in vertices}
    edges = []
    for e in store.edges():
        snaps = store.snapshots(kind="intersection", edge=(e.src, e.dst))
        images = tuple(i.image for s in snaps for i in s.images)
        places = tuple((i.gt_x, i.gt_y) for s in snaps for i in s.images[-1:] if i.gt_x is not None and i.gt_y is not None)
        edges.append(EdgeView(names[e.src], names[e.dst], e.weight, len(snaps), images, places))
    return GraphView(tuple(vertices), tuple(edges), tuple(store.validate().lines()), map_walls(world), size)


PLAN_COLOR = "#f08c00"  # the navigator's planned path and active vertex


def diagram_svg(
    view: GraphView,
    selected: str | None = None,
    width: int = 440,
    height: int = 320,
    active: str | None = None,
    plan: Sequence[str] = (),
    proposed: Sequence[tuple[str, str, float]] = (),
) -> str:
    """The graph as an SVG diagram laid out like the map: each vertex where its marker stands on the
    3D map (north up; a circle layout for vertices with neither a marker position nor a recorded
    pass), pushed apart where markers are too close to read, over the map's walls; directed edges
    as curved arrows (dashed orange when the edge has no snapshot).
    While navigating, the planned path (``plan``: vertex names in order) is drawn thick in
    ``PLAN_COLOR`` and the ``active`` vertex gets a ring (``class="vertex active"``). Proposed edges
    still to review (``proposed``: source, target, confidence) are dotted purple arcs bent the other
    way, labelled with their confidence (``class="edge proposed"``)."""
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
        pos[v.name] = (40 + x * (width - 80), 30 + y * (height - 60))
    r = 17
    pos = spread(pos, 2 * r + 46, (40, 30, width - 40, height - 30))
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {width} {height}" id="tng-graph-svg" role="img" '
        f'aria-label="graph with {n} vertices and {len(view.edges)} edges">',
        "<defs>",
        '<marker id="tng-arrow" viewBox="0 0 10 10" refX="9" refY="5" markerWidth="7" markerHeight="7" orient="auto-start-reverse">'
        '<path d="M0,0 L10,5 L0,10 z" fill="#495057"/></marker>',
        '<marker id="tng-arrow-warn" viewBox="0 0 10 10" refX="9" refY="5" markerWidth="7" markerHeight="7" '
        'orient="auto-start-reverse"><path d="M0,0 L10,5 L0,10 z" fill="#e8590c"/></marker>',
        '<marker id="tng-arrow-plan" viewBox="0 0 10 10" refX="9" refY="5" markerWidth="5" markerHeight="5" '
        f'orient="auto-start-reverse"><path d="M0,0 L10,5 L0,10 z" fill="{PLAN_COLOR}"/></marker>',
        '<marker id="tng-arrow-proposed" viewBox="0 0 10 10" refX="9" refY="5" markerWidth="6" markerHeight="6" '
        f'orient="auto-start-reverse"><path d="M0,0 L10,5 L0,10 z" fill="{PROPOSED_COLOR}"/></marker>',
        "</defs>",
        _backdrop(view, width, height),
    ]
    if n == 0:
        parts.append(f'<text x="{width / 2}" y="{height / 2}" text-anchor="middle" fill="#868e96" font-size="14">')
        parts.append("no trajectories yet: record one in the Teach tab</text>")
    for e in view.edges:
        (x1, y1), (x2, y2) = pos[e.src], pos[e.dst]
        dx, dy = x2 - x1, y2 - y1
        d = math.hypot(dx, dy) or 1.0
        ux, uy = dx / d, dy / d
        # Bend to the left of the direction of travel, so i -> j and j -> i are two separate arcs.
        mx, my = (x1 + x2) / 2 - uy * 0.18 * d, (y1 + y2) / 2 + ux * 0.18 * d
        sx, sy = _toward(x1, y1, mx, my, r + 2)
        ex, ey = _toward(x2, y2, mx, my, r + 4)
        warn = e.snapshots == 0
        on_plan = (e.src, e.dst) in planned_edges
        stroke = PLAN_COLOR if on_plan else "#e8590c" if warn else "#495057"
        dash = ' stroke-dasharray="5 4"' if warn and not on_plan else ""
        marker = "tng-arrow-plan" if on_plan else "tng-arrow-warn" if warn else "tng-arrow"
        parts.append(
            f'<path class="edge{" planned" if on_plan else ""}" data-src="{html.escape(e.src)}" data-dst="{html.escape(e.dst)}" '
            f'data-snapshots="{e.snapshots}" d="M{sx:.1f},{sy:.1f} Q{mx:.1f},{my:.1f} {ex:.1f},{ey:.1f}" fill="none" '
            f'stroke="{stroke}" stroke-width="{4 if on_plan else 2}"{dash} marker-end="url(#{marker})"><title>{html.escape(e.label)}: '
            f"{e.snapshots} snapshot(s), weight {e.weight:.1f} m{' (planned)' if on_plan else ''}</title></path>"
        )
        lx, ly = 0.5 * mx + 0.25 * (x1 + x2), 0.5 * my + 0.25 * (y1 + y2)
        parts.append(f'<text x="{lx:.1f}" y="{ly:.1f}" font-size="10" fill="{stroke}" text-anchor="middle">{e.snapshots}</text>')
    for src, dst, confidence in proposed:
        if src not in pos or dst not in pos:
            continue
        (x1, y1), (x2, y2) = pos[src], pos[dst]
        d = math.hypot(x2 - x1, y2 - y1) or 1.0
        ux, uy = (x2 - x1) / d, (y2 - y1) / d
        mx, my = (x1 + x2) / 2 + uy * 0.3 * d, (y1 + y2) / 2 - ux * 0.3 * d  # bent right: apart from the marked edges
        sx, sy = _toward(x1, y1, mx, my, r + 2)
        ex, ey = _toward(x2, y2, mx, my, r + 4)
        parts.append(
            f'<path class="edge proposed" data-src="{html.escape(src)}" data-dst="{html.escape(dst)}" '
            f'd="M{sx:.1f},{sy:.1f} Q{mx:.1f},{my:.1f} {ex:.1f},{ey:.1f}" fill="none" stroke="{PROPOSED_COLOR}" stroke-width="2" '
            f'stroke-dasharray="2 3" marker-end="url(#tng-arrow-proposed)"><title>proposed {html.escape(src)} → {html.escape(dst)}: '
            f"confidence {confidence:.2f}</title></path>"
        )
    for v in view.vertices:
        x, y = pos[v.name]
        ring = ' stroke="#212529" stroke-width="3"' if v.name == selected else ' stroke="white" stroke-width="2"'
        classes = "vertex" + (" planned" if v.name in plan else "") + (" active" if v.name == active else "")
        halo = ""
        if v.name == active:
            halo = f'<circle cx="{x:.1f}" cy="{y:.1f}" r="{r + 7}" fill="none" stroke="{PLAN_COLOR}" stroke-width="5"/>'
        elif v.name in plan:
            halo = (
                f'<circle cx="{x:.1f}" cy="{y:.1f}" r="{r + 5}" fill="none" stroke="{PLAN_COLOR}" stroke-width="2" stroke-dasharray="4 3"/>'
            )
        on_it = " (the robot is on it)" if v.name == active else ""
        parts.append(
            f'<g class="{classes}" data-name="{html.escape(v.name)}">{halo}'
            f'<circle cx="{x:.1f}" cy="{y:.1f}" r="{r}" fill="{v.color}"{ring}>'
            f"<title>{html.escape(v.name)}: {v.passes} complete pass(es){on_it}</title></circle>"
            f'<text x="{x:.1f}" y="{y + 4:.1f}" text-anchor="middle" font-size="11" font-weight="700" fill="white">'
            f"{html.escape(v.name[:6])}</text></g>"
        )
    parts.append("</svg>")
    return "".join(parts)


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


def _backdrop(view: GraphView, width: int, height: int) -> str:
    """The map's walls, faint, under the graph (the same placement as the vertices)."""
    if not view.walls:
        return ""
    w, h = view.size

    def px(p: tuple[float, float]) -> str:
        return f"{40 + p[0] / w * (width - 80):.1f},{30 + (1 - p[1] / h) * (height - 60):.1f}"

    d = " ".join(f"M{px(a)} L{px(b)}" for a, b in view.walls)
    return f'<path class="map" d="{d}" fill="none" stroke="#dee2e6" stroke-width="1.5" stroke-linecap="round"/>'


def _toward(x: float, y: float, tx: float, ty: float, dist: float) -> tuple[float, float]:
    d = math.hypot(tx - x, ty - y) or 1.0
    return x + (tx - x) / d * dist, y + (ty - y) / d * dist


class GraphPanel:
    def __init__(self, studio: Studio) -> None:
        self.studio = studio
        self.loop = studio.loop
        gui = studio.server.gui
        self._lock = threading.Lock()
        self._view = GraphView((), (), ())
        self._frames: list[Any] = []
        self._shown_edge_images: tuple[str, ...] | None = None
        self._navigation: tuple[str | None, tuple[str, ...]] = (None, ())  # active vertex, plan (Navigate tab)

        self.diagram = gui.add_html("")
        self.warnings = gui.add_html("")
        with gui.add_folder("Vertex"):
            self.vertex = gui.add_dropdown("Vertex", (NONE,), initial_value=NONE, hint="A taught trajectory: a vertex of the graph")
            self.vertex_name = gui.add_text("Rename vertex to", initial_value="")
            self.rename_btn = gui.add_button("Rename vertex", icon=viser.Icon.PENCIL)
            self.move_marker = gui.add_checkbox(
                "Move its marker: click the map", initial_value=False, hint="Each click on the floor of the 3D view puts the marker there"
            )
        with gui.add_folder("Edges"):
            self.edge = gui.add_dropdown(
                "Edge",
                (NONE,),
                initial_value=NONE,
                hint="A place where the robot can leave one trajectory for another (a marked intersection)",
            )
            self.edge_info = gui.add_html("")
            self.remove_btn = gui.add_button("Remove edge…", icon=viser.Icon.TRASH, color="red")
        with gui.add_folder("Add edge", expand_by_default=False):
            self.src = gui.add_dropdown("From", (NONE,), initial_value=NONE)
            self.dst = gui.add_dropdown("To", (NONE,), initial_value=NONE)
            self.add_btn = gui.add_button("Add edge", icon=viser.Icon.PLUS)
            self.capture_btn = gui.add_button("Add with a snapshot from the camera now", icon=viser.Icon.CAMERA)
            self.frame_pick = gui.add_slider("Frame of 'From'", min=0, max=1, step=1, initial_value=0, disabled=True)
            self.frame_preview = gui.add_image(np.zeros((120, 160, 3), np.uint8), label="Picked frame", format="jpeg")
            self.pick_btn = gui.add_button("Add with the picked frame as snapshot", icon=viser.Icon.PHOTO_PLUS)
        with gui.add_folder("Import / export", expand_by_default=False):
            self.export_btn = gui.add_button("Export graph JSON", icon=viser.Icon.DOWNLOAD)
            self.import_btn = gui.add_upload_button("Import graph JSON", icon=viser.Icon.UPLOAD, mime_type="application/json")
        self.proposals: ProposalsPanel | None = None
        self.proposals = ProposalsPanel(studio, self)

        self.vertex.on_update(lambda e: self._redraw_diagram())
        self.rename_btn.on_click(guarded("Rename vertex")(self._rename))
        studio.floor.add_mode("Move marker", self.move_marker, self._move_marker)
        self.edge.on_update(guarded("Edge")(lambda e: self._show_edge()))
        self.remove_btn.on_click(guarded("Remove edge")(self._remove))
        self.add_btn.on_click(guarded("Add edge")(lambda e: self._add(e, None)))
        self.capture_btn.on_click(guarded("Add edge")(lambda e: self._add(e, "camera")))
        self.pick_btn.on_click(guarded("Add edge")(lambda e: self._add(e, "frame")))
        self.src.on_update(guarded("From")(lambda e: self._load_frames()))
        self.frame_pick.on_update(guarded("Frame")(lambda e: self._show_frame()))
        self.export_btn.on_click(guarded("Export graph")(self._export))
        fix = f"a graph file is at most {graph_file.MAX_BYTES // 1_000_000} MB: import one written by 'Export graph JSON'"
        studio.uploads.limit(self.import_btn, UploadLimit(graph_file.MAX_BYTES, "Import graph", fix))
        self.import_btn.on_upload(guarded("Import graph")(self._import))
        self.refresh()

    # ---- reading and drawing ------------------------------------------------------------

    def refresh(self, select: str | None = None) -> None:
        world = self.studio.world
        view = self.loop.call(lambda s: read_graph(s.store, world))
        with self._lock:
            self._view = view
        names = [v.name for v in view.vertices]
        labels = [e.label for e in view.edges]
        with self.studio.server.atomic():
            # Each keeps its value while it is an option (a renamed vertex: its new name, ``select``), else the placeholder.
            renamed = select if select in names else None
            for dd, options, keep in (
                (self.vertex, names, self.vertex.value),
                (self.src, names, self.src.value),
                (self.dst, names, self.dst.value),
                (self.edge, labels, self.edge.value),
            ):
                opts = (NONE, *options)
                dd.options = opts
                moved = renamed if renamed is not None and dd is not self.edge and keep not in opts else None
                set_value(dd, moved or (keep if keep in opts else NONE))
            items = "".join(f'<div class="tng-warn">⚠ {html.escape(w)}</div>' for w in view.warnings)
            self.warnings.content = f'<div id="tng-warnings">{items or "<div class=tng-ok>✓ no validation warnings</div>"}</div>'
        self._redraw_diagram()
        self._draw_3d(view)
        self._show_edge()
        self._load_frames()
        if self.proposals is not None:
            self.proposals.reload()

    def redraw_diagram(self) -> None:
        self._redraw_diagram()

    def _redraw_diagram(self) -> None:
        with self._lock:
            view = self._view
            active, plan = self._navigation
        selected = self.vertex.value if self.vertex.value != NONE else None
        proposed = self.proposals.pending() if self.proposals is not None else []
        svg = diagram_svg(view, selected, active=active, plan=plan, proposed=proposed)
        self.diagram.content = f'<div class="tng-graph">{svg}</div>'

    def set_navigation(self, active: str | None, plan: Sequence[str]) -> None:
        """Highlight the navigator's active vertex and planned path (None, (): none) in the diagram."""
        with self._lock:
            if self._navigation == (active, tuple(plan)):
                return
            self._navigation = (active, tuple(plan))
        self._redraw_diagram()

    @property
    def view(self) -> GraphView:
        with self._lock:
            return self._view

    def _draw_3d(self, view: GraphView) -> None:
        scene = self.studio.server.scene
        scene.remove_by_name("/graph")
        anchors = {v.name: view.marker(v) for v in view.vertices}
        for v in view.vertices:
            at = anchors[v.name]
            if at is None:
                continue
            x, y = at
            marker = scene.add_icosphere(f"/graph/vertices/{v.id}", radius=0.45, color=hex_rgb(v.color), position=(x, y, MARKER_Z))
            scene.add_label(f"/graph/labels/{v.id}", v.name, position=(x, y, MARKER_Z + 0.7))
            marker.on_click(self._vertex_clicked(v.name))
        arrows, colors = [], []
        for e in view.edges:
            dst_anchor = anchors.get(e.dst)
            for px, py in e.places:
                # From where the intersection was marked, 2 m toward the target trajectory's marker.
                tx, ty = dst_anchor if dst_anchor else (px + 1.0, py)
                d = math.hypot(tx - px, ty - py) or 1.0
                arrows.append([(px, py, ARROW_Z), (px + (tx - px) / d * 2.0, py + (ty - py) / d * 2.0, ARROW_Z)])
                colors.append(hex_rgb(next(v.color for v in view.vertices if v.name == e.dst)))
        if arrows:
            scene.add_arrows(
                "/graph/edges",
                np.array(arrows, np.float32),
                np.array(colors, np.uint8),
                shaft_radius=0.07,
                head_radius=0.2,
                head_length=0.4,
            )

    def _vertex_clicked(self, name: str) -> Any:
        def clicked(event: Any) -> None:
            self.studio.floor.node_clicked()
            set_value(self.vertex, name)
            notify(event.client, "Vertex", f"selected {name} (Graph tab)", "blue", 3)

        return clicked

    def _edge_view(self) -> EdgeView | None:
        with self._lock:
            return next((e for e in self._view.edges if e.label == self.edge.value), None)

    def _show_edge(self) -> None:
        e = self._edge_view()
        if e is None:
            self._shown_edge_images = None
            with self._lock:
                some = bool(self._view.edges)
            self.edge_info.content = (
                '<div class="tng-status">choose an edge to see its snapshots</div>'
                if some
                else '<div class="tng-status">no edges yet: mark an intersection while recording, or add one</div>'
            )
            return
        if e.images == self._shown_edge_images:
            return
        self._shown_edge_images = e.images
        thumbs = "".join(
            f'<img alt="snapshot image {k + 1}" src="data:image/jpeg;base64,{_b64(self.studio.store.root / p)}">'
            for k, p in enumerate(e.images[:9])
        )
        more = f" (showing 9 of {len(e.images)})" if len(e.images) > 9 else ""
        self.edge_info.content = (
            f'<div id="tng-edge-info"><div class="tng-status"><b>{html.escape(e.label)}</b>: {e.snapshots} snapshot(s), '
            f"{len(e.images)} image(s){more}, weight {e.weight:.1f} m</div>"
            f'<div class="tng-thumbs">{thumbs or "<span class=tng-warn>no snapshot: add one (Add edge)</span>"}</div></div>'
        )

    def _load_frames(self) -> None:
        src = self.src.value
        if src == NONE:
            self._frames = []
        else:
            self._frames = self.loop.call(lambda s: s.store.trajectory_frames(src))
        n = len(self._frames)
        self.frame_pick.disabled = n < 2
        self.frame_pick.max = max(n - 1, 1)
        set_value(self.frame_pick, min(int(self.frame_pick.value), max(n - 1, 0)))
        self._show_frame()

    def _show_frame(self) -> None:
        k = int(self.frame_pick.value)
        if not self._frames or k >= len(self._frames):
            return
        f = self._frames[k]
        self.frame_preview.image = self.studio.store.load_image(f.image)
        self.frame_preview.label = f"Picked frame {k} of {self.src.value} ({f.odom_distance:.1f} m along its pass)"

    def tick(self) -> None:
        if self.proposals is not None:
            self.proposals.tick()

    # ---- editing ------------------------------------------------------------------------

    def _rename(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        old, new = self.vertex.value, self.vertex_name.value.strip()
        if old == NONE:
            raise UsageError("Vertex: none to rename yet; record a trajectory first")
        if not new:
            raise UsageError(f"Rename vertex to: is empty; type the new name for {old!r}")
        self.loop.call(lambda s: s.store.rename_trajectory(old, new))
        set_value(self.vertex_name, "")
        self.studio.panels_changed(select=new)

    def _move_marker(self, client: viser.ClientHandle, client_id: int, xy: tuple[float, float]) -> None:
        name = self.vertex.value
        if name == NONE:
            raise UsageError("Move marker: no vertex yet; record a trajectory first")
        w, h = self.studio.world.size
        if not (0 <= xy[0] <= w and 0 <= xy[1] <= h):
            raise UsageError(f"Move marker: ({xy[0]:.1f}, {xy[1]:.1f}) m is outside the map (0..{w:g} × 0..{h:g} m); click on the floor")
        self.loop.call(lambda s: s.store.set_display(name, xy[0] / w, xy[1] / h))
        self.studio.panels_changed(select=name)
        notify(client, "Marker moved", f"{name} at ({xy[0]:.1f}, {xy[1]:.1f}) m", "gray", 3)

    def _remove(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        e = self._edge_view()
        if e is None:
            raise UsageError("Edge: there is no edge to remove")
        client = event.client
        if client is None:
            return
        with client.gui.add_modal("Remove edge") as modal:
            client.gui.add_markdown(f"Remove the edge **{e.label}** and its {e.snapshots} snapshot(s)?")
            yes = client.gui.add_button(f"Remove {e.label}", color="red")
            no = client.gui.add_button("Cancel")

        @yes.on_click
        @guarded("Remove edge")
        def _(ev: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
            modal.close()
            self.loop.call(lambda s: s.store.remove_edge(e.src, e.dst))
            self.studio.panels_changed()
            notify(client, "Edge removed", e.label, "gray", 4)

        @no.on_click
        def _(ev: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
            modal.close()

    def _add(self, event: viser.GuiEvent[viser.GuiButtonHandle], snapshot: str | None) -> None:
        src, dst = self.src.value, self.dst.value
        if src == NONE or dst == NONE:
            raise UsageError("From / To: the graph needs two trajectories for an edge; record them first")
        if src == dst:
            raise UsageError(f"To: {dst!r} is also 'From'; an edge joins two different trajectories, pick another")
        frame = None
        if snapshot == "frame":
            k = int(self.frame_pick.value)
            if not self._frames or k >= len(self._frames):
                raise UsageError(f"Frame of 'From': {src} has no recorded frame to pick; record a pass of it first")
            frame = self._frames[k]

        def add(s: TeachingService) -> str:
            store = s.store
            if snapshot is None:
                store.add_edge(src, dst)
                return "no snapshot yet"
            if snapshot == "camera":
                image = s.sim.render()
                p = s.sim.pose
                snap = store.add_snapshot("intersection", src, images=[(image, (p.x, p.y, p.theta))], edge_to=dst)
            else:
                assert frame is not None
                snap = store.add_snapshot("intersection", src, frames=[frame], edge_to=dst)
            return f"snapshot {snap.id} with {len(snap.images)} image"

        what = self.loop.call(add)
        self.studio.panels_changed()
        set_value(self.edge, f"{src} → {dst}")
        self._show_edge()
        notify(event.client, "Edge added", f"{src} → {dst}: {what}", "green", 5)

    def _export(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        data = self.loop.call(lambda s: s.store.export_graph())
        if event.client is not None:
            name = f"{self.studio.store.name}-graph-{time.strftime('%Y%m%d-%H%M%S')}.json"
            event.client.send_file_download(name, json.dumps(data, indent=2).encode(), save_immediately=True)

    def _import(self, event: viser.GuiEvent[viser.GuiUploadButtonHandle]) -> None:
        f = event.target.value
        data = graph_file.decode(f.content, f"Import graph JSON: {f.name}")
        changes = self.loop.call(lambda s: graph_file.import_graph(s.store, data))
        self.studio.panels_changed()
        notify(event.client, "Graph imported", ", ".join(changes) if changes else "graph unchanged", "green", 8)


def _b64(path: Any) -> str:
    try:
        return base64.b64encode(path.read_bytes()).decode()
    except OSError:
        return ""
