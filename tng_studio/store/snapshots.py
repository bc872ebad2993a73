"""Snapshots: the pictures of a meeting of two trajectories (an intersection) or of a goal, and
the marks a person places and takes back while teaching."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from tng_studio import checks
from tng_studio.errors import StoreError
from tng_studio.store.files import check_rgb
from tng_studio.store.graph import GraphEdges
from tng_studio.store.records import Frame, MarkChange, Snapshot, SnapshotImage, SnapshotKind, Trajectory, as_dict, new_id


class Snapshots(GraphEdges):
    """Snapshots and the marks that make edges."""

    # ---- snapshots -------------------------------------------------------------------------

    def add_snapshot(
        self,
        kind: SnapshotKind,
        trajectory: int | str,
        frames: Sequence[Frame] = (),
        images: Sequence[tuple[np.ndarray, tuple[float, float, float] | None]] = (),
        edge_to: int | str | None = None,
        marked_by: str = "operator",
        label: str = "",
        at_m: float | None = None,
    ) -> Snapshot:
        """A snapshot of a few images: picked from recorded ``frames`` and/or captured live as
        ``images`` (RGB array, optional true pose). An intersection snapshot belongs to the edge
        ``trajectory -> edge_to`` (created if missing); a goal snapshot to ``trajectory``."""
        t, target, at_m = self._check_snapshot(kind, trajectory, frames, images, edge_to, marked_by, label, at_m)
        written: list[str] = []
        # One transaction: the edge, the snapshot, its image rows; the JPEGs are written inside it
        # and deleted again if it rolls back, so a failed snapshot leaves nothing behind.
        try:
            with self._writing("the snapshot"):
                edge_id = None
                if target is not None:
                    self._upsert_edge(t.id, target.id, at_m, None, None, None)
                    edge_id = self._edge_id(t.id, target.id)
                sid = self._insert_snapshot(kind, t.id, edge_id, frames, images, marked_by, label, at_m, written)
        except BaseException:
            self._remove_files(written)
            raise
        return self.snapshot(sid)

    def add_mark(
        self,
        kind: SnapshotKind,
        trajectory: int | str,
        frames: Sequence[Frame],
        edge_to: int | str | None = None,
        turn: float | None = None,
        entry_m: float | None = None,
        marked_by: str = "operator",
        label: str = "",
    ) -> tuple[Snapshot, MarkChange]:
        """A mark made while recording, in one transaction: a snapshot of recorded ``frames`` and,
        for an intersection, what it says about the edge ``trajectory -> edge_to`` (created if
        missing): where it was marked on the source (``at_m``), the ``turn`` onto the target, and
        where it enters the target — ``entry_m``, or when that is not given, where the reverse edge
        was marked on the target (a crossing is one place), the reverse edge then entering the
        source here. Only what an edge does not know yet is filled in. Returns the snapshot and
        what the mark changed, for :meth:`undo_mark`."""
        t, target, at_m = self._check_snapshot(kind, trajectory, frames, (), edge_to, marked_by, label, None)
        where = f"edge {t.name} -> {target.name}" if target is not None else "goal"
        turn = checks.radians(turn, f"{where}: turn")
        entry_m = checks.metres(entry_m, f"{where}: entry_m")
        with self._writing("the mark"):
            edge_id, created, filled = None, False, []
            if target is not None:
                reverse = self.db.execute(
                    "SELECT id, at_m, entry_m FROM edges WHERE src_id = ? AND dst_id = ?", [target.id, t.id]
                ).fetchone()
                one_place = entry_m is None and reverse is not None
                if one_place:
                    entry_m = reverse[1]
                row = self.db.execute(
                    "SELECT id, at_m, entry_m, turn FROM edges WHERE src_id = ? AND dst_id = ?", [t.id, target.id]
                ).fetchone()
                created = row is None
                self._upsert_edge(t.id, target.id, at_m, entry_m, turn, None)
                edge_id = self._edge_id(t.id, target.id)
                known = dict(zip(("at_m", "entry_m", "turn"), row[1:] if row else (None, None, None), strict=True))
                filled = [
                    (edge_id, col, value)
                    for col, value in (("at_m", at_m), ("entry_m", entry_m), ("turn", turn))
                    if value is not None and known[col] is None
                ]
                if one_place and at_m is not None and reverse[2] is None:
                    self.db.execute("UPDATE edges SET entry_m = ? WHERE id = ?", [at_m, reverse[0]])
                    filled.append((int(reverse[0]), "entry_m", at_m))
            sid = self._insert_snapshot(kind, t.id, edge_id, frames, (), marked_by, label, at_m, [])
        return self.snapshot(sid), MarkChange(sid, edge_id, created, tuple(filled))

    def undo_mark(self, change: MarkChange) -> bool:
        """Take back everything a mark changed (:meth:`add_mark`), in one transaction: its snapshot;
        the edge it created, unless another snapshot was added to that edge since; and what it
        filled in on edges, where it still holds the mark's value. False if its snapshot is gone
        already (its pass was discarded, or the edge removed)."""
        files: list[str] = []
        with self._writing("the undone mark"):
            if self.db.execute("SELECT 1 FROM snapshots WHERE id = ?", [change.snapshot_id]).fetchone() is None:
                return False
            files += self._own_images(change.snapshot_id)
            self.db.execute("DELETE FROM snapshot_images WHERE snapshot_id = ?", [change.snapshot_id])
            self.db.execute("DELETE FROM snapshots WHERE id = ?", [change.snapshot_id])
            others = change.edge_id is not None and bool(
                self.db.execute("SELECT 1 FROM snapshots WHERE edge_id = ?", [change.edge_id]).fetchone()
            )
            for edge_id, column, value in change.filled:
                if edge_id == change.edge_id and change.edge_created and others:
                    continue  # the edge lives on with the later snapshot, which relies on what it knows
                assert column in ("at_m", "entry_m", "turn"), column
                self.db.execute(f"UPDATE edges SET {column} = NULL WHERE id = ? AND {column} = ?", [edge_id, value])
            if change.edge_created and change.edge_id is not None and not others:
                files += self._delete_edge(change.edge_id)
        self._remove_files(files)
        return True

    def _check_snapshot(
        self,
        kind: SnapshotKind,
        trajectory: int | str,
        frames: Sequence[Frame],
        images: Sequence[tuple[np.ndarray, tuple[float, float, float] | None]],
        edge_to: int | str | None,
        marked_by: str,
        label: str,
        at_m: float | None,
    ) -> tuple[Trajectory, Trajectory | None, float | None]:
        """Check a snapshot's input before anything is written: (source, target or None, at_m)."""
        t = self.trajectory(trajectory)
        if kind not in ("intersection", "goal"):
            raise StoreError(f"snapshot kind {kind!r}: expected 'intersection' or 'goal'")
        if not frames and not images:
            raise StoreError("snapshot: give at least one image (recorded frames or live captures)")
        if at_m is None and frames:
            at_m = float(np.median([f.odom_distance for f in frames]))
        at_m = checks.metres(at_m, "snapshot at_m")
        checks.text(label, "snapshot label")
        checks.text(marked_by, "snapshot marked_by")
        for k, (img, _) in enumerate(images):
            check_rgb(img, f"snapshot image {k}")
        ids = sorted({f.id for f in frames})
        if ids:
            found = self.db.execute(f"SELECT COUNT(*) FROM frames WHERE id IN ({', '.join('?' * len(ids))})", ids).fetchone()[0]
            if found != len(ids):
                raise StoreError(
                    f"snapshot: {len(ids) - found} of its {len(ids)} frames are no longer in the project (their pass was discarded)"
                )
        if kind == "intersection" and edge_to is None:
            raise StoreError("intersection snapshot: name the trajectory it leads to (edge_to)")
        target = self.trajectory(edge_to) if kind == "intersection" and edge_to is not None else None
        if target is not None and target.id == t.id:
            raise StoreError(f"edge {t.name} -> {target.name}: an edge joins two different trajectories")
        return t, target, at_m

    def _insert_snapshot(
        self,
        kind: SnapshotKind,
        trajectory_id: int,
        edge_id: int | None,
        frames: Sequence[Frame],
        images: Sequence[tuple[np.ndarray, tuple[float, float, float] | None]],
        marked_by: str,
        label: str,
        at_m: float | None,
        written: list[str],
    ) -> int:
        """Insert a checked snapshot and its image rows inside the caller's transaction (captured
        images are written as JPEGs and listed in ``written``); returns its id."""
        pass_id = frames[0].pass_id if frames else None
        cur = self.db.execute(
            "INSERT INTO snapshots (kind, edge_id, trajectory_id, pass_id, at_m, marked_by, label, created) "
            "VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            [kind, edge_id, trajectory_id, pass_id, at_m, marked_by, label, time.time()],
        )
        sid = new_id(cur.lastrowid)
        rows: list[tuple[Any, ...]] = [(sid, f.image, f.id, f.gt_x, f.gt_y, f.gt_theta) for f in frames]
        for k, (img, gt) in enumerate(images):
            rel = f"snapshots/{sid:06d}-{k}.jpg"
            self._write_jpeg(rel, img)
            written.append(rel)
            rows.append((sid, rel, None, *(gt if gt else (None, None, None))))
        self.db.conn.executemany(
            "INSERT INTO snapshot_images (snapshot_id, image, frame_id, gt_x, gt_y, gt_theta) VALUES (?, ?, ?, ?, ?, ?)", rows
        )
        return sid

    def snapshot(self, snapshot_id: int) -> Snapshot:
        row = self.db.execute("SELECT * FROM snapshots WHERE id = ?", [snapshot_id]).fetchone()
        if row is None:
            raise StoreError(f"snapshot {snapshot_id}: not in project {self.name!r}")
        d = as_dict(self.db, "snapshots", row)
        imgs = [
            SnapshotImage(id=r[0], image=r[1], frame_id=r[2], gt_x=r[3], gt_y=r[4], gt_theta=r[5])
            for r in self.db.execute(
                "SELECT id, image, frame_id, gt_x, gt_y, gt_theta FROM snapshot_images WHERE snapshot_id = ? ORDER BY id",
                [snapshot_id],
            )
        ]
        return Snapshot(
            id=d["id"],
            kind=d["kind"],
            edge_id=d["edge_id"],
            trajectory_id=d["trajectory_id"],
            pass_id=d["pass_id"],
            at_m=d["at_m"],
            marked_by=d["marked_by"] or "",
            label=d["label"] or "",
            created=d["created"] or 0.0,
            images=tuple(imgs),
        )

    def snapshots(
        self,
        kind: SnapshotKind | None = None,
        edge: tuple[int | str, int | str] | None = None,
        trajectory: int | str | None = None,
    ) -> list[Snapshot]:
        sql, where = "SELECT id FROM snapshots", []
        args: list[Any] = []
        if kind:
            where.append("kind = ?")
            args.append(kind)
        if edge:
            where.append("edge_id = ?")
            args.append(self.edge(*edge).id)
        if trajectory is not None:
            where.append("trajectory_id = ?")
            args.append(self.trajectory(trajectory).id)
        if where:
            sql += " WHERE " + " AND ".join(where)
        return [self.snapshot(r[0]) for r in self.db.execute(sql + " ORDER BY id", args).fetchall()]

    def delete_snapshot(self, snapshot_id: int) -> None:
        snap = self.snapshot(snapshot_id)
        own = [i.image for i in snap.images if i.frame_id is None]
        with self._writing("the snapshot removal"):
            self.db.execute("DELETE FROM snapshot_images WHERE snapshot_id = ?", [snapshot_id])
            self.db.execute("DELETE FROM snapshots WHERE id = ?", [snapshot_id])
        self._remove_files(own)
