"""Per-request access to the app's shared state: settings, database session, blob store."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Annotated, Any

from fastapi import Depends, Request
from fastapi.responses import FileResponse
from sqlalchemy.orm import Session

from app.db import Database
from app.settings import Settings
from storage.blobs import BlobStore

if TYPE_CHECKING:
    from app.api.notify import Notifier


@dataclass
class AppState:
    """What create_app() builds once and every route shares."""

    settings: Settings
    db: Database
    blobs: BlobStore
    job_kinds: dict[str, Any]
    notifier: Notifier  # fired when a job is enqueued (wakes long-polling claims)
    extras: dict[str, Any] = field(default_factory=dict)


def get_state(request: Request) -> AppState:
    return request.app.state.studio


def blob_file(request: Request, sha: str, what: str, filename: str) -> FileResponse:
    """Stream a stored blob as a download; 404 naming ``what`` when the store lost the file.
    The name goes out as a base name in a quoted Content-Disposition (app/services/filenames)."""
    from app.errors import NotFound
    from app.services.filenames import content_disposition

    path = get_state(request).blobs.path(sha)
    if not path.is_file():
        raise NotFound(f"the file of {what} is missing from the blob store")
    return FileResponse(path, media_type="application/octet-stream",
                        headers={"Content-Disposition": content_disposition(filename)})


READ_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


def _open_session(request: Request) -> Iterator[Session]:
    """A session committed when the route returns normally, rolled back on error.

    Writing requests get ``BEGIN IMMEDIATE`` on SQLite: a deferred transaction that starts as
    a read and then writes fails at once with "database is locked" when another writer
    committed meanwhile (WAL snapshot rule), whereas IMMEDIATE waits on the busy timeout.
    """
    immediate = request.method not in READ_METHODS
    with get_state(request).db.session(immediate=immediate) as session:
        yield session


async def get_session(session: Session = Depends(_open_session, scope="function")) -> Session:
    """The request's session (``Depends(get_session)``).

    Scope "function": the commit runs when the route returns, before the response is sent,
    so a client never reads ahead of the write and a failed commit becomes the answer
    (FastAPI's default for ``yield`` dependencies closes them after the response).
    """
    return session


async def _state(request: Request) -> AppState:
    return request.app.state.studio  # async: no thread hop for a dependency this small


# dependency aliases: ``def route(session: SessionDep, state: StateDep)``
SessionDep = Annotated[Session, Depends(get_session)]
StateDep = Annotated[AppState, Depends(_state)]
