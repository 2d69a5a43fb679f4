"""Job artifacts (reports, rollouts, keypoints, plots, ...): list, metadata, file."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Query, Request
from fastapi.responses import FileResponse

from app.api.auth import ReaderDep
from app.api.deps import SessionDep, blob_file
from app.api.schemas import (
    AUTHED,
    MAX_ID,
    NO_NUL,
    ArtifactOut,
    ArtifactPage,
    Cursor,
    IdPath,
    Limit,
    problems,
)
from app.services import checkpoints

router = APIRouter(tags=["artifacts"], responses=problems(*AUTHED))
ArtifactKind = Query(None, max_length=32, pattern=NO_NUL)


@router.get("/artifacts", response_model=ArtifactPage, responses=problems(404))
def list_artifacts(session: SessionDep, _: ReaderDep, limit: Limit = 50, cursor: Cursor = None,
                   job_id: int | None = Query(None, ge=1, le=MAX_ID),
                   kind: str | None = ArtifactKind) -> dict[str, Any]:
    rows, nxt = checkpoints.list_artifacts(session, job_id, kind, limit, cursor)
    return {"items": [checkpoints.artifact_to_dict(r) for r in rows], "next": nxt}


@router.get("/jobs/{job_id}/artifacts", response_model=ArtifactPage, responses=problems(404))
def job_artifacts(job_id: IdPath, session: SessionDep, _: ReaderDep, limit: Limit = 50,
                  cursor: Cursor = None, kind: str | None = ArtifactKind) -> dict[str, Any]:
    rows, nxt = checkpoints.list_artifacts(session, job_id, kind, limit, cursor)
    return {"items": [checkpoints.artifact_to_dict(r) for r in rows], "next": nxt}


@router.get("/artifacts/{artifact_id}", response_model=ArtifactOut, responses=problems(404))
def get_artifact(artifact_id: IdPath, session: SessionDep, _: ReaderDep) -> dict[str, Any]:
    return checkpoints.artifact_to_dict(checkpoints.get_artifact(session, artifact_id))


FILE = {200: {"content": {"application/octet-stream": {"schema": {
    "type": "string", "format": "binary"}}}, "description": "the file"}}


@router.get("/artifacts/{artifact_id}/file", response_class=FileResponse,
            responses={**FILE, **problems(404)})
def artifact_file(artifact_id: IdPath, request: Request, session: SessionDep,
                  _: ReaderDep) -> FileResponse:
    row = checkpoints.get_artifact(session, artifact_id)
    return blob_file(request, row.blob_sha, f"artifact {artifact_id}", row.name)
