"""Streaming multipart upload straight into the blob store.

Starlette's form parser spools the whole file to a temporary file before the route runs, so it
can neither stop an oversized upload while it streams nor avoid writing the data twice. Here the
request body is fed chunk by chunk to python-multipart's parser; the file part goes into an
uncommitted blob (hashed as it is written, in a worker thread), small text fields into memory.
Past the limit the blob is removed and 413 raised at once. The caller validates the temporary
file, then commits the blob or aborts it, so that a refused upload leaves nothing behind.
"""

from __future__ import annotations

import asyncio
import contextlib
from dataclasses import dataclass, field

from fastapi import Request
from python_multipart.exceptions import FormParserError
from python_multipart.multipart import MultipartParser, parse_options_header
from starlette.concurrency import run_in_threadpool

from app.errors import BadRequest, PayloadTooLarge, Unprocessable
from app.services.filenames import base_name, safe_suffix
from storage.blobs import BlobStore, BlobTooLarge, BlobWriter

FIELD_LIMIT = 64 * 1024
MAX_FIELDS = 32
FLUSH_BYTES = 4 * 1024 * 1024


@dataclass
class Upload:
    fields: dict[str, str] = field(default_factory=dict)
    writer: BlobWriter | None = None
    filename: str | None = None
    content_type: str | None = None

    def abort(self) -> None:
        if self.writer is not None:
            self.writer.abort()


class _Receiver:
    def __init__(self, blobs: BlobStore, limit: int, file_field: str) -> None:
        self.blobs, self.limit, self.file_field = blobs, limit, file_field
        self.upload = Upload()
        self._hname = b""
        self._hvalue = b""
        self._headers: dict[bytes, bytes] = {}
        self._name: str | None = None
        self._is_file = False
        self._data = bytearray()
        self.pending: list[bytes] = []  # file bytes not yet written
        self.pending_len = 0
        self.file_done = False

    # python-multipart callbacks
    def on_part_begin(self) -> None:
        self._headers, self._name, self._is_file = {}, None, False
        self._data = bytearray()

    def on_header_field(self, data: bytes, start: int, end: int) -> None:
        self._hname += data[start:end]

    def on_header_value(self, data: bytes, start: int, end: int) -> None:
        self._hvalue += data[start:end]

    def on_header_end(self) -> None:
        self._headers[self._hname.lower()] = self._hvalue
        self._hname, self._hvalue = b"", b""

    def on_headers_finished(self) -> None:
        _, opts = parse_options_header(self._headers.get(b"content-disposition", b""))
        if b"name" not in opts:
            raise BadRequest("multipart part without a name")
        self._name = opts[b"name"].decode("utf-8", "replace")
        if self._name == self.file_field:
            if self.upload.writer is not None:
                raise BadRequest(f"more than one {self.file_field!r} part")
            filename = opts.get(b"filename", b"").decode("utf-8", "replace")
            self.upload.filename = base_name(filename)  # never a path: no "../", no folders
            ctype = self._headers.get(b"content-type")
            self.upload.content_type = ctype.decode("latin-1")[:100] if ctype else None
            self.upload.writer = self.blobs.writer(self.limit, safe_suffix(self.upload.filename))
            self._is_file = True
        elif len(self.upload.fields) >= MAX_FIELDS:
            raise BadRequest(f"more than {MAX_FIELDS} form fields")

    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        if self._is_file:
            piece = data[start:end] if (start, end) != (0, len(data)) else data
            self.pending.append(piece)
            self.pending_len += len(piece)
            written = self.upload.writer.size if self.upload.writer else 0
            if written + self.pending_len > self.limit:
                raise BlobTooLarge(self.limit)
        else:
            self._data += data[start:end]
            if len(self._data) > FIELD_LIMIT:
                raise BadRequest(f"form field {self._name!r} is longer than {FIELD_LIMIT} bytes")

    def on_part_end(self) -> None:
        if self._is_file:
            self.file_done = True
        elif self._name is not None:
            try:
                text = bytes(self._data).decode("utf-8")
            except UnicodeDecodeError as exc:
                raise BadRequest(f"form field {self._name!r} is not UTF-8") from exc
            if "\x00" in text:  # a 422 as in JSON bodies: PostgreSQL cannot store it
                raise Unprocessable(f"form field {self._name!r} must not contain NUL "
                                    "characters")
            self.upload.fields[self._name] = text


async def receive_upload(request: Request, blobs: BlobStore, limit: int,
                         file_field: str = "file", require_file: bool = True) -> Upload:
    """Parse a multipart/form-data request, streaming its file part into an open blob."""
    ctype = request.headers.get("content-type", "")
    media, params = parse_options_header(ctype)
    if media != b"multipart/form-data" or b"boundary" not in params:
        raise BadRequest("expected a multipart/form-data body with a boundary")
    declared = request.headers.get("content-length")
    if declared and declared.isdigit() and int(declared) > limit + 1024 * 1024:
        raise PayloadTooLarge(f"upload of {int(declared)} bytes exceeds the limit of "
                              f"{limit} bytes (STUDIO_MAX_UPLOAD_MB)")
    rx = _Receiver(blobs, limit, file_field)
    parser = MultipartParser(params[b"boundary"], {
        "on_part_begin": rx.on_part_begin, "on_part_data": rx.on_part_data,
        "on_part_end": rx.on_part_end, "on_header_field": rx.on_header_field,
        "on_header_value": rx.on_header_value, "on_header_end": rx.on_header_end,
        "on_headers_finished": rx.on_headers_finished})
    writing: asyncio.Task | None = None  # the previous block, hashed and written in a thread

    async def flush() -> None:
        nonlocal writing
        data = b"".join(rx.pending)
        rx.pending, rx.pending_len = [], 0
        if writing is not None:
            await writing
        writing = asyncio.ensure_future(run_in_threadpool(rx.upload.writer.write, data))

    try:
        async for chunk in request.stream():
            parser.write(chunk)
            if rx.upload.writer is not None and (rx.pending_len >= FLUSH_BYTES or
                                                 (rx.file_done and rx.pending_len)):
                await flush()
        parser.finalize()
        if rx.upload.writer is not None and rx.pending_len:
            await flush()
        if writing is not None:
            await writing
            writing = None
    except BaseException as exc:
        if writing is not None:  # let the block being written settle before removing the file
            with contextlib.suppress(BaseException):
                await writing
        rx.upload.abort()
        if isinstance(exc, BlobTooLarge):
            raise PayloadTooLarge(f"upload exceeds the limit of {limit} bytes "
                                  "(STUDIO_MAX_UPLOAD_MB)") from exc
        if isinstance(exc, FormParserError):
            raise BadRequest(f"malformed multipart body: {exc}") from exc
        raise
    if rx.upload.writer is not None:
        rx.upload.writer.flush()  # validators read the temporary file next
    if require_file and rx.upload.writer is None:
        raise BadRequest(f"the form has no {file_field!r} file part")
    if rx.upload.writer is not None and rx.upload.writer.size == 0:
        rx.upload.abort()
        raise BadRequest("the uploaded file is empty")
    return rx.upload
