"""Motions: metadata, list, the .npz file (streamed), and mending one into a new motion."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request, Response
from fastapi.responses import FileResponse

from app.api.auth import CoachDep, ReaderDep
from app.api.deps import SessionDep, StateDep, blob_file
from app.api.routes.artifacts import FILE
from app.api.schemas import (
    AUTHED,
    WITH_BODY,
    Cursor,
    IdPath,
    Limit,
    MendIn,
    MendOut,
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


@router.post("/motions/{motion_id}/mend", status_code=201, response_model=MendOut,
             summary="Trim, smooth or re-solve a frame range into a new motion",
             responses=problems(*WITH_BODY, 404))
def mend_motion(motion_id: IdPath, body: MendIn, request: Request, response: Response,
                state: StateDep, session: SessionDep, _: CoachDep) -> dict[str, Any]:
    out = motions.mend_motion(session, state.blobs, motion_id, body.model_dump(),
                              read_session=lambda: state.db.session(immediate=False))
    session.commit()  # visible to the next request before this response is sent
    response.headers["Location"] = f"{request.url.path.rsplit('/', 2)[0]}/{out['id']}"
    return out
