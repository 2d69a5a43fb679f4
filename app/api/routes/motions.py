"""Motions: metadata, list, and the .npz file (streamed)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import FileResponse

from app.api.auth import ReaderDep
from app.api.deps import SessionDep, blob_file
from app.api.routes.artifacts import FILE
from app.api.schemas import (
    AUTHED,
    Cursor,
    IdPath,
    Limit,
    MotionOut,
    MotionPage,
    problems,
    text_query,
)
from app.services import motions

router = APIRouter(tags=["motions"], responses=problems(*AUTHED))


@router.get("/motions", response_model=MotionPage)
def list_motions(session: SessionDep, _: ReaderDep, limit: Limit = 50, cursor: Cursor = None,
                 robot: str | None = text_query(100)) -> dict[str, Any]:
    rows, nxt = motions.list_motions(session, limit, cursor, robot)
    return {"items": [motions.motion_to_dict(r) for r in rows], "next": nxt}


@router.get("/motions/{motion_id}", response_model=MotionOut, responses=problems(404))
def get_motion(motion_id: IdPath, session: SessionDep, _: ReaderDep) -> dict[str, Any]:
    return motions.motion_to_dict(motions.get_motion(session, motion_id))


@router.get("/motions/{motion_id}/file", response_class=FileResponse,
            responses={**FILE, **problems(404)})
def motion_file(motion_id: IdPath, request: Request, session: SessionDep,
                _: ReaderDep) -> FileResponse:
    row = motions.get_motion(session, motion_id)
    return blob_file(request, row.blob_sha, f"motion {motion_id}", f"motion-{motion_id}.npz")
