"""``tng-studio project check``: what is wrong with a project, and the fixes that lose nothing.

A check reads the database (SQLite's integrity check), the image files it refers to, the passes
a killed recorder left open, temporary files a killed writer left behind, the model files, and
the complete passes whose odometry length is far from their route's.
A repair makes only the safe fixes: it marks interrupted passes as interrupted (their frames are
kept and they can be resumed) and deletes stale temporary files (never referenced by the
database). Missing or orphaned images and bad model files are reported, never deleted: the fix
for those (restore from a backup, discard a pass, retrain) is a person's decision.
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from tng_studio.store import Pass, ProjectStore, Trajectory, pid_alive

IMAGE_FOLDERS = ("images", "snapshots")
# A temporary file is written and renamed within seconds; one without its writer's pid in its
# name (written before names carried it) counts as stale once it is this old.
STALE_TEMP_AGE_S = 3600.0
_PID_IN_TEMP = (re.compile(r"\..*\.(\d+)\.tmp"), re.compile(r"\..*-(\d+)\.pt\.tmp"))  # .NAME.PID.tmp, or a model name's pid
# A pass is one lap of its trajectory: a lap driven with a person's (or a learner's) deviations
# stays within a few per cent of its route's length, so a pass more than this fraction longer or
# shorter slipped, stalled or did not go round. Its odometry sets the edge weights out of its
# trajectory (half the mean pass length) and its frames teach the controller: it is a problem.
PASS_LENGTH_TOLERANCE = 0.25
# The length a trajectory taught without a simulator route is measured against: the median of its
# complete passes, once it has this many (with fewer, one bad pass moves the median itself).
MEDIAN_OF_PASSES = 3


@dataclass(frozen=True)
class ModelProblem:
    id: int
    kind: str
    path: str
    problem: str  # "missing" or "corrupt"


@dataclass(frozen=True)
class LengthProblem:
    """A complete pass whose odometry length is far from its route's."""

    pass_: Pass
    trajectory: str
    expected_m: float
    against: str  # what ``expected_m`` is: "route T1 of world office", "the median of its passes"
    problem: str  # :func:`pass_length_problem`'s sentence


@dataclass(frozen=True)
class CheckReport:
    project: str
    database: str  # "ok", or SQLite's findings one a line
    missing_images: tuple[str, ...]
    orphaned_images: tuple[str, ...]
    interrupted: tuple[Pass, ...]  # left 'recording' by a recorder that is gone
    marked: tuple[Pass, ...]  # already marked interrupted: kept, to resume or discard (not a problem)
    stale_temps: tuple[str, ...]
    models: tuple[ModelProblem, ...]
    lengths: tuple[LengthProblem, ...] = ()

    @property
    def ok(self) -> bool:
        return self.database == "ok" and not (
            self.missing_images or self.orphaned_images or self.interrupted or self.stale_temps or self.models or self.lengths
        )

    def lines(self) -> list[str]:
        out = [] if self.database == "ok" else [f"database: {line}" for line in self.database.splitlines()]
        out += [f"model {m.id} ({m.kind}) {m.path}: {m.problem}; retrain it" for m in self.models]
        if self.missing_images:
            out.append(f"{len(self.missing_images)} image(s) the database refers to are missing, e.g. {self.missing_images[0]}")
        if self.orphaned_images:
            out.append(f"{len(self.orphaned_images)} image file(s) no row refers to, e.g. {self.orphaned_images[0]} (kept)")
        for p in self.interrupted:
            out.append(
                f"pass {p.id} (number {p.number} of trajectory id {p.trajectory_id}) was interrupted: "
                f"{p.frame_count} frames, {p.distance:.1f} m, status {p.status}"
            )
        out += [f"stale temporary file {t}" for t in self.stale_temps]
        for lp in self.lengths:
            p = lp.pass_
            out.append(
                f"pass {p.id} ({lp.trajectory} pass {p.number}, driven by {p.driver}): {lp.problem} ({lp.against}); "
                f"its frames and edge weights are wrong: discard it with `tng-studio project discard {self.project} {p.id}`"
            )
        return out

    def notes(self) -> list[str]:
        """What is worth knowing but needs no repair."""
        return [
            f"pass {p.id} (number {p.number} of trajectory id {p.trajectory_id}) is marked interrupted: "
            f"{p.frame_count} frames kept; resume or discard it in the studio"
            for p in self.marked
        ]


def check_project(store: ProjectStore) -> CheckReport:
    from tng_studio.learning.models import file_problem

    database = store.integrity_check()
    interrupted = store.interrupted_passes()
    referenced = store.image_paths()
    on_disk = set(_image_files(store.root))
    models = tuple(
        ModelProblem(m.id, m.kind, m.path, problem)
        for m in store.models(current_only=False)
        if (problem := file_problem(store, m)) is not None
    )
    return CheckReport(
        project=store.name,
        database=database,
        missing_images=tuple(sorted(r for r in referenced if r not in on_disk and not (store.root / r).is_file())),
        orphaned_images=tuple(sorted(on_disk - referenced)),
        interrupted=tuple(p for p in interrupted if p.status == "recording"),
        marked=tuple(p for p in interrupted if p.status == "interrupted"),
        stale_temps=tuple(str(p.relative_to(store.root)) for p in stale_temp_files(store.root)),
        models=models,
        lengths=tuple(length_problems(store)),
    )


def route_length(store: ProjectStore, t: Trajectory) -> tuple[float, str] | None:
    """The length a pass of ``t`` should have, in odometry metres, and what it is: its simulator
    route's, else the median of its complete passes (:data:`MEDIAN_OF_PASSES`); None if neither."""
    from sim.errors import SimError
    from sim.geometry import Polyline
    from sim.world import load_world

    if t.route:
        try:
            route = load_world(t.world).route(t.route)
        except (SimError, OSError, KeyError):
            route = None  # a world this installation does not have (a real robot's project)
        if route is not None:
            return Polyline.of(route.waypoints, route.closed).length, f"route {route.name} of world {t.world}"
    lengths = sorted(p.distance for p in store.passes(t.id) if p.status == "complete")
    if len(lengths) < MEDIAN_OF_PASSES:
        return None
    return lengths[len(lengths) // 2], f"the median of its {len(lengths)} complete passes"


def pass_length_problem(distance: float, expected: tuple[float, str] | None) -> str | None:
    """How far a pass's odometry length (``distance``, metres) is from ``expected`` (see
    :func:`route_length`), when it is more than :data:`PASS_LENGTH_TOLERANCE` of it; None otherwise."""
    if expected is None or expected[0] <= 0:
        return None
    length = expected[0]
    off = distance - length
    if abs(off) <= PASS_LENGTH_TOLERANCE * length:
        return None
    how = f"{abs(off):.1f} m more ({distance / length:.1f} times" if off > 0 else f"{abs(off):.1f} m less ({distance / length:.0%} of"
    return f"{distance:.1f} m of wheel odometry for a lap of {length:.1f} m, {how} its length)"


def length_problems(store: ProjectStore) -> Iterator[LengthProblem]:
    """The complete passes whose odometry length is far from their route's (:func:`pass_length_problem`)."""
    for t in store.trajectories():
        expected = route_length(store, t)
        for p in store.passes(t.id):
            if p.status == "complete" and (problem := pass_length_problem(p.distance, expected)) is not None:
                assert expected is not None
                yield LengthProblem(p, t.name, expected[0], expected[1], problem)


def repair(store: ProjectStore, report: CheckReport) -> list[str]:
    """The safe fixes of ``report``; returns what was done, one line each."""
    done = []
    open_passes = [p.id for p in report.interrupted]
    if open_passes:
        store.mark_interrupted(open_passes)
        done.append(f"marked {len(open_passes)} pass(es) interrupted (frames kept; resume or discard them in the studio)")
    for rel in report.stale_temps:
        (store.root / rel).unlink(missing_ok=True)
        done.append(f"removed {rel}")
    return done


def stale_temp_files(root: Path, folders: tuple[str, ...] | None = None) -> list[Path]:
    """Temporary files (``.NAME.tmp`` and ``.NAME.PID.tmp``) under ``root`` (or only its ``folders``)
    whose writer is gone: its pid names no running process, or, with no pid, it is older than
    :data:`STALE_TEMP_AGE_S`."""
    now = time.time()
    out = []
    for path in _temp_files(root, folders):
        pid = next((int(m.group(1)) for rx in _PID_IN_TEMP if (m := rx.fullmatch(path.name))), None)
        try:
            old = now - path.stat().st_mtime > STALE_TEMP_AGE_S
        except OSError:
            continue
        if (pid is not None and not pid_alive(pid)) or (pid is None and old):
            out.append(path)
    return sorted(out)


def remove_stale_temps(root: Path, folders: tuple[str, ...] = ("models",)) -> list[Path]:
    """Delete the stale temporary files in ``folders`` of ``root`` (see :func:`stale_temp_files`)."""
    stale = stale_temp_files(root, folders)
    for path in stale:
        path.unlink(missing_ok=True)
    return stale


def _temp_files(root: Path, folders: tuple[str, ...] | None) -> Iterator[Path]:
    for top in [root / f for f in folders] if folders else [root]:
        if top.is_dir():
            yield from (p for p in top.rglob(".*.tmp") if p.is_file())


def _image_files(root: Path) -> Iterator[str]:
    for folder in IMAGE_FOLDERS:
        for p in (root / folder).rglob("*.jpg"):
            if p.is_file() and not p.name.startswith("."):
                yield p.relative_to(root).as_posix()
