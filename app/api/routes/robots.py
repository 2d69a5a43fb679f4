"""GET /robots: the built-in and registered robots (skills.robots.list_robots)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends
from starlette.concurrency import run_in_threadpool

from app.api.auth import Principal, require_reader

router = APIRouter(tags=["robots"])


@router.get("/robots")
async def robots(_: Principal = Depends(require_reader)) -> dict[str, Any]:
    from skills.robots import list_robots

    return {"items": await run_in_threadpool(list_robots)}
