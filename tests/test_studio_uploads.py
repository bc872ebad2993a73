"""Uploads are received with their limit: an upload over it is refused from its announced size before
any of it is kept, the uploader is told the limit and its button works again, and an upload abandoned
half-way leaves no browser (open then or opened later) with a stuck progress or a disabled button."""

from __future__ import annotations

import json
import uuid
from collections.abc import Iterator
from pathlib import Path

import cv2
import msgspec
import numpy as np
import pytest
import viser
import websockets.sync.client
from studio_page import StudioPage, open_page, running_studio, wait_for
from viser._messages import FileTransferPart, FileTransferStartUpload

from tng_studio.graph_file import MAX_BYTES as MAX_IMPORT_BYTES
from tng_studio.studio import Studio
from tng_studio.studio.goal_cards import MAX_UPLOAD_BYTES

PART = 512 * 1024  # viser's page sends an upload in parts of this size


@pytest.fixture(scope="module")
def studio(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Studio]:
    with running_studio(tmp_path_factory.mktemp("uploads") / "p") as s:
        yield s


def button_uuid(studio: Studio, panel: str, attr: str) -> str:
    return str(getattr(studio.panels[panel], attr)._impl.uuid)


def upload_button_state(ui: StudioPage, label: str) -> tuple[bool, list[str]]:
    """(the button is enabled, the texts of upload progress notifications) as the page shows them."""
    enabled = ui.button(label).is_enabled()
    notes = ui.page.locator(".mantine-Notification-root", has_text="Uploading").all_inner_texts()
    return enabled, notes


def test_an_oversized_goal_picture_is_refused_before_it_is_kept(chromium, studio: Studio) -> None:  # type: ignore[no-untyped-def]
    size = 8 * MAX_UPLOAD_BYTES
    with open_page(chromium, studio, "Navigate") as ui:
        with ui.page.expect_file_chooser(timeout=30_000) as chooser:
            ui.click("Upload a goal image")
        chooser.value.set_files({"name": "huge.png", "mimeType": "image/png", "buffer": b"\x89PNG" + bytes(size - 4)})
        note = ui.notification("refused", timeout=20)
        assert f"huge.png is {size:,} bytes, over the limit of 2,000,000 bytes" in note and "camera picture of at most 2 MB" in note
        # The page keeps sending its parts (viser's page does not wait for the server): none is kept.
        for _ in range(20):
            assert studio.uploads.buffered_bytes() == 0 and studio.uploads.in_progress() == 0
        wait_for(lambda: upload_button_state(ui, "Upload a goal image") == (True, []), 10, "the button to be enabled, no progress shown")
        assert not ui.page.get_by_text("Goal image uploaded").count()


def test_a_goal_picture_within_the_limit_arrives_in_parts(chromium, studio: Studio) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(0)  # noise: a PNG that does not compress, so it takes several parts
    _, png = cv2.imencode(".png", rng.integers(0, 255, (600, 800, 3), dtype=np.uint8))
    assert 2 * PART < len(png) < MAX_UPLOAD_BYTES
    with open_page(chromium, studio, "Navigate") as ui:
        with ui.page.expect_file_chooser(timeout=30_000) as chooser:
            ui.click("Upload a goal image")
        chooser.value.set_files({"name": "noise.png", "mimeType": "image/png", "buffer": png.tobytes()})
        assert "noise.png (800×600" in ui.notification("Goal image uploaded", timeout=20)
        wait_for(lambda: upload_button_state(ui, "Upload a goal image")[0], 10, "the button to be enabled again")
        assert studio.uploads.in_progress() == 0


def test_an_oversized_graph_file_is_refused_naming_the_limit(chromium, studio: Studio, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    big = tmp_path / "graph.json"
    big.write_text(json.dumps({"nodes": [], "links": [], "padding": "x" * (MAX_IMPORT_BYTES + 1000)}))
    with open_page(chromium, studio, "Graph") as ui:
        ui.page.get_by_text("Import / export", exact=True).click()
        with ui.page.expect_file_chooser(timeout=30_000) as chooser:
            ui.click("Import graph JSON")
        chooser.value.set_files(str(big))
        note = ui.notification("refused", timeout=20)
        assert f"graph.json is {big.stat().st_size:,} bytes, over the limit of 2,000,000 bytes" in note
        assert "a graph file is at most 2 MB" in note
        assert studio.uploads.buffered_bytes() == 0
        wait_for(lambda: upload_button_state(ui, "Import graph JSON") == (True, []), 10, "the button to be enabled, no progress shown")


def _start_and_abandon(studio: Studio, button: str, size: int) -> None:
    """A client that announces an upload, sends its first part and goes away."""
    transfer = str(uuid.uuid4())
    start = FileTransferStartUpload(button, transfer, "goal.png", "image/png", -(-size // PART), size)
    part = FileTransferPart(button, transfer, 0, bytes(PART))
    url = f"ws://127.0.0.1:{studio.port}/?token={studio.access.token}"
    with websockets.sync.client.connect(url, subprotocols=[f"viser-v{viser.__version__}"]) as ws:  # type: ignore[list-item]
        for message in (start, part):
            ws.send(msgspec.msgpack.encode(message.as_serializable_dict()))
        wait_for(lambda: studio.uploads.buffered_bytes() == PART, 10, "the server to hold the first part")


def test_an_abandoned_upload_leaves_every_browser_free(chromium, studio: Studio) -> None:  # type: ignore[no-untyped-def]
    button = button_uuid(studio, "Navigate", "upload")
    with open_page(chromium, studio, "Navigate") as before:
        _start_and_abandon(studio, button, 3 * PART)
        wait_for(lambda: studio.uploads.in_progress() == 0, 10, "the abandoned upload to be dropped")
        # A marker through the same (broadcast) channel viser's progress messages use: once a page
        # shows it, it has had everything sent before it.
        marker = studio.server.gui.add_markdown(f"marker-{uuid.uuid4().hex[:8]}")
        try:
            before.page.get_by_text(marker.content).wait_for(timeout=10_000)
            assert upload_button_state(before, "Upload a goal image") == (True, [])
            with open_page(chromium, studio, "Navigate") as later:
                later.page.get_by_text(marker.content).wait_for(timeout=10_000)
                assert upload_button_state(later, "Upload a goal image") == (True, [])
        finally:
            marker.remove()
