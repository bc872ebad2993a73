""":class:`ProjectStore`: one open project, built from the repositories of this package, and
what it says about itself as a whole (its validation report and manifest)."""

from __future__ import annotations

from typing import Any

from tng_studio.store.handover import Handover
from tng_studio.store.jobs import JobQueue
from tng_studio.store.models import ModelRegistry
from tng_studio.store.records import DB_NAME, RECOMMENDED_PASSES, ValidationReport
from tng_studio.store.schema import SCHEMA_VERSION
from tng_studio.store.snapshots import Snapshots


class ProjectStore(Snapshots, JobQueue, ModelRegistry, Handover):
    """One open project. Use :meth:`create` or :meth:`open`; close it (or use ``with``)."""

    # ---- validation ------------------------------------------------------------------------

    def validate(self) -> ValidationReport:
        import networkx as nx

        g = self.graph()
        names = [t.name for t in self.trajectories()]
        reach = {n: nx.descendants(g, n) for n in names}
        unreachable = tuple((a, b) for a in names for b in names if a != b and b not in reach[a])
        no_snap = tuple((a, b) for a, b, d in g.edges(data=True) if d["snapshots"] == 0)
        counts = self.counts()
        few = tuple((n, counts[n]["passes"]) for n in names if counts[n]["passes"] < RECOMMENDED_PASSES)
        trained = {
            r[0]
            for r in self.db.execute(
                "SELECT DISTINCT trajectory_id FROM models WHERE kind IN ('regression', 'detection') AND status = 'current'"
            )
        }
        untrained = tuple(t.name for t in self.trajectories() if t.id not in trained)
        goals = {r[0] for r in self.db.execute("SELECT DISTINCT trajectory_id FROM snapshots WHERE kind = 'goal'")}
        no_goal = tuple(t.name for t in self.trajectories() if t.id not in goals)
        return ValidationReport(unreachable, no_snap, few, untrained, no_goal)

    # ---- export ----------------------------------------------------------------------------

    def manifest(self) -> dict[str, Any]:
        """A description of the project's data for other tools (see docs/project-format.md)."""
        return {
            "format": "tng-project",
            "version": SCHEMA_VERSION,
            "name": self.name,
            "world": self.world,
            "database": DB_NAME,
            "trajectories": [
                {
                    "name": t.name,
                    "color": t.color,
                    "world": t.world,
                    "route": t.route,
                    "passes": [
                        {
                            "number": p.number,
                            "driver": p.driver,
                            "frames": p.frame_count,
                            "distance_m": round(p.distance, 2),
                            "images": f"images/{p.id:06d}/",
                        }
                        for p in self.passes(t.id)
                    ],
                }
                for t in self.trajectories()
            ],
            "snapshots": [
                {
                    "kind": s.kind,
                    "trajectory": self.trajectory(s.trajectory_id).name,
                    "edge": self._edge_names(s.edge_id),
                    "marked_by": s.marked_by,
                    "images": [i.image for i in s.images],
                }
                for s in self.snapshots()
            ],
            "graph": self.export_graph(),
        }
