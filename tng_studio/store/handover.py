"""Recordings handed from one store to another: the passes (with their frames and JPEG images) and
odometry track points a job recorded into a private copy of the project, packed as plain data and
written into the project by the one process that writes it.

A job on another machine may not write ``project.db`` (it is SQLite, with one writer: see
:meth:`~tng_studio.store.database.Database.snapshot`), so it records into a copy of its own
(:meth:`Handover.pack_recording` reads what it recorded there) and the writer adds it to the project
(:meth:`Handover.import_recording`) under new ids, as if it had been recorded there: a pass gets the
next number of its trajectory, its images the folder of its new id, byte for byte.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from tng_studio.errors import StoreError
from tng_studio.store.database import validate_project_name
from tng_studio.store.files import temp_name
from tng_studio.store.recordings import Recordings
from tng_studio.store.records import FRAME_COLUMNS, new_id

# A frame's columns besides its pass and image, which the importing store assigns.
_FRAME_DATA = tuple(c for c in FRAME_COLUMNS if c not in ("pass_id", "image"))
_PASS_DATA = (
    "status", "driver", "seed", "variation", "started", "ended", "frame_count", "distance",
    "odom_frame", "odom0_x", "odom0_y", "odom0_theta", "odom0_distance",
)  # fmt: skip
_TRACK_DATA = ("odom_frame", "x", "y", "theta", "distance", "gt_x", "gt_y", "gt_theta")


@dataclass(frozen=True)
class RecordedPass:
    """One pass as recorded elsewhere: its trajectory's name, its row (``_PASS_DATA``), its frames'
    rows (``_FRAME_DATA``, in order) and each frame's JPEG file, byte for byte."""

    source_id: int
    trajectory: str
    row: tuple[Any, ...]
    frames: tuple[tuple[Any, ...], ...]
    images: tuple[bytes, ...]


@dataclass(frozen=True)
class RecordedTrackPoint:
    row: tuple[Any, ...]  # _TRACK_DATA
    image: bytes | None


@dataclass(frozen=True)
class Recording:
    """What a job recorded into its copy of the project since it was made."""

    passes: tuple[RecordedPass, ...]
    track: tuple[RecordedTrackPoint, ...]

    @property
    def empty(self) -> bool:
        return not self.passes and not self.track


class Handover(Recordings):
    """Packing what was recorded in one store and adding it to another."""

    def high_water(self) -> tuple[int, int]:
        """The largest pass id and odometry track id so far: a recording is what comes after them."""
        passes = self.db.execute("SELECT COALESCE(MAX(id), 0) FROM passes").fetchone()[0]
        track = self.db.execute("SELECT COALESCE(MAX(id), 0) FROM odometry_track").fetchone()[0]
        return int(passes), int(track)

    def pack_recording(self, after: tuple[int, int]) -> Recording:
        """The passes and track points added since :meth:`high_water` said ``after``, with their images.
        A pass still recording is not packed (it has no end: the importing store could not tell it
        from one whose recorder was killed)."""
        names = {t.id: t.name for t in self.trajectories()}
        passes = []
        rows = self.db.execute(
            f"SELECT id, trajectory_id, {', '.join(_PASS_DATA)} FROM passes WHERE id > ? AND status != 'recording' ORDER BY id", [after[0]]
        ).fetchall()
        for pid, tid, *row in rows:
            frames = self.db.execute(f"SELECT {', '.join(_FRAME_DATA)}, image FROM frames WHERE pass_id = ? ORDER BY seq", [pid]).fetchall()
            passes.append(
                RecordedPass(
                    int(pid),
                    names[tid],
                    tuple(row),
                    tuple(tuple(f[:-1]) for f in frames),
                    tuple((self.root / f[-1]).read_bytes() for f in frames),
                )
            )
        track = []
        for *row, image in self.db.execute(
            f"SELECT {', '.join(_TRACK_DATA)}, image FROM odometry_track WHERE id > ? ORDER BY id", [after[1]]
        ).fetchall():
            track.append(RecordedTrackPoint(tuple(row), (self.root / image).read_bytes() if image else None))
        return Recording(tuple(passes), tuple(track))

    def import_recording(self, recording: Recording) -> dict[int, int]:
        """Add ``recording`` to this project in one transaction; returns each pass's new id by the id
        it had where it was recorded. Checked whole first: every trajectory must exist here and every
        frame have its image. Images are written (temporary name, then renamed into place) before
        the transaction commits; if it fails, the files written are removed."""
        names = {t.name: t.id for t in self.trajectories()}
        for p in recording.passes:
            if p.trajectory not in names:
                raise StoreError(f"a recorded pass of trajectory {p.trajectory!r}: no such trajectory in project {self.name!r}")
            if len(p.frames) != len(p.images):
                raise StoreError(f"a recorded pass of {p.trajectory!r}: {len(p.frames)} frames but {len(p.images)} images")
        written: list[str] = []
        ids: dict[int, int] = {}
        try:
            with self._writing(f"{len(recording.passes)} recorded passes"):
                for p in recording.passes:
                    tid = names[p.trajectory]
                    number = 1 + int(
                        self.db.execute("SELECT COALESCE(MAX(number), 0) FROM passes WHERE trajectory_id = ?", [tid]).fetchone()[0]
                    )
                    row = dict(zip(_PASS_DATA, p.row, strict=True))
                    new = new_id(
                        self.db.table("passes").insert({"trajectory_id": tid, "number": number, "pid": os.getpid(), **row}).last_pk
                    )
                    for frame, data in zip(p.frames, p.images, strict=True):
                        values = dict(zip(_FRAME_DATA, frame, strict=True))
                        rel = f"images/{new:06d}/{int(values['seq']):06d}.jpg"
                        self._write_file(rel, data)
                        written.append(rel)
                        self.db.table("frames").insert({"pass_id": new, "image": rel, **values})
                    ids[p.source_id] = new
                for point in recording.track:
                    values = dict(zip(_TRACK_DATA, point.row, strict=True))
                    cur = self.db.execute(
                        f"INSERT INTO odometry_track ({', '.join(_TRACK_DATA)}) VALUES ({', '.join('?' * len(_TRACK_DATA))})", point.row
                    )
                    if point.image is not None:
                        rel = f"images/track/{validate_project_name(str(values['odom_frame']))}/{int(cur.lastrowid or 0):07d}.jpg"
                        self._write_file(rel, point.image)
                        written.append(rel)
                        self.db.execute("UPDATE odometry_track SET image = ? WHERE id = ?", [rel, cur.lastrowid])
        except BaseException:
            self._remove_files(written)
            raise
        return ids

    def _write_file(self, rel: str, data: bytes) -> None:
        path = self.root / rel
        tmp = path.with_name(temp_name(path.name))
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_bytes(data)
            os.replace(tmp, path)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise StoreError(f"{path}: could not write the image ({exc.strerror or exc}); free disk space or fix permissions") from exc


def import_recording(store: Handover, recording: Recording) -> dict[int, int]:
    """:meth:`Handover.import_recording` as a function of the store, for a writer that runs functions."""
    return store.import_recording(recording)
