"""The studio's one change notification: every panel re-reads the project when it changes.

The store counts its changes in a revision (:meth:`~tng_studio.store.ProjectStore.revision`,
raised in the same transaction as each change, by any process: the studio's own actions, a
training job publishing a model, a recording job finishing a pass). One watcher reads it on the
UI ticker with one query and, when it moved, calls :meth:`Studio.panels_changed`, which refreshes
every panel. A panel's own action calls ``panels_changed`` at once (its result is shown without
waiting for the ticker) and the watcher then knows that revision is shown.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

from tng_studio.store import ProjectStore

REFRESH_MIN_S = 1.0  # changes that arrive faster (a recording job marking as it drives) are shown together, at most once a second


class ProjectChanges:
    """Watches a project's revision on its own connection (the simulator thread's is busy)."""

    def __init__(self, root: Path) -> None:
        self._reader = ProjectStore.open(root, verify=False)
        self._lock = threading.Lock()
        self._shown = self._read()
        self._refreshed = 0.0

    def _read(self) -> int:
        with self._lock:
            return self._reader.revision()

    def current(self) -> int:
        """The project's revision now."""
        return self._read()

    def shown(self, revision: int) -> None:
        """The panels have just re-read the project at (at least) ``revision``."""
        with self._lock:
            self._shown = max(self._shown, revision)
            self._refreshed = time.monotonic()

    def poll(self, refresh: Callable[[], None]) -> bool:
        """Call ``refresh`` if the project changed since the panels last re-read it (at most once
        every :data:`REFRESH_MIN_S`); True if it did."""
        with self._lock:
            if time.monotonic() - self._refreshed < REFRESH_MIN_S:
                return False
        if self._read() == self._shown:
            return False
        refresh()
        return True

    def close(self) -> None:
        with self._lock:
            self._reader.close()
