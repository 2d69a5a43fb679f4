"""GET /robots: the built-in and registered robots (skills.robots.list_robots)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from starlette.concurrency import run_in_threadpool

from app.api.auth import ReaderDep
from app.api.schemas import AUTHED, RobotList, problems

router = APIRouter(tags=["robots"], responses=problems(*AUTHED))


@router.get("/robots", response_model=RobotList)
async def robots(_: ReaderDep) -> dict[str, Any]:
    from skills.robots import list_robots

    return {"items": await run_in_threadpool(list_robots)}
