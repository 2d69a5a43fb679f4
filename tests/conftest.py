"""Shared fixtures: real `studio serve` processes on SQLite and PostgreSQL, tokens, workers.

- ``server``: parametrized over sqlite and postgres (one server per database and test session;
  the PostgreSQL database is created on 127.0.0.1:5432 and dropped at the end).
- ``sqlite_server`` / ``pg_server``: the same processes, one database only.
- ``start_worker``: factory for `studio worker` processes, stopped after the test.
- ``client(server, role)``-style access: ``server.client("coach")`` etc.

At the end of the session the pool fails if any server logged an unexpected exception (a 500).
The servers load the test-only job kinds in tests/queue_kinds (STUDIO_EXTRA_JOB_MODULES),
use a 6 s lease, and have no local worker: tests start the workers they need.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from tests.helpers import PG_REASON as _PG_REASON
from tests.helpers import (
    StudioServer,
    WorkerProcess,
    create_pg_database,
    drop_pg_database,
    pg_connect,
    require_or_skip,
    start_server,
)
from tests.helpers import start_worker as _start_worker


class ServerPool:
    """Starts at most one server per key for the whole session and stops them at the end."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.servers: dict[str, StudioServer] = {}
        self.pg_dbs: list[str] = []

    def get(self, dialect: str) -> StudioServer:
        if dialect not in self.servers:
            self.servers[dialect] = self.start(dialect, key=dialect)
        return self.servers[dialect]

    def start(self, dialect: str, key: str, env: dict[str, str] | None = None) -> StudioServer:
        """A fresh server (own data dir and database) — for tests that need special settings."""
        url = None
        if dialect == "postgres":
            require_or_skip(pg_connect() is not None, _PG_REASON)
            name = f"studio_test_{os.getpid()}_{key}".lower().replace("-", "_")[:60]
            url = create_pg_database(name)
            self.pg_dbs.append(name)
        srv = start_server(self.root / key, url, env)
        self.servers.setdefault(f"{key}#{id(srv)}", srv)
        return srv

    def close(self) -> None:
        """Stop every server; fail if any of them answered a 500 (an unhandled exception)
        during the session: bad input must always get a 4xx."""
        crashes = []
        for srv in self.servers.values():
            srv.stop()
            log = srv.log_tail(10_000_000)
            if "unexpected error on" in log:
                at = log.index("unexpected error on")
                crashes.append(f"{srv.data_dir}: {log[at:at + 3000]}")
        for name in self.pg_dbs:
            drop_pg_database(name)
        assert not crashes, "the server answered 500:\n" + "\n".join(crashes)


@pytest.fixture(scope="session")
def server_pool(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerPool]:
    pool = ServerPool(tmp_path_factory.mktemp("studio"))
    yield pool
    pool.close()


@pytest.fixture(scope="session", params=["sqlite", "postgres"])
def server(request: pytest.FixtureRequest, server_pool: ServerPool) -> StudioServer:
    """A running studio server; tests using it run once on SQLite and once on PostgreSQL."""
    return server_pool.get(request.param)


@pytest.fixture(scope="session")
def sqlite_server(server_pool: ServerPool) -> StudioServer:
    return server_pool.get("sqlite")


@pytest.fixture(scope="session")
def pg_server(server_pool: ServerPool) -> StudioServer:
    return server_pool.get("postgres")


@pytest.fixture
def start_worker() -> Iterator[Callable[..., WorkerProcess]]:
    """``start_worker(server, kinds=[...], concurrency=1, name=..., token=...)``."""
    procs: list[WorkerProcess] = []

    def start(server: StudioServer, **kwargs) -> WorkerProcess:  # type: ignore[no-untyped-def]
        w = _start_worker(server, **kwargs)
        procs.append(w)
        return w

    yield start
    for w in procs:
        w.stop()
