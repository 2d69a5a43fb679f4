"""Checkpoints of train jobs: list per job, metadata, file."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import FileResponse

from app.api.auth import ReaderDep
from app.api.deps import SessionDep, StateDep, blob_file
from app.api.routes.artifacts import FILE
from app.api.schemas import AUTHED, CheckpointOut, CheckpointPage, Cursor, IdPath, Limit, problems
from app.services import checkpoints

router = APIRouter(tags=["checkpoints"], responses=problems(*AUTHED))


@router.get("/jobs/{job_id}/checkpoints", response_model=CheckpointPage, responses=problems(404))
def job_checkpoints(job_id: IdPath, session: SessionDep, _: ReaderDep, limit: Limit = 200,
                    cursor: Cursor = None) -> dict[str, Any]:
    rows, nxt = checkpoints.list_checkpoints(session, job_id, limit, cursor)
    return {"items": [checkpoints.checkpoint_to_dict(r) for r in rows], "next": nxt}


@router.get("/jobs/{job_id}/checkpoints/best", response_model=CheckpointOut,
            responses=problems(404))
def best_checkpoint(job_id: IdPath, session: SessionDep, _: ReaderDep) -> dict[str, Any]:
    """The job's checkpoint with the best deterministic probe: the object rule's rate where
    the skills have one, then SR, fewer falls, a smaller target error, the later iteration."""
    return checkpoints.checkpoint_to_dict(checkpoints.best_checkpoint(session, job_id))


@router.get("/checkpoints/{checkpoint_id}", response_model=CheckpointOut,
            responses=problems(404))
def get_checkpoint(checkpoint_id: IdPath, session: SessionDep, _: ReaderDep) -> dict[str, Any]:
    return checkpoints.checkpoint_to_dict(checkpoints.get_checkpoint(session, checkpoint_id))


@router.get("/checkpoints/{checkpoint_id}/file", response_class=FileResponse,
            responses={**FILE, **problems(404)})
def checkpoint_file(checkpoint_id: IdPath, request: Request, session: SessionDep,
                    _: ReaderDep) -> FileResponse:
    row = checkpoints.get_checkpoint(session, checkpoint_id)
    return blob_file(request, row.blob_sha, f"checkpoint {checkpoint_id}",
                     row.name or f"checkpoint-{checkpoint_id}.pt")


@router.get("/checkpoints/{checkpoint_id}/onnx", response_class=FileResponse,
            summary="The checkpoint's policy as ONNX, with deployment metadata",
            responses={**FILE, **problems(404, 422)})
def checkpoint_onnx(checkpoint_id: IdPath, request: Request, state: StateDep,
                    _: ReaderDep) -> FileResponse:
    """Exported on the first request and kept as an ``onnx`` artifact (later ones reuse it);
    the file's ``metadata_props`` describe joints, gains, actions, observations and skills."""
    sha, name = checkpoints.onnx_export(state.db.session, state.blobs, checkpoint_id)
    return blob_file(request, sha, f"checkpoint {checkpoint_id}'s ONNX export", name)
