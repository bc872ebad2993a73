"""Trajectories, their passes and frames, the odometry track between passes, and the JPEG
images they refer to."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from tng_studio import checks
from tng_studio.errors import StoreError
from tng_studio.store.database import Database, validate_project_name
from tng_studio.store.files import IMREAD_RGB, check_rgb, pid_alive, temp_name
from tng_studio.store.records import (
    FRAME_COLUMNS,
    JPEG_QUALITY,
    MIN_PASS_FRAMES,
    PALETTE,
    Driver,
    Frame,
    Pass,
    TrackPoint,
    Trajectory,
    as_dict,
    new_id,
    to_frame,
    to_pass,
    to_trajectory,
)

_INSERT_FRAME = f"INSERT INTO frames ({', '.join(FRAME_COLUMNS)}) VALUES ({', '.join(':' + c for c in FRAME_COLUMNS)})"


class Recordings(Database):
    """Trajectories, passes, frames and their images."""

    # ---- trajectories ----------------------------------------------------------------------

    def trajectories(self) -> list[Trajectory]:
        rows = self.db.execute("SELECT * FROM trajectories ORDER BY id").fetchall()
        return [to_trajectory(as_dict(self.db, "trajectories", r)) for r in rows]

    def trajectory(self, key: int | str) -> Trajectory:
        column = "id" if isinstance(key, int) else "name"
        row = self.db.execute(f"SELECT * FROM trajectories WHERE {column} = ?", [key]).fetchone()
        if row is None:
            names = ", ".join(t.name for t in self.trajectories()) or "none yet"
            raise StoreError(f"trajectory {key!r}: not in project {self.name!r} (its trajectories: {names})")
        return to_trajectory(as_dict(self.db, "trajectories", row))

    def add_trajectory(
        self, name: str, world: str | None = None, color: str | None = None, route: str | None = None, notes: str = ""
    ) -> Trajectory:
        checks.trajectory_name(name)
        if any(t.name == name for t in self.trajectories()):
            raise StoreError(f"trajectory name {name!r}: already used in project {self.name!r}; pick another name")
        if color is not None:
            checks.color(color)
        checks.text(notes, "notes", 10_000)
        n = len(self.trajectories())
        with self._writing(f"trajectory {name!r}"):
            tid = (
                self.db.table("trajectories")
                .insert(
                    {
                        "name": name,
                        "color": color or PALETTE[n % len(PALETTE)],
                        "world": world or self.world,
                        "route": route,
                        "notes": notes,
                        "created": time.time(),
                    }
                )
                .last_pk
            )
        return self.trajectory(new_id(tid))

    def rename_trajectory(self, key: int | str, new_name: str) -> Trajectory:
        t = self.trajectory(key)
        checks.trajectory_name(new_name)
        if new_name != t.name and any(o.name == new_name for o in self.trajectories()):
            raise StoreError(f"trajectory name {new_name!r}: already used in project {self.name!r}")
        with self._writing("the new name"):
            self.db.execute("UPDATE trajectories SET name = ? WHERE id = ?", [new_name, t.id])
        return self.trajectory(t.id)

    def set_display(self, key: int | str, x: float, y: float) -> None:
        t = self.trajectory(key)
        x, y = checks.fraction(x, "marker x"), checks.fraction(y, "marker y")
        with self._writing("the marker position"):
            self.db.execute("UPDATE trajectories SET display_x = ?, display_y = ? WHERE id = ?", [x, y, t.id])

    def delete_trajectory(self, key: int | str) -> None:
        """Delete a trajectory with its passes, frames, snapshots and edges (files included)."""
        t = self.trajectory(key)
        files: list[str] = []
        with self._writing(f"the deletion of {t.name!r}"):
            snaps = [
                r[0]
                for r in self.db.execute(
                    "SELECT s.id FROM snapshots s LEFT JOIN edges e ON s.edge_id = e.id "
                    "WHERE s.trajectory_id = ? OR e.src_id = ? OR e.dst_id = ?",
                    [t.id, t.id, t.id],
                ).fetchall()
            ]
            for sid in snaps:
                files += self._own_images(sid)
                self.db.execute("DELETE FROM snapshot_images WHERE snapshot_id = ?", [sid])
                self.db.execute("DELETE FROM snapshots WHERE id = ?", [sid])
            self.db.execute("DELETE FROM edges WHERE src_id = ? OR dst_id = ?", [t.id, t.id])
            for p in self.passes(t.id, include_discarded=True):  # a discarded pass's row still names the trajectory
                files += [r[0] for r in self.db.execute("SELECT image FROM frames WHERE pass_id = ?", [p.id])]
                self.db.execute(
                    "UPDATE snapshot_images SET frame_id = NULL WHERE frame_id IN (SELECT id FROM frames WHERE pass_id = ?)",
                    [p.id],
                )
                self.db.execute("DELETE FROM frames WHERE pass_id = ?", [p.id])
                self.db.execute("DELETE FROM passes WHERE id = ?", [p.id])
            self.db.execute("UPDATE models SET trajectory_id = NULL WHERE trajectory_id = ?", [t.id])
            self.db.execute("DELETE FROM trajectories WHERE id = ?", [t.id])
        self._remove_files(files)

    # ---- passes and frames -----------------------------------------------------------------

    def passes(self, trajectory: int | str | None = None, include_discarded: bool = False) -> list[Pass]:
        sql, where = "SELECT * FROM passes", []
        args: list[Any] = []
        if trajectory is not None:
            where.append("trajectory_id = ?")
            args.append(self.trajectory(trajectory).id)
        if not include_discarded:
            where.append("status != 'discarded'")
        if where:
            sql += " WHERE " + " AND ".join(where)
        rows = self.db.execute(sql + " ORDER BY id", args).fetchall()
        return [to_pass(as_dict(self.db, "passes", r)) for r in rows]

    def get_pass(self, pass_id: int) -> Pass:
        row = self.db.execute("SELECT * FROM passes WHERE id = ?", [pass_id]).fetchone()
        if row is None:
            raise StoreError(f"pass {pass_id}: not in project {self.name!r}")
        return to_pass(as_dict(self.db, "passes", row))

    def start_pass(
        self,
        trajectory: int | str,
        driver: Driver,
        seed: int | None = None,
        variation: str = "none",
        odometry: tuple[str, float, float, float, float] | None = None,
    ) -> Pass:
        """A new pass, recording. ``odometry`` is (frame name, x, y, theta, distance): where the pass
        starts in the robot's continuing odometry."""
        t = self.trajectory(trajectory)
        where = dict(zip(("odom_frame", "odom0_x", "odom0_y", "odom0_theta", "odom0_distance"), odometry, strict=True)) if odometry else {}
        number = 1 + int(self.db.execute("SELECT COALESCE(MAX(number), 0) FROM passes WHERE trajectory_id = ?", [t.id]).fetchone()[0])
        with self._writing(f"a new pass of {t.name!r}"):
            pid = (
                self.db.table("passes")
                .insert(
                    {
                        "trajectory_id": t.id,
                        "number": number,
                        "status": "recording",
                        "driver": driver,
                        "seed": seed,
                        "variation": variation,
                        "started": time.time(),
                        "frame_count": 0,
                        "distance": 0.0,
                        "pid": os.getpid(),
                        **where,
                    }
                )
                .last_pk
            )
        (self.root / "images" / f"{new_id(pid):06d}").mkdir(parents=True, exist_ok=True)
        return self.get_pass(new_id(pid))

    def add_frame(
        self,
        pass_id: int,
        image: np.ndarray,
        t: float,
        v: float,
        w: float,
        odom: tuple[float, float, float, float],
        driver: Driver,
        gt: tuple[float, float, float] | None = None,
    ) -> Frame:
        """Write one camera frame (JPEG) and its row. ``odom`` is (x, y, theta, distance) since the
        pass started; ``gt`` the simulator's true pose, kept for metrics only."""
        seq = int(self.db.execute("SELECT COALESCE(MAX(seq), -1) + 1 FROM frames WHERE pass_id = ?", [pass_id]).fetchone()[0])
        rel = f"images/{pass_id:06d}/{seq:06d}.jpg"
        self._write_jpeg(rel, image)
        row = {
            "pass_id": pass_id,
            "seq": seq,
            "t": t,
            "image": rel,
            "v": v,
            "w": w,
            "odom_x": odom[0],
            "odom_y": odom[1],
            "odom_theta": odom[2],
            "odom_distance": odom[3],
            "driver": driver,
            "gt_x": gt[0] if gt else None,
            "gt_y": gt[1] if gt else None,
            "gt_theta": gt[2] if gt else None,
        }
        with self._writing(f"frame {seq} of pass {pass_id}", bump=False):
            cur = self.db.execute(
                _INSERT_FRAME,
                row,
            )
            self.db.execute("UPDATE passes SET frame_count = frame_count + 1, distance = ? WHERE id = ?", [odom[3], pass_id])
        return to_frame({"id": int(cur.lastrowid or 0), **row})

    def add_track_point(
        self,
        odom_frame: str,
        odom: tuple[float, float, float, float],
        image: np.ndarray | None = None,
        gt: tuple[float, float, float] | None = None,
    ) -> None:
        """Keep where the robot's odometry (x, y, theta, distance) was while no pass was recording
        (the drive from one pass to the next, which relates their starts), with the camera's view
        when ``image`` is given; ``gt`` the simulator's true pose, for metrics only."""
        with self._writing("a point of the odometry track", bump=False):
            cur = self.db.execute(
                "INSERT INTO odometry_track (odom_frame, x, y, theta, distance, gt_x, gt_y, gt_theta) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                [odom_frame, *odom, *(gt or (None, None, None))],
            )
            if image is not None:
                rel = f"images/track/{validate_project_name(odom_frame)}/{int(cur.lastrowid or 0):07d}.jpg"
                self._write_jpeg(rel, image)
                self.db.execute("UPDATE odometry_track SET image = ? WHERE id = ?", [rel, cur.lastrowid])

    def track(self, odom_frame: str, lo: float = -math.inf, hi: float = math.inf) -> list[TrackPoint]:
        """The odometry track of ``odom_frame`` with distance in [lo, hi], in order."""
        rows = self.db.execute(
            "SELECT id, x, y, theta, distance, image, gt_x, gt_y, gt_theta FROM odometry_track "
            "WHERE odom_frame = ? AND distance BETWEEN ? AND ? ORDER BY distance, id",
            [odom_frame, lo if math.isfinite(lo) else -1e300, hi if math.isfinite(hi) else 1e300],
        ).fetchall()
        return [TrackPoint(r[0], r[1], r[2], r[3], r[4], r[5], None if r[6] is None else (r[6], r[7], r[8])) for r in rows]

    def finish_pass(self, pass_id: int) -> Pass:
        """Mark a recording pass complete. A pass that did not move is refused (it stays
        recording): a controller learns nothing from it and its length of 0 m would set edge weights."""
        p = self.get_pass(pass_id)
        if p.status == "recording" and (p.frame_count < MIN_PASS_FRAMES or not p.distance > 0):
            raise StoreError(
                f"pass {p.number} of {self.trajectory(p.trajectory_id).name}: {p.frame_count} frame(s) over {p.distance:.1f} m; "
                f"a complete pass has at least {MIN_PASS_FRAMES} frames and moves — drive the route before stopping, or discard the pass"
            )
        with self._writing(f"the end of pass {pass_id}"):
            self.db.execute(
                "UPDATE passes SET status = 'complete', ended = ? WHERE id = ? AND status = 'recording'",
                [time.time(), pass_id],
            )
        return self.get_pass(pass_id)

    def interrupted_passes(self) -> list[Pass]:
        """Passes cut off by a killed recorder: marked interrupted, or still 'recording' although
        the process recording them is gone (or unknown: recorded before schema version 5)."""
        rows = self.db.execute("SELECT * FROM passes WHERE status IN ('recording', 'interrupted') ORDER BY id").fetchall()
        out = []
        for r in rows:
            d = as_dict(self.db, "passes", r)
            if d["status"] == "interrupted" or d.get("pid") is None or not pid_alive(int(d["pid"])):
                out.append(to_pass(d))
        return out

    def mark_interrupted(self, pass_ids: Sequence[int]) -> None:
        """Mark passes left 'recording' by a dead recorder as interrupted (they can still be resumed)."""
        with self._writing("the interrupted passes"):
            for pid in pass_ids:
                self.db.execute("UPDATE passes SET status = 'interrupted' WHERE id = ? AND status = 'recording'", [pid])

    def claim_pass(self, pass_id: int) -> Pass:
        """Resume an interrupted pass in this process: it is recording again, by this process."""
        with self._writing(f"the resumption of pass {pass_id}"):
            self.db.execute(
                "UPDATE passes SET status = 'recording', pid = ? WHERE id = ? AND status IN ('recording', 'interrupted')",
                [os.getpid(), pass_id],
            )
        return self.get_pass(pass_id)

    def discard_pass(self, pass_id: int) -> Pass:
        """Mark a pass discarded and delete its frames' images and the snapshots taken on it."""
        self.get_pass(pass_id)
        files = [r[0] for r in self.db.execute("SELECT image FROM frames WHERE pass_id = ?", [pass_id])]
        with self._writing(f"the discarding of pass {pass_id}"):
            for (sid,) in self.db.execute("SELECT id FROM snapshots WHERE pass_id = ?", [pass_id]).fetchall():
                files += self._own_images(sid)
                self.db.execute("DELETE FROM snapshot_images WHERE snapshot_id = ?", [sid])
                self.db.execute("DELETE FROM snapshots WHERE id = ?", [sid])
            self.db.execute(
                "UPDATE snapshot_images SET frame_id = NULL WHERE frame_id IN (SELECT id FROM frames WHERE pass_id = ?)",
                [pass_id],
            )
            self.db.execute("DELETE FROM frames WHERE pass_id = ?", [pass_id])
            self.db.execute(
                "UPDATE passes SET status = 'discarded', ended = ?, frame_count = 0 WHERE id = ?",
                [time.time(), pass_id],
            )
        self._remove_files(files)
        return self.get_pass(pass_id)

    def frames(self, pass_id: int) -> list[Frame]:
        rows = self.db.execute("SELECT * FROM frames WHERE pass_id = ? ORDER BY seq", [pass_id]).fetchall()
        return [to_frame(as_dict(self.db, "frames", r)) for r in rows]

    def has_simulator_frames(self) -> bool:
        """Whether a complete pass holds frames with the simulator's ground truth (recorded in it)."""
        row = self.db.execute(
            "SELECT 1 FROM frames JOIN passes ON passes.id = frames.pass_id "
            "WHERE passes.status = 'complete' AND frames.gt_x IS NOT NULL LIMIT 1"
        ).fetchone()
        return row is not None

    def trajectory_frames(self, trajectory: int | str) -> list[Frame]:
        """All frames of a trajectory's complete passes, in recording order."""
        t = self.trajectory(trajectory)
        rows = self.db.execute(
            "SELECT f.* FROM frames f JOIN passes p ON f.pass_id = p.id "
            "WHERE p.trajectory_id = ? AND p.status = 'complete' ORDER BY p.number, f.seq",
            [t.id],
        ).fetchall()
        return [to_frame(as_dict(self.db, "frames", r)) for r in rows]

    def frame(self, frame_id: int) -> Frame:
        row = self.db.execute("SELECT * FROM frames WHERE id = ?", [frame_id]).fetchone()
        if row is None:
            raise StoreError(f"frame {frame_id}: not in project {self.name!r}")
        return to_frame(as_dict(self.db, "frames", row))

    def counts(self) -> dict[str, dict[str, int]]:
        """Per trajectory: complete passes, frames and snapshots (one query each, indexed)."""
        names = {t.id: t.name for t in self.trajectories()}
        out: dict[str, dict[str, int]] = {name: {"passes": 0, "frames": 0, "snapshots": 0} for name in names.values()}
        for tid, n, frames in self.db.execute(
            "SELECT trajectory_id, COUNT(*), SUM(frame_count) FROM passes WHERE status = 'complete' GROUP BY trajectory_id"
        ):
            out[names[tid]]["passes"], out[names[tid]]["frames"] = int(n), int(frames or 0)
        for tid, n in self.db.execute("SELECT trajectory_id, COUNT(*) FROM snapshots GROUP BY trajectory_id"):
            out[names[tid]]["snapshots"] = int(n)
        return out

    # ---- images ----------------------------------------------------------------------------

    def _write_jpeg(self, rel: str, image: np.ndarray) -> None:
        check_rgb(image, f"image for {rel}")
        ok, data = cv2.imencode(".jpg", image[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise StoreError(f"image for {rel}: JPEG encoding failed")
        path = self.root / rel
        tmp = path.with_name(temp_name(path.name))
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(tmp, "wb") as f:
                f.write(data.tobytes())
            os.replace(tmp, path)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise StoreError(
                f"{path}: could not write the image ({exc.strerror or exc}); free disk space or fix permissions "
                "and record again — what was saved before is kept"
            ) from exc

    def load_image(self, rel: str) -> np.ndarray:
        """Decode a stored JPEG as RGB uint8."""
        path = self.root / rel
        data = cv2.imread(str(path), IMREAD_RGB if IMREAD_RGB is not None else cv2.IMREAD_COLOR)
        if data is None:
            raise StoreError(f"{path}: image missing or unreadable; restore it from a backup or discard its pass")
        # Decoded straight to RGB where OpenCV can (4.10+): a BGR flip copy would nearly double a frame's load.
        return data if IMREAD_RGB is not None else cv2.cvtColor(data, cv2.COLOR_BGR2RGB)

    def image_paths(self) -> set[str]:
        """Every image file the database refers to (frames, snapshots, odometry track), relative to the project."""
        sql = (
            "SELECT image FROM frames UNION SELECT image FROM snapshot_images "
            "UNION SELECT image FROM odometry_track WHERE image IS NOT NULL"
        )
        return {r[0] for r in self.db.execute(sql)}

    def _own_images(self, snapshot_id: int) -> list[str]:
        """The image files a snapshot owns: those captured for it. A picked recorded frame is
        referenced, not copied, and stays with its pass."""
        rows = self.db.execute("SELECT image FROM snapshot_images WHERE snapshot_id = ? AND frame_id IS NULL", [snapshot_id])
        return [r[0] for r in rows]

    def _remove_files(self, rels: Sequence[str]) -> None:
        for rel in rels:
            (self.root / rel).unlink(missing_ok=True)
