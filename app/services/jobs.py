"""Jobs: create (validated by their job kind), read, list, cancel, metrics."""

from __future__ import annotations

import math
from datetime import timedelta
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.api.schemas import JobOut
from app.errors import Conflict, NotFound, TooManyRequests, Unprocessable
from app.jobkinds import JobKind
from storage import queue
from storage.models import FINAL_STATES, Job, JobMetric, Worker, utcnow

from .pagination import page


def get_job(session: Session, job_id: int) -> Job:
    job = session.get(Job, job_id)
    if job is None:
        raise NotFound(f"job {job_id} not found")
    return job


def job_to_dict(job: Job, worker_name: str | None = None,
                waiting_reason: str | None = None) -> dict[str, Any]:
    """``worker``: the worker's name, or its id when the name is not known."""
    out = JobOut.model_validate(job).model_dump()
    if worker_name is not None:
        out["worker"] = worker_name
    out["waiting_reason"] = waiting_reason
    return out


LIVE_KEY = "studio.live_workers"


def live_workers(session: Session, lease_s: float | None = None) -> list[queue.LiveWorker]:
    """Workers seen within the lease (as GET /workers' ``alive``), read once per session: a
    page of queued jobs costs one query, not one per job."""
    cached = session.info.get(LIVE_KEY)
    if cached is not None:
        return cached
    if lease_s is None:
        from app.settings import get_settings

        lease_s = get_settings().lease_s
    since = utcnow() - timedelta(seconds=lease_s)
    rows = session.execute(select(Worker.name, Worker.kinds, Worker.resources).where(
        Worker.last_seen_at >= since)).all()
    live = [queue.LiveWorker(name, tuple(kinds or ()), queue.Resources.from_json(res))
            for name, kinds, res in rows]
    session.info[LIVE_KEY] = live
    return live


def waiting_reason(session: Session, job: Job) -> str | None:
    """Why no live worker can run this queued job (None: one can, or it is not queued)."""
    if job.status != "queued":
        return None
    return queue.waiting_reason(job.kind, queue.needs_of(job), live_workers(session))


def job_dict(session: Session, job: Job) -> dict[str, Any]:
    name = None
    if job.worker_id is not None:
        w = session.get(Worker, job.worker_id)
        name = w.name if w else None
    return job_to_dict(job, name, waiting_reason(session, job))


QUEUE_RETRY_AFTER_S = 30


def check_queued_limit(session: Session, created_by: int, limit: int | None = None) -> None:
    """429 when the token already has ``limit`` jobs waiting (STUDIO_MAX_QUEUED_JOBS): one
    script cannot fill the queue ahead of everyone else."""
    if limit is None:
        from app.settings import get_settings

        limit = get_settings().max_queued_jobs
    queued = session.execute(select(func.count()).select_from(Job).where(
        Job.created_by == created_by, Job.status == "queued")).scalar_one()
    if queued >= limit:
        raise TooManyRequests(
            f"queued-job limit reached: this token has {queued} jobs waiting, at most {limit} "
            "(STUDIO_MAX_QUEUED_JOBS); retry when some have started or cancel some",
            retry_after_s=QUEUE_RETRY_AFTER_S, limit="max_queued_jobs")


def create_job(session: Session, kinds: dict[str, JobKind], kind: str, skill_ids: list[int],
               config: dict[str, Any], max_attempts: int, created_by: int | None = None) -> Job:
    """Validate ``config`` with the kind's Config model and enqueue the job (429 past the
    creating token's queued-job limit)."""
    if created_by is not None:
        check_queued_limit(session, created_by)
    jk = kinds.get(kind)
    if jk is None:
        known = ", ".join(sorted(kinds)) or "none installed"
        raise Unprocessable(f"unknown job kind {kind!r} (known: {known})")
    normalised = jk.validate(session, list(skill_ids), config)
    try:
        needs = jk.needs(normalised)
    except ValueError as exc:
        raise Unprocessable(f"invalid config for job kind {kind!r}: {exc}") from exc
    return queue.enqueue(session, kind, normalised, skill_ids, max_attempts, created_by, needs)


def list_jobs(session: Session, limit: int, cursor: str | None, status: str | None = None,
              kind: str | None = None) -> tuple[list[Job], str | None]:
    stmt = select(Job)
    if status:
        stmt = stmt.where(Job.status == status)
    if kind:
        stmt = stmt.where(Job.kind == kind)
    return page(session, stmt, Job.id, limit, cursor)


def cancel_job(session: Session, job_id: int) -> Job:
    try:
        return queue.cancel(session, job_id)
    except queue.JobNotFound as exc:
        raise NotFound(str(exc)) from exc
    except queue.JobConflict as exc:
        raise Conflict(str(exc)) from exc


def is_final(job: Job) -> bool:
    return job.status in FINAL_STATES


def list_metrics(session: Session, job_id: int, after: int | None = None,
                 limit: int = 1000) -> list[dict[str, Any]]:
    get_job(session, job_id)
    stmt = select(JobMetric).where(JobMetric.job_id == job_id)
    if after is not None:
        stmt = stmt.where(JobMetric.iteration > after)
    rows = session.execute(stmt.order_by(JobMetric.iteration).limit(limit)).scalars()
    return [{"iteration": r.iteration, "values": r.values} for r in rows]


def add_metrics(session: Session, job_id: int, items: list[tuple[int, dict[str, float]]]) -> int:
    """Store (iteration, values) rows; a repeated iteration (after a resume) replaces the old."""
    for iteration, values in items:
        for k, v in values.items():
            if not isinstance(v, int | float) or not math.isfinite(v):
                raise Unprocessable(f"metric {k!r} at iteration {iteration} is not finite")
        existing = session.execute(select(JobMetric).where(
            JobMetric.job_id == job_id, JobMetric.iteration == iteration)).scalar_one_or_none()
        if existing is not None:
            existing.values = dict(values)
        else:
            session.add(JobMetric(job_id=job_id, iteration=iteration, values=dict(values)))
    session.flush()
    return len(items)
