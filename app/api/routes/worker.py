"""The worker protocol (worker and admin tokens): register, claim, heartbeat, metrics,
artifact upload, latest checkpoint, finish. Workers reach the server only through these."""

from __future__ import annotations

import json
import re
import time
from typing import Any

from fastapi import APIRouter, Depends, Request
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from app.api.auth import Principal, require_worker
from app.api.deps import get_session, get_state
from app.api.schemas import (
    MAX_ID,
    WITH_BODY,
    WORKER_PROTOCOL,
    CheckpointOut,
    ClaimIn,
    ClaimOut,
    FinishIn,
    HeartbeatIn,
    HeartbeatOut,
    IdPath,
    JobOut,
    MetricsIn,
    ReleaseIn,
    StoredOut,
    UploadedArtifact,
    WorkerOut,
    WorkerRegister,
    check_json,
    problems,
)
from app.api.upload import receive_upload
from app.errors import Unprocessable
from app.services import checkpoints, demos, jobs, motions, workers
from storage import queue

router = APIRouter(prefix="/worker", tags=["worker protocol"],
                   responses=problems(*WORKER_PROTOCOL, *WITH_BODY))
ARTIFACT_KIND = re.compile(r"^[a-z][a-z0-9_]{0,31}$")
CLAIM_POLL_S = 1.0  # re-check the database this often (jobs enqueued by other servers)


@router.post("/register", status_code=201, response_model=WorkerOut)
def register(body: WorkerRegister, request: Request, session: Session = Depends(get_session),
             who: Principal = Depends(require_worker)) -> dict[str, Any]:
    resources = body.resources.model_dump() if body.resources is not None else None
    row = workers.register(session, body.name, body.hostname, body.kinds, who.token_id,
                           resources)
    return {"id": row.id, "name": row.name, "lease_s": get_state(request).settings.lease_s}


@router.post("/claim", response_model=ClaimOut, responses=problems(404))
async def claim(body: ClaimIn, request: Request,
                who: Principal = Depends(require_worker)) -> dict[str, Any]:
    """Claim the oldest queued job of ``kinds`` that the worker's registered resources can run
    (device, backend, GPU memory); waits up to ``wait_s`` (long poll)."""
    state = get_state(request)
    lease_s = state.settings.lease_s

    def try_claim() -> dict[str, Any] | None:
        with state.db.session(immediate=False) as s:
            row = workers.get_worker(s, body.worker_id, who.token_id, who.is_admin)
            stale = workers.seen_long_ago(row, lease_s)
            resources = workers.resources_of(row)
        with state.db.session() as s:
            if stale:  # a waiting claim is a sign of life too (GET /workers: alive)
                workers.mark_seen(s, body.worker_id)
            job = queue.claim(s, body.worker_id, body.kinds, lease_s, resources)
            return jobs.job_dict(s, job) if job else None

    deadline = time.monotonic() + body.wait_s
    while True:
        job = await run_in_threadpool(try_claim)
        remaining = deadline - time.monotonic()
        if job is not None or remaining <= 0 or await request.is_disconnected():
            return {"job": job, "lease_s": lease_s}
        await state.notifier.wait(min(remaining, CLAIM_POLL_S))


@router.post("/jobs/{job_id}/heartbeat", response_model=HeartbeatOut,
             responses=problems(404, 409))
def heartbeat(job_id: IdPath, body: HeartbeatIn, request: Request,
              session: Session = Depends(get_session),
              who: Principal = Depends(require_worker)) -> dict[str, Any]:
    lease_s = get_state(request).settings.lease_s
    workers.get_worker(session, body.worker_id, who.token_id, who.is_admin)
    job = workers.heartbeat(session, job_id, body.worker_id, lease_s, body.progress, body.message)
    return {"cancel": bool(job.cancel_requested), "lease_s": lease_s}


@router.post("/jobs/{job_id}/metrics", response_model=StoredOut, responses=problems(404, 409))
def post_metrics(job_id: IdPath, body: MetricsIn, session: Session = Depends(get_session),
                 who: Principal = Depends(require_worker)) -> dict[str, int]:
    workers.get_worker(session, body.worker_id, who.token_id, who.is_admin)
    workers.owned_job(session, job_id, body.worker_id)
    n = jobs.add_metrics(session, job_id, [(m.iteration, m.values) for m in body.items])
    return {"stored": n}


@router.get("/jobs/{job_id}/latest-checkpoint", response_model=CheckpointOut | None,
            responses=problems(404))
def latest_checkpoint(job_id: IdPath, session: Session = Depends(get_session),
                      _: Principal = Depends(require_worker)) -> dict[str, Any] | None:
    jobs.get_job(session, job_id)
    row = checkpoints.latest_checkpoint(session, job_id)
    return checkpoints.checkpoint_to_dict(row) if row else None


@router.post("/jobs/{job_id}/finish", response_model=JobOut, responses=problems(404, 409))
def finish(job_id: IdPath, body: FinishIn, session: Session = Depends(get_session),
           who: Principal = Depends(require_worker)) -> dict[str, Any]:
    workers.get_worker(session, body.worker_id, who.token_id, who.is_admin)
    job = workers.finish(session, job_id, body.worker_id, body.status, body.result, body.error)
    return jobs.job_dict(session, job)


@router.post("/jobs/{job_id}/release", response_model=JobOut, responses=problems(404, 409))
def release(job_id: IdPath, body: ReleaseIn, session: Session = Depends(get_session),
            who: Principal = Depends(require_worker)) -> dict[str, Any]:
    """Give a running job back to the queue now (the worker is shutting down)."""
    workers.get_worker(session, body.worker_id, who.token_id, who.is_admin)
    job = workers.release(session, job_id, body.worker_id, body.reason)
    return jobs.job_dict(session, job)


def _parse_meta(text: str | None) -> dict[str, Any]:
    if not text:
        return {}
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as exc:
        raise Unprocessable(f"meta is not valid JSON: {exc.msg}") from exc
    except ValueError as exc:  # an integer past Python's 4300-digit limit
        raise Unprocessable("meta holds an integer with too many digits") from exc
    if not isinstance(meta, dict):
        raise Unprocessable("meta must be a JSON object")
    try:
        check_json(meta)
    except ValueError as exc:
        raise Unprocessable(f"meta: {exc}") from exc
    return meta


def _int_field(fields: dict[str, str], name: str, upper: int = MAX_ID) -> int:
    raw = fields.get(name, "").strip()
    # isascii: str.isdigit() accepts '²'; the length cap keeps int() under its digit limit
    if not (raw.isascii() and raw.isdigit()) or len(raw) > 12 or not 1 <= int(raw) <= upper:
        raise Unprocessable(f"form field {name!r} must be a positive integer")
    return int(raw)


ARTIFACT_DOC = {"requestBody": {"required": True, "content": {"multipart/form-data": {
    "schema": {"type": "object", "required": ["file", "worker_id", "kind"], "properties": {
        "file": {"type": "string", "format": "binary"}, "worker_id": {"type": "integer"},
        "kind": {"type": "string", "description": "checkpoint | motion | report | ..."},
        "name": {"type": "string"}, "meta": {"type": "string", "description": "JSON object"},
    }}}}}}


@router.post("/jobs/{job_id}/artifacts", status_code=201, openapi_extra=ARTIFACT_DOC,
             response_model=UploadedArtifact, responses=problems(404, 409))
async def upload_artifact(job_id: IdPath, request: Request,
                          who: Principal = Depends(require_worker)) -> dict[str, Any]:
    """multipart: ``file``, ``worker_id``, ``kind`` (checkpoint | motion | other),
    ``name``, ``meta`` (JSON object). Checkpoints need meta.iteration; motions are validated
    as .npz Motion files and meta.demo_id links them to their demo."""
    state = get_state(request)
    upload = await receive_upload(request, state.blobs, state.settings.max_upload_bytes)
    try:
        fields = upload.fields
        worker_id = _int_field(fields, "worker_id")
        kind = fields.get("kind", "")
        if not ARTIFACT_KIND.match(kind):
            raise Unprocessable("form field 'kind' must match [a-z][a-z0-9_]{0,31}")
        name = (fields.get("name") or upload.filename or kind)[:200]
        meta = _parse_meta(fields.get("meta"))
        if kind == "checkpoint":
            it = meta.get("iteration")
            if not isinstance(it, int) or isinstance(it, bool) or not 0 <= it <= MAX_ID:
                raise Unprocessable("a checkpoint needs meta.iteration (a non-negative integer)")
        motion_data = None
        if kind == "motion":
            assert upload.writer is not None
            motion_data = await run_in_threadpool(motions.load_motion_file,
                                                  upload.writer.tmp_path)

        def store() -> dict[str, Any]:
            with state.db.session(immediate=True) as s:
                workers.get_worker(s, worker_id, who.token_id, who.is_admin)
                workers.owned_job(s, job_id, worker_id)
                demo_id = meta.get("demo_id") if kind == "motion" else None
                if demo_id is not None:
                    if not isinstance(demo_id, int) or not 1 <= demo_id <= MAX_ID:
                        raise Unprocessable("meta.demo_id must be a demo id")
                    demos.get_demo(s, demo_id)
                assert upload.writer is not None
                sha, size = upload.writer.commit()
                if kind == "checkpoint":
                    row = checkpoints.add_checkpoint(s, job_id, meta["iteration"], sha, size,
                                                     name, meta)
                    return {"kind": kind, **checkpoints.checkpoint_to_dict(row)}
                if kind == "motion":
                    report = meta.get("report") if isinstance(meta.get("report"), dict) else {}
                    row = motions.add_motion(s, state.blobs, motion_data, name=name,
                                             demo_id=demo_id, job_id=job_id, report=report,
                                             sha_size=(sha, size))
                    return {"kind": kind, **motions.motion_to_dict(row)}
                row = checkpoints.add_artifact(s, job_id, kind, name, sha, size, meta)
                return {**checkpoints.artifact_to_dict(row)}

        out = await run_in_threadpool(store)
    finally:
        upload.abort()  # no-op after commit
    return out
