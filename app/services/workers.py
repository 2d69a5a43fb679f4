"""Worker registration, liveness, and the worker side of the queue (claim/heartbeat/finish).

Liveness comes from ``Worker.last_seen_at``: registration, every job heartbeat (each lease/3
seconds) and a waiting claim (refreshed each lease/3 seconds while it long-polls) renew it. A
worker not seen for a whole lease (STUDIO_LEASE_S) is reported dead: by then the leases of its
jobs have run out too.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import update
from sqlalchemy.orm import Session

from app.api.schemas import WorkerInfo
from app.errors import Conflict, Forbidden, NotFound, Unprocessable
from storage import queue
from storage.models import Job, Worker, utcnow


def register(session: Session, name: str, hostname: str | None, kinds: list[str],
             token_id: int | None, resources: dict[str, Any] | None = None) -> Worker:
    """``resources``: what the worker can run (cpus, gpus, backends); None, from a worker of
    before scheduling by resources, stays null and is read as cpu-only "mujoco"."""
    row = Worker(name=name, hostname=hostname, kinds=list(kinds), token_id=token_id,
                 resources=resources, last_seen_at=utcnow())
    session.add(row)
    session.flush()
    return row


def list_workers(session: Session, limit: int, cursor: str | None
                 ) -> tuple[list[Worker], str | None]:
    from sqlalchemy import select

    from .pagination import page

    return page(session, select(Worker), Worker.id, limit, cursor)


def resources_of(row: Worker) -> queue.Resources:
    return queue.Resources.from_json(row.resources)


def seconds_since_seen(row: Worker) -> float:
    return max(0.0, (utcnow() - row.last_seen_at).total_seconds())


def seen_long_ago(row: Worker, lease_s: float) -> bool:
    """Whether ``last_seen_at`` is due for renewal (older than a heartbeat interval)."""
    return seconds_since_seen(row) > lease_s / 3


def mark_seen(session: Session, worker_id: int) -> None:
    session.execute(update(Worker).where(Worker.id == worker_id).values(last_seen_at=utcnow()))


def worker_to_dict(row: Worker, running: list[int], lease_s: float) -> dict[str, Any]:
    """The /workers item; ``alive``: seen within the last lease (renewed every lease/3)."""
    since = seconds_since_seen(row)
    return WorkerInfo.model_validate(row).model_copy(update={
        "seconds_since_seen": round(since, 3), "alive": since <= lease_s,
        "running_jobs": running}).model_dump()


def running_jobs(session: Session, worker_id: int) -> list[int]:
    from sqlalchemy import select

    return list(session.execute(select(Job.id).where(Job.worker_id == worker_id,
                                                     Job.status == "running")).scalars())


def get_worker(session: Session, worker_id: int, token_id: int, is_admin: bool) -> Worker:
    """The worker row, which must have been registered with the caller's token."""
    row = session.get(Worker, worker_id)
    if row is None:
        raise NotFound(f"worker {worker_id} is not registered")
    if row.token_id != token_id and not is_admin:
        raise Forbidden(f"worker {worker_id} was registered with another token")
    return row


def owned_job(session: Session, job_id: int, worker_id: int) -> Job:
    try:
        return queue.require_owned(session, job_id, worker_id)
    except queue.JobNotFound as exc:
        raise NotFound(str(exc)) from exc
    except queue.JobConflict as exc:
        raise Conflict(str(exc)) from exc


def heartbeat(session: Session, job_id: int, worker_id: int, lease_s: float,
              progress: float | None, message: str | None) -> Job:
    try:
        return queue.heartbeat(session, job_id, worker_id, lease_s, progress, message)
    except queue.JobNotFound as exc:
        raise NotFound(str(exc)) from exc
    except queue.JobConflict as exc:
        raise Conflict(str(exc)) from exc
    except ValueError as exc:
        raise Unprocessable(str(exc)) from exc


def finish(session: Session, job_id: int, worker_id: int, status: str,
           result: dict[str, Any] | None, error: str | None) -> Job:
    try:
        return queue.finish(session, job_id, worker_id, status, result, error)
    except queue.JobNotFound as exc:
        raise NotFound(str(exc)) from exc
    except queue.JobConflict as exc:
        raise Conflict(str(exc)) from exc
    except ValueError as exc:
        raise Unprocessable(str(exc)) from exc


def release(session: Session, job_id: int, worker_id: int, reason: str) -> Job:
    try:
        return queue.release(session, job_id, worker_id, reason)
    except queue.JobNotFound as exc:
        raise NotFound(str(exc)) from exc
    except queue.JobConflict as exc:
        raise Conflict(str(exc)) from exc
