"""The project's files beside its database: image checks, temporary names that carry their
writer's pid, and the stale temporary files a killed writer leaves behind."""

from __future__ import annotations

import os
import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from tng_studio.errors import StoreError

IMREAD_RGB: int | None = getattr(cv2, "IMREAD_COLOR_RGB", None)  # OpenCV 4.10+ decodes to RGB itself


def check_rgb(image: Any, what: str) -> None:
    """Refuse anything but an RGB uint8 array (H, W, 3): the only image the store writes as JPEG."""
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8 or 0 in image.shape:
        got = f"{image.dtype} {image.shape}" if isinstance(image, np.ndarray) else type(image).__name__
        raise StoreError(f"{what}: expected an RGB uint8 array (H, W, 3), got {got}")


def temp_name(name: str) -> str:
    """The temporary name a file is written under before it is renamed into place. It carries the
    writer's pid, so a temporary file of a killed writer can be told from one being written."""
    return f".{name}.{os.getpid()}.tmp"


def pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` runs on this machine (a process of another user counts)."""
    if pid <= 0:  # 0 and negative numbers address process groups, not a process
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except (OverflowError, ValueError):
        return False
    return True


# A temporary file is written and renamed within seconds; one without its writer's pid in its
# name (written before names carried it) counts as stale once it is this old.
STALE_TEMP_AGE_S = 3600.0
_PID_IN_TEMP = (re.compile(r"\..*\.(\d+)\.tmp"), re.compile(r"\..*-(\d+)\.pt\.tmp"))  # .NAME.PID.tmp, or a model name's pid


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


def nonempty(path: Path) -> bool:
    """Whether ``path`` is a file with at least one byte (False if it cannot be read)."""
    try:
        return path.stat().st_size > 0
    except OSError:
        return False
