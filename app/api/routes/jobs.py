"""Jobs: create (202), list, read, cancel, metrics and server-sent events."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator
from typing import Any

from fastapi import APIRouter, Query, Request
from fastapi.responses import JSONResponse, Response, StreamingResponse
from starlette.concurrency import run_in_threadpool

from app.api.auth import CoachDep, ReaderDep
from app.api.deps import SessionDep, StateDep, get_state
from app.api.schemas import (
    AUTHED,
    MAX_ID,
    WITH_BODY,
    Cursor,
    IdPath,
    JobCreate,
    JobOut,
    JobPage,
    Limit,
    MetricsPage,
    problems,
    text_query,
)
from app.services import jobs

router = APIRouter(tags=["jobs"], responses=problems(*AUTHED))
SSE_POLL_S = 0.5
SSE_KEEPALIVE_S = 15.0


@router.post("/jobs", status_code=202, response_model=JobOut,
             responses=problems(*WITH_BODY, 429))
def create_job(body: JobCreate, state: StateDep, session: SessionDep,
               who: CoachDep) -> dict[str, Any]:
    job = jobs.create_job(session, state.job_kinds, body.kind, body.skill_ids, body.config,
                          body.max_attempts or state.settings.max_attempts, who.token_id)
    out = jobs.job_dict(session, job)
    session.commit()
    state.notifier.notify()
    return out


@router.get("/jobs", response_model=JobPage)
def list_jobs(session: SessionDep, _: ReaderDep, limit: Limit = 50, cursor: Cursor = None,
              status: str | None = text_query(16, "queued | running | succeeded | failed | "
                                                  "cancelled"),
              kind: str | None = text_query(64)) -> dict[str, Any]:
    rows, nxt = jobs.list_jobs(session, limit, cursor, status, kind)
    return {"items": [jobs.job_dict(session, j) for j in rows], "next": nxt}


@router.get("/jobs/{job_id}", response_model=JobOut, responses=problems(404))
async def get_job(job_id: IdPath, request: Request, _: ReaderDep) -> Response:
    """The hot path of every poller: one thread hop, one read transaction, no re-validation
    of the answer."""
    state = get_state(request)

    def read() -> dict[str, Any]:
        with state.db.session(immediate=False) as s:
            return jobs.job_dict(s, jobs.get_job(s, job_id))

    return JSONResponse(await run_in_threadpool(read))


@router.post("/jobs/{job_id}/cancel", response_model=JobOut, responses=problems(404, 409))
def cancel_job(job_id: IdPath, session: SessionDep, _: CoachDep) -> dict[str, Any]:
    return jobs.job_dict(session, jobs.cancel_job(session, job_id))


@router.get("/jobs/{job_id}/metrics", response_model=MetricsPage, responses=problems(404))
def get_metrics(job_id: IdPath, session: SessionDep, _: ReaderDep,
                after: int | None = Query(None, ge=-1, le=MAX_ID),
                limit: int = Query(1000, ge=1, le=10_000)) -> dict[str, Any]:
    return {"items": jobs.list_metrics(session, job_id, after, limit)}


def _sse(event: str, data: Any) -> bytes:
    return f"event: {event}\ndata: {json.dumps(data, separators=(',', ':'))}\n\n".encode()


SSE_EVENT = {"type": "object", "required": ["event", "data"], "properties": {
    "event": {"type": "string", "enum": ["status", "metrics", "end"]},
    "data": {"type": "string", "contentMediaType": "application/json",
             "description": "status: a Job; metrics: a list of MetricOut; end: {status}"}}}
SSE = {200: {"content": {"text/event-stream": {"schema": SSE_EVENT}},
             "description": "server-sent events, one JSON document each"}}


@router.get("/jobs/{job_id}/events", response_class=StreamingResponse,
            responses={**SSE, **problems(404)})
async def job_events(job_id: IdPath, request: Request, _: ReaderDep) -> StreamingResponse:
    """Server-sent events: ``status`` on every change, ``metrics`` as they arrive; the
    stream ends after the job reaches a final state (``end``), or after STUDIO_SSE_MAX_S
    (a client reconnects and gets the current status first)."""
    state = get_state(request)
    closes_at = time.monotonic() + state.settings.sse_max_s

    def snapshot(after: int) -> tuple[dict[str, Any], list[dict[str, Any]]]:
        with state.db.session(immediate=False) as s:
            job = jobs.get_job(s, job_id)
            return jobs.job_dict(s, job), jobs.list_metrics(s, job_id, after)

    first = await run_in_threadpool(snapshot, -1)  # 404 before the stream starts

    async def stream() -> AsyncIterator[bytes]:
        last_status: tuple[Any, ...] | None = None
        last_iter, idle = -1, 0.0
        data = first
        while True:
            job, metrics = data
            key = (job["status"], job["progress"], job["attempts"], job["message"])
            if key != last_status:
                last_status = key
                yield _sse("status", job)
                idle = 0.0
            if metrics:
                last_iter = metrics[-1]["iteration"]
                yield _sse("metrics", metrics)
                idle = 0.0
            if job["status"] in ("succeeded", "failed", "cancelled"):
                yield _sse("end", {"status": job["status"]})
                return
            if await request.is_disconnected() or time.monotonic() > closes_at:
                return
            await asyncio.sleep(SSE_POLL_S)
            idle += SSE_POLL_S
            if idle >= SSE_KEEPALIVE_S:
                idle = 0.0
                yield b": keep-alive\n\n"
            data = await run_in_threadpool(snapshot, last_iter)

    return StreamingResponse(stream(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})
