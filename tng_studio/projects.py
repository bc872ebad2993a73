"""Where projects live and how the CLI and the studio name them."""

from __future__ import annotations

import os
from pathlib import Path

from tng_studio.store import ProjectStore, validate_project_name


def projects_dir() -> Path:
    """``$TNG_PROJECTS`` if set, else ``projects/`` in the current directory."""
    return Path(os.environ.get("TNG_PROJECTS", "projects"))


def project_path(name: str) -> Path:
    """The folder of project ``name`` under :func:`projects_dir` (names are validated: no
    separators, no '..', no hidden names)."""
    return projects_dir() / validate_project_name(name)


def open_project(name: str) -> ProjectStore:
    return ProjectStore.open(project_path(name))


def open_or_create(name: str, world: str) -> ProjectStore:
    return ProjectStore.create(project_path(name), world, exist_ok=True)
