"""Graph files: reading, validating and importing a project's graph as networkx node-link JSON.

A graph file is what ``tng-studio project export --graph`` writes (``"format": "tng-graph"``).
Import checks the whole file first — types, finiteness, ranges, known vertices, duplicates —
and only then replaces the project's edges in one transaction (:meth:`ProjectStore.replace_graph`),
so a refused file changes nothing. Every error names the field path, the value and the fix.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tng_studio import checks
from tng_studio.errors import StoreError
from tng_studio.store import EdgeSpec, ProjectStore

__all__ = ["EdgeSpec", "GraphPlan", "decode", "import_graph", "parse", "read"]  # EdgeSpec: a record of the store

FORMAT = "tng-graph"
VERSION = 1
# A graph of a few dozen trajectories is a few kilobytes; larger files are not graphs.
MAX_BYTES = 2_000_000
MAX_ITEMS = 10_000
EXPORT_HINT = "export a graph with `tng-studio project export P --graph FILE` (or the studio's Export graph JSON)"


@dataclass(frozen=True)
class GraphPlan:
    """A validated graph file: the edges the project will have, and marker positions to set."""

    edges: tuple[EdgeSpec, ...]
    displays: tuple[tuple[str, tuple[float, float]], ...]


def decode(content: bytes | str, source: str) -> Any:
    """Decode a graph file's text; a StoreError names ``source`` when it is not JSON."""
    size = len(content)
    if size > MAX_BYTES:
        raise StoreError(f"{source}: {size:,} bytes; a graph file is at most {MAX_BYTES:,} bytes — {EXPORT_HINT}")
    try:
        text = content.decode("utf-8") if isinstance(content, bytes) else content
        return json.loads(text)
    except UnicodeDecodeError as exc:
        raise StoreError(f"{source}: not UTF-8 text ({exc.reason} at byte {exc.start}); {EXPORT_HINT}") from None
    except json.JSONDecodeError as exc:
        raise StoreError(f"{source}: not valid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}; {EXPORT_HINT}") from None
    except RecursionError:
        raise StoreError(f"{source}: JSON nested too deeply to be a graph file; {EXPORT_HINT}") from None


def read(path: str | Path) -> Any:
    """Read and decode the graph file at ``path``."""
    try:
        content = Path(path).read_bytes()
    except OSError as exc:
        raise StoreError(f"{path}: cannot read the graph file ({exc.strerror or exc}); check the path") from None
    return decode(content, str(path))


def parse(data: Any, known: set[str], project: str = "the project") -> GraphPlan:
    """Validate a decoded graph file against the trajectory names ``known``."""
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise StoreError(f'graph JSON: expected an object with "format": "{FORMAT}"; {EXPORT_HINT}')
    version = data.get("version", VERSION)
    if version != VERSION or isinstance(version, bool):
        raise checks.fail("version", f"{VERSION} (the graph format this TNG Studio reads)", version)
    nodes, links = data.get("nodes"), data.get("edges", data.get("links"))
    for key, value in (("nodes", nodes), ("edges", links)):
        if not isinstance(value, list) or len(value) > MAX_ITEMS:
            raise checks.fail(key, f"a list of at most {MAX_ITEMS} items (networkx node-link form)", value)
    assert isinstance(nodes, list) and isinstance(links, list)
    names = ", ".join(sorted(known)) or "none yet"
    displays: list[tuple[str, tuple[float, float]]] = []
    seen_nodes: set[str] = set()
    for i, node in enumerate(nodes):
        path = f"nodes[{i}]"
        if not isinstance(node, dict):
            raise checks.fail(path, "an object with an id", node)
        name = _vertex(node.get("id"), f"{path}.id", known, project, names)
        if name in seen_nodes:
            raise StoreError(f"{path}.id: {name!r} is listed twice; list each trajectory once")
        seen_nodes.add(name)
        xy = checks.display(node.get("display"), f"{path}.display")
        if xy is not None:
            displays.append((name, xy))
    edges: list[EdgeSpec] = []
    seen_edges: dict[tuple[str, str], int] = {}
    for i, link in enumerate(links):
        path = f"edges[{i}]"
        if not isinstance(link, dict):
            raise checks.fail(path, "an object with source and target", link)
        src = _vertex(link.get("source"), f"{path}.source", known, project, names)
        dst = _vertex(link.get("target"), f"{path}.target", known, project, names)
        if src == dst:
            raise StoreError(f"{path}: {src} -> {dst} is a self-loop; an edge joins two different trajectories")
        if (src, dst) in seen_edges:
            raise StoreError(f"{path}: {src} -> {dst} is already edges[{seen_edges[src, dst]}]; list each edge once")
        seen_edges[src, dst] = i
        edges.append(
            EdgeSpec(
                src,
                dst,
                weight=checks.metres(link.get("weight"), f"{path}.weight", positive=True),
                at_m=checks.metres(link.get("at_m"), f"{path}.at_m"),
                entry_m=checks.metres(link.get("entry_m"), f"{path}.entry_m"),
                turn=checks.radians(link.get("turn"), f"{path}.turn"),
            )
        )
    return GraphPlan(tuple(edges), tuple(displays))


def _vertex(value: Any, path: str, known: set[str], project: str, names: str) -> str:
    if not isinstance(value, str) or value not in known:
        raise StoreError(f"{path}: {checks.show(value)} is not a trajectory of project {project!r} (its trajectories: {names})")
    return value


def import_graph(store: ProjectStore, data: Any) -> list[str]:
    """Replace the project's edges (and vertex marker positions) with those of a decoded graph
    file, all or nothing. Returns what changed, e.g. ``["added T1 -> T2", "removed T2 -> T1"]``."""
    plan = parse(data, {t.name for t in store.trajectories()}, store.name)
    return store.replace_graph(plan.edges, plan.displays)
