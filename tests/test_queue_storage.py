"""Storage underneath the queue: the blob store's atomic writes and the Alembic migrations
(one head; the migrated schema equals the models on SQLite and on PostgreSQL)."""

from __future__ import annotations

import hashlib
import os

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import text

from app.db import Database
from storage.blobs import BlobStore, BlobTooLarge
from storage.migrate import MIGRATIONS, alembic_config, upgrade
from storage.models import Base
from tests.helpers import (
    PG_REASON,
    create_pg_database,
    drop_pg_database,
    pg_connect,
    require_or_skip,
)


def test_blob_store_content_addressed_and_atomic(tmp_path) -> None:
    store = BlobStore(tmp_path)
    data = os.urandom(3 * 1024 * 1024 + 7)
    sha, size = store.put_stream(data[i:i + 65536] for i in range(0, len(data), 65536))
    assert sha == hashlib.sha256(data).hexdigest() and size == len(data)
    assert store.path(sha).read_bytes() == data
    assert store.put_bytes(data) == (sha, size)  # dedup
    assert b"".join(store.iter_chunks(sha)) == data
    assert store.tmp_files() == []
    with pytest.raises(BlobTooLarge):
        store.put_stream([b"x" * 1000, b"y" * 1000], limit=1500)
    assert store.tmp_files() == []
    w = store.writer()
    w.write(b"partial")
    w.abort()
    assert store.tmp_files() == []
    with pytest.raises(ValueError):
        store.path("../../etc/passwd")
    # nothing but the one blob and the tmp folder
    files = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert files == [store.path(sha)]


def _check_schema(url: str) -> None:
    db = Database(url)
    try:
        upgrade(db.engine)
        upgrade(db.engine)  # idempotent
        with db.engine.connect() as conn:
            diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
        assert diff == [], f"models and migrations differ (add an Alembic migration): {diff}"
    finally:
        db.dispose()


def test_single_migration_head() -> None:
    script = ScriptDirectory.from_config(alembic_config("sqlite://"))
    assert len(script.get_heads()) == 1, script.get_heads()
    assert (MIGRATIONS / "env.py").is_file()


def test_migrations_match_models_sqlite(tmp_path) -> None:
    _check_schema(f"sqlite:///{tmp_path / 'm.db'}")


def test_migrations_match_models_postgres() -> None:
    require_or_skip(pg_connect() is not None, PG_REASON)
    name = f"studio_mig_{os.getpid()}"
    url = create_pg_database(name)
    try:
        _check_schema(url)
    finally:
        drop_pg_database(name)


def test_postgres_pool_survives_dropped_connections(monkeypatch) -> None:
    """The pool pings a connection that sat idle: a server restart (here: every backend of the
    database terminated) costs no failed request."""
    import app.db as db_mod

    name = f"studio_pool_{os.getpid()}"
    url = create_pg_database(name)
    try:
        db = Database(url)
        with db.session(immediate=False) as s:
            assert s.execute(text("SELECT 1")).scalar() == 1
        admin = pg_connect()
        assert admin is not None
        with admin:
            killed = admin.execute(
                "SELECT count(pg_terminate_backend(pid)) FROM pg_stat_activity "
                "WHERE datname = %s AND pid <> pg_backend_pid()", (name,)).fetchone()[0]
        assert killed >= 1
        monkeypatch.setattr(db_mod, "PING_AFTER_IDLE_S", 0.0)  # as if it had been idle long
        with db.session(immediate=False) as s:
            assert s.execute(text("SELECT 2")).scalar() == 2
        db.dispose()
    finally:
        drop_pg_database(name)
