"""The graph diagram's SVG: two diagrams on one page (the Graph tab's and the Navigate tab's) each
draw their arrowheads with markers of their own."""

from __future__ import annotations

import re

from tng_studio.studio.graph_diagram import EdgeView, GraphView, VertexView, diagram_svg


def _view() -> GraphView:
    a = VertexView(1, "A", "#1c7ed6", None, (0.0, 0.0), 1)
    b = VertexView(2, "B", "#e8590c", None, (10.0, 0.0), 1)
    return GraphView((a, b), (EdgeView("A", "B", 10.0, 1, (), ()),), (), size=(20.0, 10.0))


def test_each_diagram_points_its_arrows_at_its_own_markers() -> None:
    """A marker is looked up by id across the whole page; one in a hidden tab is not drawn, so a
    diagram whose arrows named the other tab's markers drew edges without arrowheads."""
    graph = diagram_svg(_view(), plan=("A", "B"))
    nav = diagram_svg(_view(), height=220, plan=("A", "B"), svg_id="tng-nav-graph-svg")
    for svg, own in ((graph, "tng-graph-svg"), (nav, "tng-nav-graph-svg")):
        ids = set(re.findall(r'<marker id="([^"]+)"', svg))
        used = set(re.findall(r'marker-end="url\(#([^)]+)\)"', svg))
        assert used and used <= ids and all(i.startswith(f"{own}-") for i in ids), (used, ids)
    assert not set(re.findall(r' id="([^"]+)"', graph)) & set(re.findall(r' id="([^"]+)"', nav))
