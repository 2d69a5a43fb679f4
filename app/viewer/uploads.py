"""The studio's upload button, streamed to the blob store instead of joined in memory.

viser's own receiver keeps every part of a file in a dict and joins them when the last one
arrives; only then would the studio see the file and its size. Here the tab's handlers for
viser's ``FileTransferStartUpload`` / ``FileTransferPart`` messages are replaced: the start
message declares the size, so an oversize file (past ``STUDIO_MAX_UPLOAD_MB``), an empty one or
one sent by a read-only tab is refused before a byte is kept, and the parts of an accepted one
go straight into an uncommitted blob (storage/blobs.py ``BlobWriter``, the REST upload's
writer), which the demos service then checks and stores, or which is removed.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from viser import _messages

from app.errors import ApiError
from app.services.filenames import base_name, safe_suffix
from app.viewer.gate import client_connection, handle_uuid
from storage.blobs import BlobStore, BlobTooLarge, BlobWriter

log = logging.getLogger(__name__)
MAX_TRANSFERS = 2  # files in flight at once per tab


@dataclass
class _Transfer:
    filename: str
    parts: int
    size: int
    writer: BlobWriter
    next_part: int = 0


class StreamingUpload:
    """Receives the files of one upload button of one tab; ``on_file(name, writer)`` runs in a
    thread once a file is complete (the writer is aborted afterwards: store what you keep)."""

    def __init__(self, view: Any, button: Any, limit_bytes: int, blobs: BlobStore,
                 on_file: Callable[[str, BlobWriter], None]) -> None:
        self.view, self.button, self.limit = view, button, limit_bytes
        self.blobs, self.on_file = blobs, on_file
        self._lock = threading.Lock()
        self._transfers: dict[str, _Transfer] = {}
        self._refused: set[str] = set()
        self._uuid = handle_uuid(button)
        self._conn = client_connection(view.client)
        for cls in (_messages.FileTransferStartUpload, _messages.FileTransferPart):
            self._conn.unregister_handler(cls)  # viser's in-memory receiver of this tab
        self._conn.register_handler(_messages.FileTransferStartUpload, self._start)
        self._conn.register_handler(_messages.FileTransferPart, self._part)

    # --- viser message handlers (run on viser's event loop: no waiting here) ----------------

    def _refuse(self, transfer_uuid: str, title: str, body: str) -> None:
        with self._lock:
            self._refused.add(transfer_uuid)
            if len(self._refused) > 1000:
                self._refused.clear()
        self.view.notify(title, body, color="red")

    def _start(self, _client_id: int, msg: Any) -> None:
        if msg.source_component_uuid != self._uuid:
            return
        name = base_name(str(msg.filename)) or ""
        try:
            self.view.authorize("uploading a demo")
        except ApiError as exc:
            self._refuse(msg.transfer_uuid, "Upload refused", exc.detail)
            return
        size = int(msg.size_bytes)
        if size > self.limit:
            self._refuse(msg.transfer_uuid, "Upload refused",
                         f"{name} is {size / 2**20:.1f} MB; the studio takes files up to "
                         f"{self.limit / 2**20:g} MB (STUDIO_MAX_UPLOAD_MB)")
            return
        if size <= 0 or int(msg.part_count) <= 0:
            self._refuse(msg.transfer_uuid, "Upload refused", f"{name or 'the file'} is empty")
            return
        with self._lock:
            if len(self._transfers) >= MAX_TRANSFERS:
                busy = True
            else:
                busy = False
                self._transfers[msg.transfer_uuid] = _Transfer(
                    name or "upload", int(msg.part_count), size,
                    self.blobs.writer(self.limit, safe_suffix(name)))
        if busy:
            self._refuse(msg.transfer_uuid, "Upload refused",
                         f"{MAX_TRANSFERS} uploads are already running in this tab")
            return
        self.view.demos.upload_status.content = f"Receiving **{name}** ({size / 1e6:.1f} MB)..."

    def _part(self, _client_id: int, msg: Any) -> None:
        with self._lock:
            t = self._transfers.get(msg.transfer_uuid)
        if t is None:  # refused at its start, or not ours: the bytes are dropped
            return
        problem = None
        if msg.part_index != t.next_part:
            problem = "the file's parts arrived out of order"
        else:
            try:
                t.writer.write(msg.content)
            except BlobTooLarge:
                problem = f"{t.filename} is larger than it declared"
            if problem is None and t.writer.size > t.size:
                problem = f"{t.filename} is larger than it declared"
        if problem is not None:
            self._drop(msg.transfer_uuid)
            self._refuse(msg.transfer_uuid, "Upload refused", problem)
            return
        t.next_part += 1
        self._conn.queue_message(_messages.FileTransferPartAck(
            source_component_uuid=msg.source_component_uuid, transfer_uuid=msg.transfer_uuid,
            transferred_bytes=t.writer.size, total_bytes=t.size))
        if t.next_part < t.parts:
            return
        with self._lock:
            self._transfers.pop(msg.transfer_uuid, None)
        if t.writer.size != t.size:
            t.writer.abort()
            self._refuse(msg.transfer_uuid, "Upload refused",
                         f"{t.filename}: received {t.writer.size} bytes of {t.size}")
            return
        t.writer.flush()
        threading.Thread(target=self._finish, args=(t,), daemon=True,
                         name="studio-upload").start()

    def _drop(self, transfer_uuid: str) -> None:
        with self._lock:
            t = self._transfers.pop(transfer_uuid, None)
        if t is not None:
            t.writer.abort()

    def _finish(self, t: _Transfer) -> None:
        try:
            self.view.guard(self.on_file)(t.filename, t.writer)
        finally:
            t.writer.abort()

    def close(self) -> None:
        """Remove the partial files of a tab that went away mid-upload."""
        with self._lock:
            ids = list(self._transfers)
        for tid in ids:
            self._drop(tid)
