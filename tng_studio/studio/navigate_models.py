"""The navigation models the Navigate tab drives with, loaded off the UI and simulator threads and
cached until the project changes (:class:`ModelCache`)."""

from __future__ import annotations

import time
from typing import Any

from tng_studio.store import ProjectStore


def project_state(store: ProjectStore) -> tuple[Any, ...]:
    """What the navigation models depend on: a new model, pass or edge means loading again."""
    models = tuple((m.kind, m.id) for m in store.models())
    passes = tuple(p.id for p in store.passes() if p.status == "complete")
    edges = tuple((e.src, e.dst, e.at_m, e.entry_m, e.turn) for e in store.edges())
    names = tuple(t.name for t in store.trajectories())
    return models, passes, edges, names


class ModelCache:
    """The navigation models of the project, loaded on the calling (worker) thread through its own
    store connection and cached until the project state changes."""

    def __init__(self, root: Any) -> None:
        self.root = root
        self._store: ProjectStore | None = None
        self._encoder: Any = None
        self._cached: dict[str, tuple[tuple[Any, ...], Any]] = {}
        self.last_load_s: float | None = None

    @property
    def store(self) -> ProjectStore:
        if self._store is None:
            self._store = ProjectStore.open(self.root)
        return self._store

    def cached(self, kind: str) -> bool:
        hit = self._cached.get(kind)
        return hit is not None and hit[0] == project_state(self.store)

    def get(self, kind: str) -> Any:
        """The loaded :class:`NavigationModels` for ``kind`` (raises NavigationError saying what to train)."""
        from tng_studio.learning.encoder import load_encoder
        from tng_studio.navigation.bundle import NavigationModels

        state = project_state(self.store)
        hit = self._cached.get(kind)
        if hit is not None and hit[0] == state:
            return hit[1]
        started = time.perf_counter()
        if self._encoder is None:
            self._encoder = load_encoder()
        # The studio drives to a goal as soon as the models its plan needs exist (the rest may still be training).
        models = NavigationModels.load(self.store, controller=kind, encoder=self._encoder, require_all=False)  # type: ignore[arg-type]
        self.last_load_s = time.perf_counter() - started
        self._cached = {kind: (state, models)}  # one set in memory at a time
        return models

    def close(self) -> None:
        if self._store is not None:
            self._store.close()
            self._store = None
