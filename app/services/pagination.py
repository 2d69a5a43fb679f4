"""Cursor pagination over id-ordered tables: newest first, ``next`` is an opaque cursor."""

from __future__ import annotations

from typing import Any

from sqlalchemy import Select
from sqlalchemy.orm import Session

from app.errors import Unprocessable

MAX_LIMIT = 200
MAX_CURSOR = 2**31 - 1  # cursors are row ids; larger values would overflow PostgreSQL's integer


def parse_cursor(cursor: str | None) -> int | None:
    if cursor is None or cursor == "":
        return None
    # isascii: str.isdigit() accepts digits such as '²' that int() refuses
    if not (cursor.isascii() and cursor.isdigit()) or len(cursor) > 12 \
            or int(cursor) > MAX_CURSOR:
        raise Unprocessable(f"cursor {cursor[:40]!r} is not a cursor returned by this list")
    return int(cursor)


def page(session: Session, stmt: Select, id_col: Any, limit: int, cursor: str | None
         ) -> tuple[list[Any], str | None]:
    """Rows of ``stmt`` with id < cursor, newest first, at most ``limit``; plus next cursor."""
    if not 1 <= limit <= MAX_LIMIT:
        raise Unprocessable(f"limit must be between 1 and {MAX_LIMIT}")
    after = parse_cursor(cursor)
    if after is not None:
        stmt = stmt.where(id_col < after)
    rows = list(session.execute(stmt.order_by(id_col.desc()).limit(limit + 1)).scalars())
    nxt = str(rows[limit - 1].id) if len(rows) > limit else None
    return rows[:limit], nxt
