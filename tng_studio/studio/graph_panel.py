"""The Graph tab: the topological graph drawn two ways that agree — an SVG diagram in the panel
(large in the graph map window, :mod:`~tng_studio.studio.graph_map`) and markers in the 3D view (a
clickable sphere on each trajectory's route, an arrow at each marked intersection) — with editing
(add / remove edges, snapshots from the camera or from recorded frames, renaming vertices),
validation warnings, and JSON import / export."""

from __future__ import annotations

import base64
import html
import json
import math
import threading
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from tng_studio import graph_file
from tng_studio.errors import UsageError
from tng_studio.studio.callbacks import guarded, notify, set_value
from tng_studio.studio.graph_diagram import (
    PLAN_COLOR,
    PROPOSED_COLOR,
    EdgeView,
    GraphView,
    VertexView,
    diagram_svg,
    map_walls,
    read_graph,
)
from tng_studio.studio.graph_map import GraphMap
from tng_studio.studio.proposals_panel import ProposalsPanel
from tng_studio.studio.scene import hex_rgb
from tng_studio.studio.uploads import UploadLimit
from tng_studio.teach import TeachingService

if TYPE_CHECKING:
    from tng_studio.studio.server import Studio

NONE = "(choose)"  # the placeholder of every dropdown here: none changes its value on its own
MARKER_Z = 1.6  # vertex markers float above the cut-away walls (metres)
ARROW_Z = 1.3

__all__ = [
    "ARROW_Z",
    "MARKER_Z",
    "NONE",
    "PLAN_COLOR",
    "PROPOSED_COLOR",
    "EdgeView",
    "GraphPanel",
    "GraphView",
    "VertexView",
    "map_walls",
    "read_graph",
]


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

        self.open_map_btn = gui.add_button(
            "Open the graph map", icon=viser.Icon.MAP_2, hint="The graph large, over the 3D view, with its edges editable there"
        )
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
        self.map: GraphMap | None = None
        self.proposals = ProposalsPanel(studio, self)
        self.map = graph_map = GraphMap(studio, self)
        self.open_map_btn.on_click(guarded("Graph map")(lambda e: graph_map.open()))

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
        if self.map is not None:
            self.map.reload()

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
        if self.map is not None:
            self.map.redraw()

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

    @property
    def navigation(self) -> tuple[str | None, tuple[str, ...]]:
        """The navigator's active vertex and planned path (None, (): not navigating)."""
        with self._lock:
            return self._navigation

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
        self.confirm_remove(event.client, e.src, e.dst)

    def confirm_remove(self, client: viser.ClientHandle | None, src: str, dst: str) -> None:
        """Ask ``client`` to confirm, then remove the edge ``src`` -> ``dst`` with its snapshots (the
        sidebar's and the graph map window's Remove buttons)."""
        with self._lock:
            e = next((x for x in self._view.edges if (x.src, x.dst) == (src, dst)), None)
        if e is None:
            raise UsageError(f"Remove edge: there is no edge {src} → {dst} (any more); choose another")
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
        self.add_edge(event.client, self.src.value, self.dst.value, snapshot)
        set_value(self.edge, f"{self.src.value} → {self.dst.value}")
        self._show_edge()

    def add_edge(self, client: viser.ClientHandle | None, src: str, dst: str, snapshot: str | None) -> None:
        """Add the edge ``src`` -> ``dst``: without a snapshot (``None``), with one from the camera now
        (``"camera"``) or with the frame picked under "Frame of 'From'" (``"frame"``)."""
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
        notify(client, "Edge added", f"{src} → {dst}: {what}", "green", 5)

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
