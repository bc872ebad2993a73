"""Uploads with a size limit, received by the studio instead of viser's default receiver.

A browser announces an upload's size in its first message (``FileTransferStartUpload``) and then
sends every 512 KB part without waiting for the server. viser 1.1.1 keeps every part of every upload
until the last arrives and broadcasts each progress acknowledgement to every browser, where it stays
in the replay buffer for new ones too: a limit checked in the button's callback comes after the whole
file is in memory, and an uploader that leaves mid-way leaves every browser's button disabled. Here:

- the announced size is checked against the button's limit before a single part is kept: a refused
  upload's parts are dropped as they arrive, and the uploader is told the limit;
- acknowledgements go to the uploader only, so another browser (or a later one) never sees someone
  else's upload in progress, and an upload abandoned by a disconnect leaves nothing behind;
- a complete upload is handed to viser's own completion (the button's value and ``on_upload``).

This is the studio's one use of viser's upload internals (its message types, the GUI API's
handlers and its completion); tests/test_studio_uploads.py exercises it on the pinned version.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

import viser
from viser._messages import FileTransferPart, FileTransferPartAck, FileTransferStartUpload, RemoveNotificationMessage


@dataclass(frozen=True)
class UploadLimit:
    max_bytes: int
    title: str  # the notification's title, e.g. "Upload a goal image"
    fix: str  # what to upload instead, e.g. "upload a PNG or JPEG camera picture of at most 2 MB"


@dataclass
class _Transfer:
    client_id: int
    start: FileTransferStartUpload
    parts: dict[int, bytes] = field(default_factory=dict)
    received: int = 0


class LimitedUploads:
    """The receiver of a server's uploads. Buttons given a limit with :meth:`limit` are received here;
    any other upload button keeps viser's default receiver."""

    def __init__(self, server: viser.ViserServer) -> None:
        self._server = server
        self._gui: Any = server.gui  # viser's GuiApi: its default handlers and its completion
        self._limits: dict[str, UploadLimit] = {}
        self._transfers: dict[str, _Transfer] = {}
        self._lock = threading.Lock()
        ws: Any = server._websock_server
        ws.unregister_handler(FileTransferStartUpload, self._gui._handle_file_transfer_start)
        ws.unregister_handler(FileTransferPart, self._gui._handle_file_transfer_part)
        ws.register_handler(FileTransferStartUpload, self._start)
        ws.register_handler(FileTransferPart, self._part)
        # The connection's own disconnect: viser's client-level one skips a connection that never
        # became a client (one that sent no camera pose), which could still have started an upload.
        ws.on_client_disconnect(self._gone)

    def limit(self, button: viser.GuiUploadButtonHandle, limit: UploadLimit) -> None:
        self._limits[button._impl.uuid] = limit

    def buffered_bytes(self) -> int:
        """Bytes of uploads in progress held in memory."""
        with self._lock:
            return sum(t.received for t in self._transfers.values())

    def in_progress(self) -> int:
        with self._lock:
            return len(self._transfers)

    # ---- viser's upload messages, on its event loop ------------------------------------------

    def _start(self, client_id: int, msg: FileTransferStartUpload) -> None:
        limit = self._limits.get(msg.source_component_uuid)
        if limit is None:
            self._gui._handle_file_transfer_start(client_id, msg)
            return
        with self._lock:  # one upload per browser and button: a new one replaces an unfinished one
            mine = (client_id, msg.source_component_uuid)
            for uuid in [u for u, t in self._transfers.items() if (t.client_id, t.start.source_component_uuid) == mine]:
                del self._transfers[uuid]
        if msg.size_bytes > limit.max_bytes:
            reason = f"{msg.filename} is {msg.size_bytes:,} bytes, over the limit of {limit.max_bytes:,} bytes; {limit.fix}"
            self._refuse(client_id, msg, reason)
            return
        with self._lock:
            self._transfers[msg.transfer_uuid] = _Transfer(client_id, msg)
        if msg.part_count == 0:
            self._finish(msg.transfer_uuid)

    def _part(self, client_id: int, msg: FileTransferPart) -> None:
        if msg.source_component_uuid not in self._limits:
            self._gui._handle_file_transfer_part(client_id, msg)
            return
        with self._lock:
            t = self._transfers.get(msg.transfer_uuid)
            if t is None or t.client_id != client_id:
                return  # refused or abandoned: the part is dropped unread
            if msg.part_index in t.parts or not 0 <= msg.part_index < t.start.part_count:
                return
            if t.received + len(msg.content) > t.start.size_bytes:
                del self._transfers[msg.transfer_uuid]
                lying = True
            else:
                t.parts[msg.part_index] = msg.content
                t.received += len(msg.content)
                lying, done = False, len(t.parts) == t.start.part_count
        if lying:
            self._refuse(client_id, t.start, f"{t.start.filename} sent more than the {t.start.size_bytes:,} bytes it announced")
            return
        self._send(client_id, FileTransferPartAck(msg.source_component_uuid, msg.transfer_uuid, t.received, t.start.size_bytes))
        if done:
            self._finish(msg.transfer_uuid)

    def _gone(self, connection: Any) -> None:
        with self._lock:
            for uuid in [u for u, t in self._transfers.items() if t.client_id == connection.client_id]:
                del self._transfers[uuid]

    # ---- helpers ---------------------------------------------------------------------------------

    def _finish(self, transfer_uuid: str) -> None:
        with self._lock:
            t = self._transfers.pop(transfer_uuid, None)
        if t is None:
            return
        start = t.start
        # viser's completion assembles the parts, checks them against the announced size, sets the
        # button's value and runs its on_upload callbacks with the uploading client.
        self._gui._current_file_upload_states[transfer_uuid] = {
            "client_id": t.client_id,
            "filename": start.filename,
            "mime_type": start.mime_type,
            "part_count": start.part_count,
            "parts": t.parts,
            "total_bytes": start.size_bytes,
            "transferred_bytes": t.received,
            "lock": threading.Lock(),
        }
        self._gui._finish_file_upload(t.client_id, transfer_uuid, start.source_component_uuid)

    def _refuse(self, client_id: int, start: FileTransferStartUpload, reason: str) -> None:
        """End the uploader's progress display (its button is enabled again) and say why."""
        size = start.size_bytes
        self._send(client_id, FileTransferPartAck(start.source_component_uuid, start.transfer_uuid, size, size))
        # The page names its progress notification after the transfer; it would now say "uploaded".
        self._send(client_id, RemoveNotificationMessage(f"upload-{start.transfer_uuid}"))
        client = self._server.get_clients().get(client_id)
        title = self._limits[start.source_component_uuid].title
        if client is not None:
            client.add_notification(f"{title}: refused", reason, color="red", auto_close_seconds=15.0)

    def _send(self, client_id: int, message: Any) -> None:
        client = self._server.get_clients().get(client_id)
        if client is not None:
            client._websock_connection.queue_message(message)
