"""Job artifacts (reports, rollouts, keypoints, plots, ...): list, metadata, file."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import FileResponse
from sqlalchemy.orm import Session

from app.api.auth import Principal, require_reader
from app.api.deps import blob_file, get_session
from app.api.schemas import MAX_ID, Cursor, IdPath, Limit
from app.services import checkpoints

router = APIRouter(tags=["artifacts"])


@router.get("/artifacts")
def list_artifacts(session: Session = Depends(get_session), limit: Limit = 50,
                   cursor: Cursor = None, job_id: int | None = Query(None, ge=1, le=MAX_ID),
                   kind: str | None = Query(None, max_length=32),
                   _: Principal = Depends(require_reader)) -> dict[str, Any]:
    rows, nxt = checkpoints.list_artifacts(session, job_id, kind, limit, cursor)
    return {"items": [checkpoints.artifact_to_dict(r) for r in rows], "next": nxt}


@router.get("/jobs/{job_id}/artifacts")
def job_artifacts(job_id: IdPath, session: Session = Depends(get_session), limit: Limit = 50,
                  cursor: Cursor = None, kind: str | None = Query(None, max_length=32),
                  _: Principal = Depends(require_reader)) -> dict[str, Any]:
    rows, nxt = checkpoints.list_artifacts(session, job_id, kind, limit, cursor)
    return {"items": [checkpoints.artifact_to_dict(r) for r in rows], "next": nxt}


@router.get("/artifacts/{artifact_id}")
def get_artifact(artifact_id: IdPath, session: Session = Depends(get_session),
                 _: Principal = Depends(require_reader)) -> dict[str, Any]:
    return checkpoints.artifact_to_dict(checkpoints.get_artifact(session, artifact_id))


@router.get("/artifacts/{artifact_id}/file")
def artifact_file(artifact_id: IdPath, request: Request,
                  session: Session = Depends(get_session),
                  _: Principal = Depends(require_reader)) -> FileResponse:
    row = checkpoints.get_artifact(session, artifact_id)
    return blob_file(request, row.blob_sha, f"artifact {artifact_id}", row.name)
