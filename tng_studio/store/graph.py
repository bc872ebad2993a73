"""The graph's edges, and the graph as networkx data: exported, and replaced whole by a checked
graph file (:mod:`tng_studio.graph_file`)."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from tng_studio import checks
from tng_studio.errors import StoreError
from tng_studio.store.recordings import Recordings
from tng_studio.store.records import Edge, EdgeSpec, as_dict, to_edge


class GraphEdges(Recordings):
    """The edges between trajectories and the graph they make."""

    # ---- graph -----------------------------------------------------------------------------

    def edges(self) -> list[Edge]:
        rows = self.db.execute("SELECT * FROM edges ORDER BY id").fetchall()
        travel = self._travel()
        return [to_edge(as_dict(self.db, "edges", r), travel) for r in rows]

    def edge(self, src: int | str, dst: int | str) -> Edge:
        s, d = self.trajectory(src), self.trajectory(dst)
        row = self.db.execute("SELECT * FROM edges WHERE src_id = ? AND dst_id = ?", [s.id, d.id]).fetchone()
        if row is None:
            raise StoreError(f"edge {s.name} -> {d.name}: not in the graph; add it first")
        return to_edge(as_dict(self.db, "edges", row), self._travel())

    def add_edge(
        self,
        src: int | str,
        dst: int | str,
        at_m: float | None = None,
        entry_m: float | None = None,
        turn: float | None = None,
        weight: float | None = None,
    ) -> Edge:
        """Add the edge src -> dst, or return the existing one (filling in what it lacked)."""
        s, d = self.trajectory(src), self.trajectory(dst)
        if s.id == d.id:
            raise StoreError(f"edge {s.name} -> {d.name}: an edge joins two different trajectories")
        where = f"edge {s.name} -> {d.name}"
        values = (
            checks.metres(at_m, f"{where}: at_m"),
            checks.metres(entry_m, f"{where}: entry_m"),
            checks.radians(turn, f"{where}: turn"),
            checks.metres(weight, f"{where}: weight", positive=True),
        )
        with self._writing(where):
            self._upsert_edge(s.id, d.id, *values)
        return self.edge(s.id, d.id)

    def _upsert_edge(self, src: int, dst: int, at_m: float | None, entry_m: float | None, turn: float | None, weight: float | None) -> bool:
        """Insert the edge, or fill in what the existing one lacks; True if it is new. Checked values only."""
        existing = self.db.execute("SELECT id FROM edges WHERE src_id = ? AND dst_id = ?", [src, dst]).fetchone()
        if existing:
            self.db.execute(
                "UPDATE edges SET at_m = COALESCE(at_m, ?), entry_m = COALESCE(entry_m, ?), turn = COALESCE(turn, ?) WHERE id = ?",
                [at_m, entry_m, turn, existing[0]],
            )
            return False
        self.db.execute(
            "INSERT INTO edges (src_id, dst_id, weight, at_m, entry_m, turn, display, created) VALUES (?, ?, ?, ?, ?, ?, '{}', ?)",
            [src, dst, weight, at_m, entry_m, turn, time.time()],
        )
        return True

    def remove_edge(self, src: int | str, dst: int | str) -> None:
        e = self.edge(src, dst)
        with self._writing("the edge removal"):
            files = self._delete_edge(e.id)
        self._remove_files(files)

    def _delete_edge(self, edge_id: int) -> list[str]:
        """Delete an edge with its snapshots, inside the caller's transaction; returns the image
        files to delete once it commits."""
        files: list[str] = []
        for (sid,) in self.db.execute("SELECT id FROM snapshots WHERE edge_id = ?", [edge_id]).fetchall():
            files += self._own_images(sid)
            self.db.execute("DELETE FROM snapshot_images WHERE snapshot_id = ?", [sid])
            self.db.execute("DELETE FROM snapshots WHERE id = ?", [sid])
        self.db.execute("DELETE FROM edges WHERE id = ?", [edge_id])
        return files

    def _travel(self) -> dict[int, float]:
        """Per trajectory id: mean odometry length of its complete passes (metres)."""
        return {
            tid: float(m or 0.0)
            for tid, m in self.db.execute(
                "SELECT trajectory_id, AVG(distance) FROM passes WHERE status = 'complete' GROUP BY trajectory_id"
            )
        }

    def graph(self) -> Any:
        """The TNG as a networkx DiGraph: nodes are trajectory names with plain-data attributes."""
        import networkx as nx

        g = nx.DiGraph(project=self.name)
        names = {}
        for t in self.trajectories():
            names[t.id] = t.name
            g.add_node(
                t.name,
                id=t.id,
                color=t.color,
                world=t.world,
                route=t.route,
                display=list(t.display) if t.display else None,
            )
        snaps = {
            eid: n for eid, n in self.db.execute("SELECT edge_id, COUNT(*) FROM snapshots WHERE kind = 'intersection' GROUP BY edge_id")
        }
        for e in self.edges():
            g.add_edge(
                names[e.src],
                names[e.dst],
                id=e.id,
                weight=e.weight,
                at_m=e.at_m,
                entry_m=e.entry_m,
                turn=e.turn,
                snapshots=int(snaps.get(e.id, 0)),
            )
        return g

    def export_graph(self) -> dict[str, Any]:
        """The graph in networkx node-link form (``nx.node_link_graph`` reads it back)."""
        import networkx as nx

        data: dict[str, Any] = nx.node_link_data(self.graph(), edges="edges")
        data["format"] = "tng-graph"
        data["version"] = 1
        return data

    def replace_graph(self, edges: Sequence[EdgeSpec], displays: Sequence[tuple[str, tuple[float, float]]] = ()) -> list[str]:
        """Make the graph's edges ``edges`` (checked by :mod:`tng_studio.graph_file`) and set vertex
        marker positions, in one transaction: an edge not listed is removed with its snapshots, a
        new one added, an existing one keeps what it has and gains what it lacked. Image files of
        removed snapshots are deleted after the commit. Returns what changed."""
        ids = {t.name: t.id for t in self.trajectories()}
        names = {v: k for k, v in ids.items()}
        wanted = {(e.src, e.dst) for e in edges}
        changes: list[str] = []
        with self._writing("the imported graph"):
            files: list[str] = []
            for eid, src, dst in self.db.execute("SELECT id, src_id, dst_id FROM edges ORDER BY id").fetchall():
                if (names[src], names[dst]) not in wanted:
                    files += self._delete_edge(eid)
                    changes.append(f"removed {names[src]} -> {names[dst]}")
            for e in edges:
                if self._upsert_edge(ids[e.src], ids[e.dst], e.at_m, e.entry_m, e.turn, e.weight):
                    changes.append(f"added {e.src} -> {e.dst}")
            for name, (x, y) in displays:
                self.db.execute("UPDATE trajectories SET display_x = ?, display_y = ? WHERE id = ?", [x, y, ids[name]])
        self._remove_files(files)
        return changes

    def _edge_id(self, src: int, dst: int) -> int:
        return int(self.db.execute("SELECT id FROM edges WHERE src_id = ? AND dst_id = ?", [src, dst]).fetchone()[0])

    def _edge_names(self, edge_id: int | None) -> list[str] | None:
        if edge_id is None:
            return None
        row = self.db.execute("SELECT src_id, dst_id FROM edges WHERE id = ?", [edge_id]).fetchone()
        return [self.trajectory(row[0]).name, self.trajectory(row[1]).name]
