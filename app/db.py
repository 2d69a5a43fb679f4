"""Engine and session factory for SQLite (WAL, busy timeout) and PostgreSQL.

SQLite's Python driver opens transactions lazily and with a plain BEGIN; the job queue needs
``BEGIN IMMEDIATE`` so that two claimers never read the same queued row. So the driver is put
into autocommit mode and SQLAlchemy's ``begin`` event emits the BEGIN itself (the recipe in
SQLAlchemy's SQLite dialect docs), IMMEDIATE when the connection asks for it.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path

from sqlalchemy import create_engine, event, make_url
from sqlalchemy import exc as exc_mod
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session, sessionmaker

from app.settings import Settings, get_settings

SQLITE_BUSY_MS = 30_000
# PostgreSQL pool: at least as many connections as concurrent requests usually need (a burst of
# 50 pollers with pool_size 10 opened and closed overflow connections on every burst).
PG_POOL_SIZE = 30
PG_MAX_OVERFLOW = 20
PING_AFTER_IDLE_S = 10.0
IMMEDIATE = {"sqlite_immediate": True}


def is_sqlite(engine: Engine) -> bool:
    return engine.dialect.name == "sqlite"


def private_sqlite_file(url: str) -> None:
    """Create the SQLite file owner-only (0600) before SQLite opens it, and tighten an
    existing one. SQLite gives its -wal, -shm and -journal files the database file's mode."""
    path = make_url(url).database
    if not path or path == ":memory:" or path.startswith("file:"):
        return
    db = Path(path)
    if not db.parent.exists():
        db.parent.mkdir(mode=0o700, parents=True)
    # O_EXCL: never open (and close) a database file that exists: closing any descriptor of
    # it drops every POSIX lock this process holds on it, SQLite's included
    with contextlib.suppress(FileExistsError):
        os.close(os.open(db, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600))
    for suffix in ("", "-wal", "-shm", "-journal"):
        with contextlib.suppress(FileNotFoundError, PermissionError):
            os.chmod(db.with_name(db.name + suffix), 0o600)


def make_engine(url: str) -> Engine:
    """Create the engine with the per-dialect settings the queue relies on."""
    if url.startswith("sqlite"):
        private_sqlite_file(url)
        engine = create_engine(url, connect_args={"check_same_thread": False,
                                                  "timeout": SQLITE_BUSY_MS / 1000})

        @event.listens_for(engine, "connect")
        def _on_connect(dbapi_conn, _record) -> None:  # type: ignore[no-untyped-def]
            dbapi_conn.isolation_level = None  # we emit BEGIN ourselves
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_MS}")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.close()

        @event.listens_for(engine, "begin")
        def _on_begin(conn) -> None:  # type: ignore[no-untyped-def]
            immediate = conn.get_execution_options().get("sqlite_immediate", False)
            conn.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")

        return engine
    engine = create_engine(url, pool_size=PG_POOL_SIZE, max_overflow=PG_MAX_OVERFLOW)
    event.listen(engine, "checkout", _ping_if_idle)
    event.listen(engine, "checkin", _mark_used)
    return engine


def _mark_used(_dbapi_conn, record) -> None:  # type: ignore[no-untyped-def]
    record.info["used_at"] = time.monotonic()


def _ping_if_idle(dbapi_conn, record, _proxy) -> None:  # type: ignore[no-untyped-def]
    """Ping a pooled connection only if it sat idle (a restarted or timed-out server drops
    idle connections); a ping per checkout was a fifth of a status poll's time."""
    if time.monotonic() - record.info.get("used_at", 0.0) < PING_AFTER_IDLE_S:
        return
    try:
        with dbapi_conn.cursor() as cur:
            cur.execute("SELECT 1")
        dbapi_conn.rollback()
    except Exception as exc:  # the pool discards the connection and checks out a fresh one
        raise exc_mod.DisconnectionError(str(exc)) from exc


class Database:
    """An engine plus its session factory; one per process and database URL."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.engine = make_engine(url)
        # Writers: on SQLite every transaction starts with BEGIN IMMEDIATE (takes the write
        # lock up front and waits on the busy timeout; a deferred read that later writes fails
        # at once with "database is locked" when another writer committed meanwhile).
        self.sessionmaker = sessionmaker(self.engine.execution_options(**IMMEDIATE),
                                         expire_on_commit=False)
        # Readers: plain BEGIN, never blocks writers (WAL). Use only for read-only work.
        self.read_sessionmaker = sessionmaker(self.engine, expire_on_commit=False)

    @property
    def dialect(self) -> str:
        return self.engine.dialect.name

    @contextmanager
    def session(self, immediate: bool = True) -> Iterator[Session]:
        """A session committed on success and rolled back on error; ``immediate=False`` for
        read-only work (no write lock on SQLite)."""
        factory = self.sessionmaker if immediate else self.read_sessionmaker
        with factory() as session:
            try:
                yield session
                session.commit()
            except BaseException:
                session.rollback()
                raise

    def dispose(self) -> None:
        self.engine.dispose()


@lru_cache(maxsize=8)
def get_database(url: str | None = None) -> Database:
    """The process-wide Database for a URL (default: the settings' database)."""
    return Database(url or get_settings().db_url)


def database_for(settings: Settings) -> Database:
    return get_database(settings.db_url)
