"""Content-addressed blob store on the local disk (or a shared volume for several machines).

A blob is written to a temporary file in the store, hashed while it streams, fsynced, then
renamed to ``<root>/<sha[:2]>/<sha[2:4]>/<sha>``: a reader never sees a partial blob, and the
row that points at a blob is committed only after ``commit()`` returned. Nothing is read whole
into memory. Blobs are owner-only (files 0600 from ``mkstemp``, folders 0700).

A crash (or a killed server) in the middle of an upload leaves its temporary file behind;
``sweep_tmp()`` at start removes those older than ``TMP_MAX_AGE_S`` by modification time.
An upload still streaming, possibly into another server process sharing the store, writes
to its file all the time and is never that old.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import tempfile
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import BinaryIO

CHUNK = 1024 * 1024
TMP_MAX_AGE_S = 3600.0
_SHA = re.compile(r"^[0-9a-f]{64}$")


class BlobTooLarge(Exception):
    """The stream passed the size limit; the partial file was removed."""

    def __init__(self, limit: int) -> None:
        super().__init__(f"upload exceeds the limit of {limit} bytes")
        self.limit = limit


class BlobWriter:
    """An open temporary blob: ``write()`` chunks, then ``commit()`` or ``abort()``."""

    def __init__(self, store: BlobStore, limit: int | None = None, suffix: str = "") -> None:
        self.store = store
        self.limit = limit
        self.size = 0
        self._hash = hashlib.sha256()
        fd, name = tempfile.mkstemp(dir=store.tmp_dir, prefix="up-", suffix=suffix)
        self.tmp_path = Path(name)
        self._file: BinaryIO = os.fdopen(fd, "wb")
        self.closed = False

    def write(self, data: bytes) -> None:
        self.size += len(data)
        if self.limit is not None and self.size > self.limit:
            self.abort()
            raise BlobTooLarge(self.limit)
        self._hash.update(data)
        self._file.write(data)

    def flush(self) -> None:
        """Make everything written so far visible to readers of ``tmp_path``."""
        self._file.flush()

    def commit(self) -> tuple[str, int]:
        """fsync, rename into place (dedup if present); returns (sha256, size)."""
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        self.closed = True
        sha = self._hash.hexdigest()
        dest = self.store.path(sha)
        dest.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        if dest.exists():
            self.tmp_path.unlink(missing_ok=True)
        else:
            os.replace(self.tmp_path, dest)
            _fsync_dir(dest.parent)
        return sha, self.size

    def abort(self) -> None:
        if not self.closed:
            self._file.close()
            self.closed = True
        self.tmp_path.unlink(missing_ok=True)

    def __enter__(self) -> BlobWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:  # type: ignore[no-untyped-def]
        if not self.closed or exc_type is not None:
            self.abort()


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class BlobStore:
    """Blobs under ``root``; temporaries under ``root/tmp`` (same filesystem, atomic rename)."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.tmp_dir = self.root / "tmp"
        self.tmp_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
        with contextlib.suppress(PermissionError):  # a shared volume owned by another user
            os.chmod(self.root, 0o700)

    def path(self, sha: str) -> Path:
        if not _SHA.match(sha):
            raise ValueError(f"not a sha256 hex digest: {sha!r}")
        return self.root / sha[:2] / sha[2:4] / sha

    def exists(self, sha: str) -> bool:
        return self.path(sha).is_file()

    def writer(self, limit: int | None = None, suffix: str = "") -> BlobWriter:
        """An open temporary blob; ``suffix`` keeps the upload's extension for readers."""
        return BlobWriter(self, limit, suffix)

    def put_stream(self, chunks: Iterable[bytes], limit: int | None = None) -> tuple[str, int]:
        with self.writer(limit) as w:
            for chunk in chunks:
                w.write(chunk)
            return w.commit()

    def put_file(self, path: Path, limit: int | None = None) -> tuple[str, int]:
        with open(path, "rb") as f:
            return self.put_stream(iter(lambda: f.read(CHUNK), b""), limit)

    def put_bytes(self, data: bytes) -> tuple[str, int]:
        return self.put_stream([data])

    def iter_chunks(self, sha: str, chunk: int = CHUNK) -> Iterator[bytes]:
        with open(self.path(sha), "rb") as f:
            while block := f.read(chunk):
                yield block

    def sweep_tmp(self, max_age_s: float = TMP_MAX_AGE_S) -> list[Path]:
        """Remove temporaries not written to for ``max_age_s`` (left by a crash)."""
        cutoff = time.time() - max_age_s
        removed = []
        for path in self.tmp_dir.iterdir():
            try:
                if path.is_file() and not path.is_symlink() and path.stat().st_mtime < cutoff:
                    path.unlink()
                    removed.append(path)
            except FileNotFoundError:  # another process removed or committed it meanwhile
                continue
        return sorted(removed)

    def tmp_files(self) -> list[Path]:
        """Temporaries left behind (tests assert none remain after a refused upload)."""
        return sorted(self.tmp_dir.iterdir())
