"""Checkpoints of train jobs: list per job, metadata, file."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, Request
from fastapi.responses import FileResponse
from sqlalchemy.orm import Session

from app.api.auth import Principal, require_reader
from app.api.deps import blob_file, get_session
from app.api.schemas import Cursor, IdPath, Limit
from app.services import checkpoints

router = APIRouter(tags=["checkpoints"])


@router.get("/jobs/{job_id}/checkpoints")
def job_checkpoints(job_id: IdPath, session: Session = Depends(get_session),
                    limit: Limit = 200, cursor: Cursor = None,
                    _: Principal = Depends(require_reader)) -> dict[str, Any]:
    rows, nxt = checkpoints.list_checkpoints(session, job_id, limit, cursor)
    return {"items": [checkpoints.checkpoint_to_dict(r) for r in rows], "next": nxt}


@router.get("/checkpoints/{checkpoint_id}")
def get_checkpoint(checkpoint_id: IdPath, session: Session = Depends(get_session),
                   _: Principal = Depends(require_reader)) -> dict[str, Any]:
    return checkpoints.checkpoint_to_dict(checkpoints.get_checkpoint(session, checkpoint_id))


@router.get("/checkpoints/{checkpoint_id}/file")
def checkpoint_file(checkpoint_id: IdPath, request: Request,
                    session: Session = Depends(get_session),
                    _: Principal = Depends(require_reader)) -> FileResponse:
    row = checkpoints.get_checkpoint(session, checkpoint_id)
    return blob_file(request, row.blob_sha, f"checkpoint {checkpoint_id}",
                     row.name or f"checkpoint-{checkpoint_id}.pt")
