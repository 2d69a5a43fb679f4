"""GET /health: liveness plus a database round trip (no auth)."""

from __future__ import annotations

from fastapi import APIRouter, Request
from sqlalchemy import text

from app.api.deps import get_state
from app.api.schemas import Health

router = APIRouter(tags=["health"])


@router.get("/health", response_model=Health)
def health(request: Request) -> dict[str, str]:
    state = get_state(request)
    database = state.db.dialect
    try:
        with state.db.session(immediate=False) as s:
            s.execute(text("SELECT 1"))
        status = "ok"
    except Exception:
        status = "degraded"
        database = f"{database} (unreachable)"
    from app.main import VERSION

    return {"status": status, "version": VERSION, "database": database}
