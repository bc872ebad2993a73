"""The graph map window: the topological graph large, over the 3D view — the map's walls, a vertex
per trajectory with its full name, an arrow per edge (i -> j and j -> i side by side), the
navigator's plan — with its edges editable there.

A click on an edge selects it (for Remove); a click on a vertex fills *New edge from*, then *New
edge to*. The window is a viser panel floating over the 3D view's left side (the robot's camera
floats at its bottom left and the controls stay on the right); it is shown to every browser, as
the rest of the studio is, and the Graph tab's *Open the graph map* and its own *Close* toggle it.
Editing calls the Graph tab's own methods (:meth:`GraphPanel.add_edge`,
:meth:`GraphPanel.confirm_remove`), so both places behave alike."""

from __future__ import annotations

import html
import threading
from typing import TYPE_CHECKING, Any

import viser

from tng_studio.errors import UsageError
from tng_studio.studio.callbacks import guarded, set_value
from tng_studio.studio.graph_diagram import GraphView, diagram_svg, large_look

if TYPE_CHECKING:
    from tng_studio.studio.server import Studio

if TYPE_CHECKING:
    from tng_studio.studio.graph_panel import GraphPanel

NONE = "(choose)"
WINDOW_X, WINDOW_Y = 15, 15  # pixels from the 3D view's top left
WINDOW_W, WINDOW_H = 850, 720  # fits left of the controls at 1280 × 800 (they float from x = 881)


def _wrapper(uuid: str, kind: str) -> str:
    """A CSS selector for the block viser wraps a GUI element in (a button's, or a dropdown's)."""
    if kind == "button":
        return f"div:has(> button[id='{uuid}'])"
    return f"div:has(> div.mantine-Flex-root input[id='{uuid}'])"


def layout_css(anchor: str, rows: list[list[tuple[str, str, str]]], hidden: list[str]) -> str:
    """Lay the window's controls out in rows (each control: (uuid, kind, width)), everything else
    full width, and hide the click buttons. ``anchor`` is a button of the window: its wrapper's
    parent is the window's content, made a wrapping flex row."""
    content = f"div:has(> div > button[id='{anchor}'])"
    rules = [
        f"{content} {{ display: flex; flex-wrap: wrap; align-items: flex-end; }}",
        f"{content} > * {{ flex: 0 0 100%; min-width: 0; }}",
    ]
    for row in rows:
        for uuid, kind, width in row:
            rules.append(
                f"{content} > {_wrapper(uuid, kind)} {{ flex: 0 0 {width}; box-sizing: border-box; margin-inline: 0 !important; "
                "padding-inline: 0.4em !important; }"
            )
    if hidden:
        rules.append(f"{', '.join(_wrapper(u, 'button') for u in hidden)} {{ display: none !important; }}")
    return "<style>" + "\n".join(rules) + "</style>"


class GraphMap:
    """The graph map window of ``graph`` (the Graph tab), built hidden."""

    def __init__(self, studio: Studio, graph: GraphPanel) -> None:
        self.studio, self.graph = studio, graph
        gui = studio.server.gui
        self._lock = threading.Lock()
        self._rebuilding = threading.Lock()
        self._clicks: list[Any] = []  # the hidden buttons a click on a vertex or an edge presses
        self._vertex_buttons: dict[str, str] = {}
        self._edge_buttons: dict[tuple[str, str], str] = {}
        self._shown_keys: tuple[Any, ...] | None = None
        self._last_svg = ""
        self.window = gui.add_panel(visible=False)
        with self.window.add_tab("Graph map", viser.Icon.MAP_2) as self._tab:
            self.edge = gui.add_dropdown("Selected edge", (NONE,), initial_value=NONE, hint="Click an arrow on the map to select it")
            self.remove_btn = gui.add_button("Remove this edge…", icon=viser.Icon.TRASH, color="red")
            self.close_btn = gui.add_button("Close the map", icon=viser.Icon.X, color="gray")
            self.src = gui.add_dropdown("New edge from", (NONE,), initial_value=NONE, hint="Click a vertex on the map: from, then to")
            self.dst = gui.add_dropdown("New edge to", (NONE,), initial_value=NONE)
            self.add_btn = gui.add_button("Add this edge", icon=viser.Icon.PLUS, hint="Without a snapshot: mark it while recording")
            self.diagram = gui.add_html("")
            self.css = gui.add_html("")
        self.window.float(x=WINDOW_X, y=WINDOW_Y, width=WINDOW_W, height=WINDOW_H)
        self.remove_btn.on_click(guarded("Remove edge")(self._remove))
        self.add_btn.on_click(guarded("Add edge")(self._add))
        self.close_btn.on_click(lambda e: self.close())
        self.edge.on_update(lambda e: self.redraw())
        self.src.on_update(lambda e: self.redraw())
        self.dst.on_update(lambda e: self.redraw())

    @property
    def is_open(self) -> bool:
        return bool(self.window.visible)

    def open(self) -> None:
        if not self.window.visible:
            self.window.visible = True
        self.reload()
        self.window.expand()

    def close(self) -> None:
        if self.window.visible:
            self.window.visible = False

    # ---- reading and drawing ------------------------------------------------------------

    def reload(self) -> None:
        """The graph changed: new options and click buttons (when the vertices or edges changed), then redraw."""
        view = self.graph.view
        names = [v.name for v in view.vertices]
        edges = [(e.src, e.dst) for e in view.edges]
        labels = [e.label for e in view.edges]
        with self.studio.server.atomic():
            for dd, options in ((self.edge, labels), (self.src, names), (self.dst, names)):
                opts = (NONE, *options)
                if tuple(dd.options) != opts:
                    keep = dd.value
                    dd.options = opts
                    set_value(dd, keep if keep in opts else NONE)
        keys = (tuple(names), tuple(edges))
        with self._rebuilding:  # (the project changes from callbacks' threads and the ticker's)
            if keys != self._shown_keys:
                self._shown_keys = keys
                self._rebuild_clicks(names, edges)
        self.redraw()

    def _rebuild_clicks(self, names: list[str], edges: list[tuple[str, str]]) -> None:
        for b in self._clicks:
            b.remove()
        gui = self.studio.server.gui
        clicks, vertex_buttons, edge_buttons = [], {}, {}
        with self._tab:
            for name in names:
                b = gui.add_button(f"map: vertex {name}")
                b.on_click(guarded("Graph map")(self._vertex_clicked(name)))
                clicks.append(b)
                vertex_buttons[name] = b._impl.uuid
            for src, dst in edges:
                b = gui.add_button(f"map: edge {src} → {dst}")
                b.on_click(guarded("Graph map")(self._edge_clicked(f"{src} → {dst}")))
                clicks.append(b)
                edge_buttons[(src, dst)] = b._impl.uuid
        with self._lock:
            self._clicks, self._vertex_buttons, self._edge_buttons = clicks, vertex_buttons, edge_buttons
        rows = [
            [
                (self.edge._impl.uuid, "select", "50%"),
                (self.remove_btn._impl.uuid, "button", "25%"),
                (self.close_btn._impl.uuid, "button", "25%"),
            ],
            [
                (self.src._impl.uuid, "select", "37.5%"),
                (self.dst._impl.uuid, "select", "37.5%"),
                (self.add_btn._impl.uuid, "button", "25%"),
            ],
        ]
        self.css.content = layout_css(self.close_btn._impl.uuid, rows, [b._impl.uuid for b in clicks])

    def redraw(self) -> None:
        """Draw the map again (only while the window is open, and only when it changed)."""
        if not self.window.visible:
            return
        view: GraphView = self.graph.view
        active, plan = self.graph.navigation
        chosen = next((e for e in view.edges if e.label == self.edge.value), None)
        with self._lock:
            vertex_buttons, edge_buttons = dict(self._vertex_buttons), dict(self._edge_buttons)
        marked = {self.src.value, self.dst.value} - {NONE}
        svg = diagram_svg(
            view,
            None,
            active=active,
            plan=plan,
            proposed=self.graph.proposals.pending() if self.graph.proposals is not None else [],
            look=large_look(view),
            svg_id="tng-graph-map-svg",
            selected_edge=(chosen.src, chosen.dst) if chosen is not None else None,
            selected_vertices=marked,
            vertex_buttons=vertex_buttons,
            edge_buttons=edge_buttons,
        )
        about = (
            f"{len(view.vertices)} vertices (trajectories), {len(view.edges)} edges (intersections). "
            "Click an arrow to select it; click a vertex, then another, to add an edge between them."
        )
        if chosen is not None:
            about = f"<b>{html.escape(chosen.label)}</b>: {chosen.snapshots} snapshot(s), weight {chosen.weight:.1f} m. " + about
        if plan:
            about += f" The plan ({' → '.join(html.escape(v) for v in plan)}) is drawn in orange."
        content = f'<div class="tng-graph tng-graph-map" id="tng-graph-map"><div class="tng-status">{about}</div>{svg}</div>'
        if content != self._last_svg:
            self._last_svg = content
            self.diagram.content = content

    # ---- clicks and editing --------------------------------------------------------------

    def _vertex_clicked(self, name: str) -> Any:
        def clicked(event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
            # From first; then To; a third click starts a new pair.
            if self.src.value == NONE or (self.dst.value != NONE and self.src.value != NONE):
                set_value(self.src, name)
                set_value(self.dst, NONE)
            elif name != self.src.value:
                set_value(self.dst, name)
            self.redraw()

        return clicked

    def _edge_clicked(self, label: str) -> Any:
        def clicked(event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
            set_value(self.edge, label)
            self.redraw()

        return clicked

    def _edge(self) -> tuple[str, str]:
        view = self.graph.view
        chosen = next((e for e in view.edges if e.label == self.edge.value), None)
        if chosen is None:
            raise UsageError("Selected edge: none is selected; click an arrow on the map (or choose one here)")
        return chosen.src, chosen.dst

    def _remove(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        src, dst = self._edge()
        self.graph.confirm_remove(event.client, src, dst)

    def _add(self, event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        src, dst = self.src.value, self.dst.value
        if src == NONE or dst == NONE:
            raise UsageError("New edge from / to: choose both (click a vertex on the map, then another)")
        self.graph.add_edge(event.client, src, dst, None)
        set_value(self.edge, f"{src} → {dst}")
        set_value(self.src, NONE)
        set_value(self.dst, NONE)
        self.redraw()
