"""GET /workers: the registered workers and what each is running (coach/admin)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, Request
from sqlalchemy.orm import Session

from app.api.auth import Principal, require_coach
from app.api.deps import get_session, get_state
from app.api.schemas import AUTHED, Cursor, Limit, WorkerPage, problems
from app.services import workers

router = APIRouter(tags=["workers"], responses=problems(*AUTHED))


@router.get("/workers", response_model=WorkerPage)
def list_workers(request: Request, session: Session = Depends(get_session),
                 limit: Limit = 50, cursor: Cursor = None,
                 _: Principal = Depends(require_coach)) -> dict[str, Any]:
    """Registered workers with the ids of the jobs each is running and its liveness:
    ``last_seen_at``, ``seconds_since_seen`` and ``alive`` (seen within STUDIO_LEASE_S)."""
    lease_s = get_state(request).settings.lease_s
    rows, nxt = workers.list_workers(session, limit, cursor)
    return {"items": [workers.worker_to_dict(r, workers.running_jobs(session, r.id), lease_s)
                      for r in rows], "next": nxt}
