"""The studio's one change notification: a watcher of the project's revision has the panels re-read
the project when any connection (a job's process, say) changed it, once, and not for frames."""

from __future__ import annotations

from pathlib import Path

import pytest
from test_store import image

from tng_studio.store import ProjectStore
from tng_studio.studio import changes as changes_module
from tng_studio.studio.changes import ProjectChanges


def test_a_change_in_another_connection_refreshes_once_and_streamed_frames_do_not(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    with ProjectStore.create(tmp_path / "watched", "office") as store:
        changes = ProjectChanges(store.root)
        refreshed: list[int] = []

        def refresh() -> None:  # what Studio.panels_changed does: re-read, then note the revision shown
            revision = changes.current()
            refreshed.append(revision)
            changes.shown(revision)

        try:
            assert not changes.poll(refresh)
            store.add_trajectory("A")
            assert changes.poll(refresh) and not changes.poll(refresh)
            p = store.start_pass("A", "operator")
            assert not changes.poll(refresh)  # within a second of the last refresh: shown with the next one
            monkeypatch.setattr(changes_module, "REFRESH_MIN_S", 0.0)
            assert changes.poll(refresh)
            store.add_frame(p.id, image(0), 0.0, 0.5, 0.0, (0.0, 0.0, 0.0, 0.0), "operator")
            assert not changes.poll(refresh)
            store.add_model("regression", "models/a.pt", store.trajectory("A").id, {})
            assert changes.poll(refresh) and len(refreshed) == 3
        finally:
            changes.close()
