"""Motions: metadata, list, and the .npz file (streamed)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import FileResponse
from sqlalchemy.orm import Session

from app.api.auth import Principal, require_reader
from app.api.deps import blob_file, get_session
from app.api.schemas import Cursor, IdPath, Limit
from app.services import motions

router = APIRouter(tags=["motions"])


@router.get("/motions")
def list_motions(session: Session = Depends(get_session), limit: Limit = 50,
                 cursor: Cursor = None, robot: str | None = Query(None, max_length=100),
                 _: Principal = Depends(require_reader)) -> dict[str, Any]:
    rows, nxt = motions.list_motions(session, limit, cursor, robot)
    return {"items": [motions.motion_to_dict(r) for r in rows], "next": nxt}


@router.get("/motions/{motion_id}")
def get_motion(motion_id: IdPath, session: Session = Depends(get_session),
               _: Principal = Depends(require_reader)) -> dict[str, Any]:
    return motions.motion_to_dict(motions.get_motion(session, motion_id))


@router.get("/motions/{motion_id}/file")
def motion_file(motion_id: IdPath, request: Request, session: Session = Depends(get_session),
                _: Principal = Depends(require_reader)) -> FileResponse:
    row = motions.get_motion(session, motion_id)
    return blob_file(request, row.blob_sha, f"motion {motion_id}", f"motion-{motion_id}.npz")
