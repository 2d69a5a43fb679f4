"""GET /workers: the registered workers and what each is running (coach/admin)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends
from sqlalchemy.orm import Session

from app.api.auth import Principal, require_coach
from app.api.deps import get_session
from app.api.schemas import Cursor, Limit
from app.services import workers

router = APIRouter(tags=["workers"])


@router.get("/workers")
def list_workers(session: Session = Depends(get_session), limit: Limit = 50,
                 cursor: Cursor = None, _: Principal = Depends(require_coach)
                 ) -> dict[str, Any]:
    """Registered workers, newest first, with the ids of the jobs each is running."""
    rows, nxt = workers.list_workers(session, limit, cursor)
    return {"items": [workers.worker_to_dict(r, workers.running_jobs(session, r.id))
                      for r in rows], "next": nxt}
