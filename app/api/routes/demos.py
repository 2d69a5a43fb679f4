"""Demos: upload (video or motion file), list, read, frames, original file, reconstruct."""

from __future__ import annotations

import shutil
from functools import lru_cache
from pathlib import Path as FsPath
from typing import Any, Literal

from fastapi import APIRouter, Query, Request
from fastapi.responses import FileResponse, Response
from starlette.concurrency import run_in_threadpool

from app.api.auth import CoachDep, ReaderDep
from app.api.deps import SessionDep, StateDep, blob_file, get_state
from app.api.routes.artifacts import FILE
from app.api.schemas import (
    AUTHED,
    WITH_BODY,
    Cursor,
    DemoOut,
    DemoPage,
    IdPath,
    JobOut,
    JsonDict,
    Limit,
    problems,
)
from app.api.upload import receive_upload
from app.errors import Conflict, NotFound, Unprocessable
from app.services import demos, jobs, motions
from storage.models import Demo

router = APIRouter(tags=["demos"], responses=problems(*AUTHED))
NAME_MAX = 200


UPLOAD_DOC = {"requestBody": {"required": True, "content": {"multipart/form-data": {"schema": {
    "type": "object", "required": ["file"], "properties": {
        "file": {"type": "string", "format": "binary"},
        "name": {"type": "string"}, "robot": {"type": "string"},
        "fps": {"type": "number"},
        "format": {"type": "string", "enum": ["g1_csv", "ballplay_pt", "npz"],
                   "description": "absent for a video"}}}}}}}


@router.post("/demos", status_code=201, openapi_extra=UPLOAD_DOC, response_model=DemoOut,
             responses=problems(*WITH_BODY))
async def upload_demo(request: Request, who: CoachDep) -> dict[str, Any]:
    """multipart: ``file``, ``name``, ``robot``, ``fps``, ``format`` (g1_csv | ballplay_pt |
    npz for a motion file; absent for a video)."""
    state = get_state(request)
    upload = await receive_upload(request, state.blobs, state.settings.max_upload_bytes)
    frames_tmp: FsPath | None = None
    try:
        f = upload.fields
        unknown = sorted(set(f) - {"name", "robot", "fps", "format"})
        if unknown:
            raise Unprocessable(f"unknown form fields: {', '.join(unknown)}")
        name = (f.get("name") or upload.filename or "demo").strip()[:NAME_MAX] or "demo"
        robot = (f.get("robot") or "").strip() or None
        if robot is not None and len(robot) > 100:
            raise Unprocessable("robot name is too long")
        fps = demos.parse_fps(f.get("fps"))
        fmt = (f.get("format") or "").strip() or None
        assert upload.writer is not None
        tmp_path = upload.writer.tmp_path
        if fmt is not None:
            imported = await run_in_threadpool(demos.import_motion, tmp_path, fmt, robot, fps,
                                               upload.filename)
            info: dict[str, Any] = {}
        else:
            info, frames_tmp = await run_in_threadpool(
                demos.probe_and_cache_frames, tmp_path, state.settings.frames_dir,
                state.settings.max_video_s, upload.filename)
            imported = None

        def store() -> dict[str, Any]:
            with state.db.session(immediate=True) as s:
                sha, size = upload.writer.commit()
                if imported is not None:
                    m = imported.motion
                    row = Demo(name=name, kind="motion", status="ready", format=fmt,
                               robot=m.robot, filename=upload.filename, blob_sha=sha,
                               blob_size=size, fps=float(m.fps), frame_count=m.num_frames,
                               duration_s=m.duration_s, meta={"import_report": imported.report})
                    row.created_by = who.token_id
                    s.add(row)
                    s.flush()
                    motions.add_motion(s, state.blobs, m, name=name, demo_id=row.id,
                                       report=imported.report)
                else:
                    row = Demo(name=name, kind="video", status="ready", robot=robot,
                               filename=upload.filename, blob_sha=sha, blob_size=size,
                               fps=info["fps"], frame_count=info["frame_count"],
                               width=info["width"], height=info["height"],
                               duration_s=info["duration_s"], codec=info["codec"], meta={})
                    row.created_by = who.token_id
                    s.add(row)
                    s.flush()
                    assert frames_tmp is not None
                    frames_tmp.replace(demos.frames_dir(state.settings.frames_dir, row.id))
                s.flush()
                return demos.demo_to_dict(row)

        out = await run_in_threadpool(store)
        frames_tmp = None
    finally:
        upload.abort()
        if frames_tmp is not None:
            shutil.rmtree(frames_tmp, ignore_errors=True)
    return out


@router.get("/demos", response_model=DemoPage)
def list_demos(session: SessionDep, _: ReaderDep, limit: Limit = 50, cursor: Cursor = None,
               kind: Literal["video", "motion"] | None = Query(None)) -> dict[str, Any]:
    rows, nxt = demos.list_demos(session, limit, cursor, kind)
    return {"items": [demos.demo_to_dict(r) for r in rows], "next": nxt}


@router.get("/demos/{demo_id}", response_model=DemoOut, responses=problems(404))
def get_demo(demo_id: IdPath, session: SessionDep, _: ReaderDep) -> dict[str, Any]:
    return demos.demo_to_dict(demos.get_demo(session, demo_id))


@router.delete("/demos/{demo_id}", status_code=204, response_class=Response,
               responses=problems(404, 409))
def delete_demo(demo_id: IdPath, state: StateDep, session: SessionDep, _: CoachDep) -> Response:
    demos.delete_demo(session, demo_id, state.settings.frames_dir)
    _frame_store.cache_clear()
    return Response(status_code=204)


@router.get("/demos/{demo_id}/file", response_class=FileResponse,
            responses={**FILE, **problems(404)})
def demo_file(demo_id: IdPath, request: Request, session: SessionDep,
              _: ReaderDep) -> FileResponse:
    row = demos.get_demo(session, demo_id)
    return blob_file(request, row.blob_sha, f"demo {demo_id}", row.filename or f"demo-{demo_id}")


@lru_cache(maxsize=32)
def _frame_store(path: str, sha: str):  # type: ignore[no-untyped-def]
    from skills.video import FrameStore

    return FrameStore(FsPath(path))


JPEG = {200: {"content": {"image/jpeg": {"schema": {"type": "string", "format": "binary"}}},
              "description": "the frame as a JPEG"}}


@router.get("/demos/{demo_id}/frames/{index}", response_class=Response,
            responses={**JPEG, **problems(404, 409)})
def demo_frame(demo_id: IdPath, index: int, state: StateDep,
               session: SessionDep, _: ReaderDep,
               width: int | None = Query(None, ge=1, le=8192)) -> Response:
    row = demos.get_demo(session, demo_id)
    if row.kind != "video":
        raise Conflict(f"demo {demo_id} is a motion file, it has no video frames")
    if not 0 <= index < (row.frame_count or 0):
        raise NotFound(f"frame {index} is out of range (0..{(row.frame_count or 0) - 1})")
    folder = demos.frames_dir(state.settings.frames_dir, demo_id)
    try:
        store = _frame_store(str(folder), row.blob_sha)
        data = store.jpeg(index, width)
    except FileNotFoundError as exc:
        raise NotFound(f"the frame cache of demo {demo_id} is missing") from exc
    except IndexError as exc:
        raise NotFound(str(exc)) from exc
    return Response(data, media_type="image/jpeg",
                    headers={"Cache-Control": "private, max-age=3600"})


@router.post("/demos/{demo_id}/reconstruct", status_code=202, response_model=JobOut,
             responses=problems(*WITH_BODY, 404, 409, 429))
def reconstruct(demo_id: IdPath, body: JsonDict, state: StateDep, session: SessionDep,
                who: CoachDep) -> dict[str, Any]:
    """Start a ``reconstruct`` job (video -> keypoints -> motion) for a video demo."""
    row = demos.get_demo(session, demo_id)
    if row.kind != "video":
        raise Conflict(f"demo {demo_id} is a motion file; only videos are reconstructed")
    if "demo_id" in body and body["demo_id"] != demo_id:
        raise Unprocessable("demo_id in the body differs from the path")
    config = {**body, "demo_id": demo_id}
    job = jobs.create_job(session, state.job_kinds, "reconstruct", [], config,
                          state.settings.max_attempts, who.token_id)
    out = jobs.job_dict(session, job)
    session.commit()
    state.notifier.notify()
    return out


