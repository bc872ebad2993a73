"""First run of the default demo project in a real browser: the studio fills an empty project by
itself — a record job (the expert drives), then the training jobs — and the banner above the tabs
says so until the demo is ready. (Here one route of ``loops`` and one pass, to stay quick; the CLI's
default is every office route, three passes.)"""

from __future__ import annotations

from pathlib import Path

from studio_page import StudioPage, wait_for

from tng_studio.store import ProjectStore
from tng_studio.studio import Studio, StudioConfig


def test_an_empty_demo_project_is_recorded_and_trained_by_itself(chromium, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    root = tmp_path / "demo"
    studio = Studio.start(
        StudioConfig(root=root, world="loops", host="127.0.0.1", port=0, build_demo=True, demo_routes=("L1",), demo_passes=1)
    )
    try:
        ui = StudioPage.open(chromium, studio)
        ui.page.get_by_text("Preparing the demo").first.wait_for()
        ui.screenshot("demo-preparing")
        with ProjectStore.open(root) as store:
            wait_for(lambda: any(p.status == "complete" for p in store.passes()), 240, "the expert's pass of L1")
            ui.page.get_by_text("training").first.wait_for()
            ui.page.get_by_text("The demo is ready").first.wait_for(timeout=600_000)
            ui.screenshot("demo-ready")
            kinds = {m.kind for m in store.models()}
            jobs = {j.kind: j.status for j in store.jobs()}
        assert "regression" in kinds, kinds
        assert jobs["record"] == "done" and jobs["regression"] == "done", jobs
        # The recorded pass is in the Teach tab's lists without a restart.
        ui.tab("Teach")
        ui.page.get_by_text("L1").first.wait_for()
        ui.close()
    finally:
        studio.close()


def test_a_project_that_has_recordings_is_left_alone(tmp_path: Path) -> None:
    root = tmp_path / "demo"
    with ProjectStore.create(root, "loops") as store:
        store.add_trajectory("mine")
    studio = Studio.start(StudioConfig(root=root, host="127.0.0.1", port=0, build_demo=True))
    try:
        assert studio.runner.running() == []
        with ProjectStore.open(root) as store:
            assert store.jobs() == []
    finally:
        studio.close()
