"""File names from clients, made harmless: stored as base names, sent back in a safe header.

A multipart upload names its file as the client likes: ``../../etc/passwd``,
``C:\\Users\\me\\clip.mp4``, a name with a newline or a right-to-left override that makes
``gpj.exe`` read as ``exe.jpg``. Only the last path component is kept, without control or
format characters. Downloads quote the name twice in Content-Disposition, as RFC 6266
recommends: an ASCII-only ``filename=`` for old clients and the exact UTF-8 name, percent-
encoded, in ``filename*=``; neither can break out of the header or name a folder.
"""

from __future__ import annotations

import re
import unicodedata
from pathlib import Path
from typing import Any
from urllib.parse import quote

MAX_NAME = 255
_ASCII_UNSAFE = re.compile(r"[^A-Za-z0-9._\-+()\[\] ]")


def base_name(name: str | None) -> str | None:
    """The last path component of ``name`` without control characters; None if nothing is
    left (an empty name, ``.``, ``..``, a bare folder)."""
    if not name:
        return None
    cleaned = "".join(ch for ch in name if not unicodedata.category(ch).startswith("C"))
    base = cleaned.replace("\\", "/").rsplit("/", 1)[-1].strip()
    if base in ("", ".", ".."):
        return None
    return base[-MAX_NAME:]


def safe_suffix(name: str | None) -> str:
    """The lowercase extension of ``name`` when it is a plain one (``.mp4``, ``.npz``), else
    "": the blob store's temporary file keeps it so that decoders that look at it work."""
    suffix = Path(name or "").suffix.lower()
    return suffix if re.fullmatch(r"\.[a-z0-9]{1,8}", suffix) else ""


def content_disposition(name: str | None, fallback: str = "download") -> str:
    """An ``attachment`` Content-Disposition naming ``name`` safely (RFC 6266 / RFC 5987)."""
    base = base_name(name) or fallback
    ascii_name = _ASCII_UNSAFE.sub("_", base).strip(" .") or fallback
    return f"attachment; filename=\"{ascii_name}\"; filename*=UTF-8''{quote(base, safe='')}"


def newest_per_name(artifacts: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The newest artifact (highest id) of each name, oldest first: a file a job uploads again
    (a TensorBoard event file at each checkpoint) supersedes its earlier uploads."""
    newest: dict[str, dict[str, Any]] = {}
    for a in artifacts:
        if a["name"] not in newest or a["id"] > newest[a["name"]]["id"]:
            newest[a["name"]] = a
    return sorted(newest.values(), key=lambda a: a["id"])
