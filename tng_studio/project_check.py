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

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from tng_studio.pass_length import PASS_LENGTH_TOLERANCE, LengthProblem, length_problems, pass_length_problem, route_length
from tng_studio.store import Pass, ProjectStore, stale_temp_files

__all__ = [  # the pass-length rules live below the recorder (tng_studio.pass_length); the check reports them
    "PASS_LENGTH_TOLERANCE",
    "CheckReport",
    "LengthProblem",
    "ModelProblem",
    "check_project",
    "length_problems",
    "pass_length_problem",
    "repair",
    "route_length",
]

IMAGE_FOLDERS = ("images", "snapshots")


@dataclass(frozen=True)
class ModelProblem:
    id: int
    kind: str
    path: str
    problem: str  # "missing" or "corrupt"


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


def _image_files(root: Path) -> Iterator[str]:
    for folder in IMAGE_FOLDERS:
        for p in (root / folder).rglob("*.jpg"):
            if p.is_file() and not p.name.startswith("."):
                yield p.relative_to(root).as_posix()
