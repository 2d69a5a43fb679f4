"""Engine and session factory for SQLite (WAL, busy timeout) and PostgreSQL.

SQLite's Python driver opens transactions lazily and with a plain BEGIN; the job queue needs
``BEGIN IMMEDIATE`` so that two claimers never read the same queued row. So the driver is put
into autocommit mode and SQLAlchemy's ``begin`` event emits the BEGIN itself (the recipe in
SQLAlchemy's SQLite dialect docs), IMMEDIATE when the connection asks for it.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from functools import lru_cache

from sqlalchemy import create_engine, event
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session, sessionmaker

from app.settings import Settings, get_settings

SQLITE_BUSY_MS = 30_000
IMMEDIATE = {"sqlite_immediate": True}


def is_sqlite(engine: Engine) -> bool:
    return engine.dialect.name == "sqlite"


def make_engine(url: str) -> Engine:
    """Create the engine with the per-dialect settings the queue relies on."""
    if url.startswith("sqlite"):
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
    return create_engine(url, pool_size=10, max_overflow=20, pool_pre_ping=True)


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
