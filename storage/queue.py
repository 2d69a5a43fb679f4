"""The job queue: enqueue, claim with a lease, heartbeat, finish, cancel, requeue on expiry.

Claiming is the one place two processes can race. On PostgreSQL the claim selects the oldest
queued row ``FOR UPDATE SKIP LOCKED``; on SQLite the whole claim runs in one
``BEGIN IMMEDIATE`` transaction (pass a session from ``Database.session(immediate=True)``),
which takes the database's write lock before reading. Either way a job goes to one worker.

A running job holds a lease (``lease_expires_at``) that its worker renews by heartbeat. When
a lease expires (the worker died or lost its network) the job returns to the queue with the
attempt recorded in ``history``, until ``max_attempts`` is reached: then it fails with the
reason. Cancelling a running job sets ``cancel_requested``; the worker sees it in its next
heartbeat answer, stops the job and reports ``cancelled``.

Scheduling by resources: a job records what it needs (``Needs``: device, physics backend, a
minimum GPU memory), a worker what it has (``Resources``, given at registration). The claim
filters both in SQL, in the same statement that locks the row, so it stays one indexed
``LIMIT 1`` query: the backend among the worker's, and a ``cuda`` job only for a worker with a
GPU of enough memory and as many GPUs as it asks for (``gpus``, a distributed train job).
``waiting_reason`` says why no live worker can run a queued job.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import or_, select, update
from sqlalchemy.orm import Session

from storage.models import FINAL_STATES, Job, Worker, utcnow


class JobNotFound(LookupError):
    """No job with that id."""


class JobConflict(Exception):
    """The job's state does not allow the operation (e.g. cancelling a finished job)."""


def _iso(t: datetime | None) -> str | None:
    return t.isoformat() + "Z" if t else None


DEVICES = ("cpu", "cuda")
DEFAULT_BACKEND = "mujoco"


@dataclass(frozen=True)
class Needs:
    """What a job needs of the worker that runs it (derived from its config at enqueue)."""

    device: str = "cpu"
    backend: str = DEFAULT_BACKEND
    min_gpu_memory_mib: int | None = None  # only for device "cuda"
    gpus: int = 1  # GPUs on one worker (a distributed train job); > 1 only for device "cuda"

    def __post_init__(self) -> None:
        if self.device not in DEVICES:
            raise ValueError(f"device must be one of {', '.join(DEVICES)}, not {self.device!r}")
        if self.min_gpu_memory_mib is not None and self.device != "cuda":
            raise ValueError("min_gpu_memory_mib applies to device 'cuda' only")
        if self.gpus < 1 or (self.gpus > 1 and self.device != "cuda"):
            raise ValueError("gpus must be at least 1, and more than 1 only for device 'cuda'")


@dataclass(frozen=True)
class Gpu:
    name: str
    memory_mib: int


@dataclass(frozen=True)
class Resources:
    """What a worker advertised at registration; ``None`` (registered without) reads as a
    cpu-only worker that runs "mujoco"."""

    cpus: int | None = None
    gpus: tuple[Gpu, ...] = ()
    backends: tuple[str, ...] = (DEFAULT_BACKEND,)

    @classmethod
    def from_json(cls, data: dict[str, Any] | None) -> Resources:
        if not data:
            return cls()
        gpus = tuple(Gpu(str(g.get("name", "")), int(g.get("memory_mib", 0)))
                     for g in data.get("gpus") or [])
        backends = data.get("backends")
        return cls(cpus=data.get("cpus"), gpus=gpus,
                   backends=tuple(backends) if backends is not None else (DEFAULT_BACKEND,))

    def to_json(self) -> dict[str, Any]:
        return {"cpus": self.cpus, "backends": list(self.backends),
                "gpus": [{"name": g.name, "memory_mib": g.memory_mib} for g in self.gpus]}

    @property
    def max_gpu_mib(self) -> int:
        return max((g.memory_mib for g in self.gpus), default=0)

    def can_run(self, needs: Needs) -> bool:
        """The Python twin of the claim's SQL filter (``_fits``)."""
        if needs.backend not in self.backends:
            return False
        if needs.device == "cpu":
            return True
        return bool(self.gpus) and len(self.gpus) >= needs.gpus and (
            needs.min_gpu_memory_mib is None or needs.min_gpu_memory_mib <= self.max_gpu_mib)


def needs_of(job: Job) -> Needs:
    return Needs(job.needs_device or "cpu", job.needs_backend or DEFAULT_BACKEND,
                 job.needs_gpu_mib, job.needs_gpus or 1)


def _fits(stmt: Any, resources: Resources) -> Any:
    """Restrict a select of queued jobs to those ``resources`` can run."""
    stmt = stmt.where(Job.needs_backend.in_(list(resources.backends)))
    if not resources.gpus:
        return stmt.where(Job.needs_device == "cpu")
    return stmt.where(or_(Job.needs_device == "cpu", Job.needs_gpu_mib.is_(None),
                          Job.needs_gpu_mib <= resources.max_gpu_mib),
                      or_(Job.needs_device == "cpu", Job.needs_gpus <= len(resources.gpus)))


@dataclass(frozen=True)
class LiveWorker:
    """A worker seen within the lease: its job kinds (empty: all) and resources."""

    name: str
    kinds: tuple[str, ...] = ()
    resources: Resources = field(default_factory=Resources)


def _count(n: int, what: str) -> str:
    return f"{n} {what}" + ("" if n == 1 else "s")


def waiting_reason(kind: str, needs: Needs, live: Iterable[LiveWorker]) -> str | None:
    """Why no live worker can run a queued job of ``kind`` with ``needs``; None when one can.

    The reason names the first need that no worker meets, in the order kind, device, GPU
    memory, GPU count, backend (each among the workers that meet the ones before)."""
    live = list(live)
    if not live:
        return "no live worker: none has been seen within the lease (start `studio worker`)"
    cands = [w for w in live if not w.kinds or kind in w.kinds]
    if not cands:
        served = sorted({k for w in live for k in w.kinds})
        return (f"no live worker runs {kind} jobs ({_count(len(live), 'live worker')}: "
                f"kinds {', '.join(served)})")
    if any(w.resources.can_run(needs) for w in cands):
        return None
    if needs.device == "cuda":
        gpu = [w for w in cands if w.resources.gpus]
        if not gpu:
            return (f"needs device cuda; no live worker has a GPU "
                    f"({_count(len(cands), 'worker')}: cpu only)")
        m = needs.min_gpu_memory_mib
        if m is not None:
            big = [w for w in gpu if w.resources.max_gpu_mib >= m]
            if not big:
                most = max(w.resources.max_gpu_mib for w in gpu)
                return (f"needs a GPU with at least {m} MiB; the largest on a live worker "
                        f"has {most} MiB")
            gpu = big
        if needs.gpus > 1:
            many = [w for w in gpu if len(w.resources.gpus) >= needs.gpus]
            if not many:
                most = max(len(w.resources.gpus) for w in gpu)
                return (f"needs {needs.gpus} GPUs on one worker; the most on a live worker "
                        f"is {most}")
            gpu = many
        cands = gpu
    offered = sorted({b for w in cands for b in w.resources.backends})
    return (f"needs backend {needs.backend}; no live worker offers it "
            f"({_count(len(cands), 'worker')} offer: {', '.join(offered) or 'none'})")


def enqueue(session: Session, kind: str, config: dict[str, Any], skill_ids: Sequence[int] = (),
            max_attempts: int = 3, created_by: int | None = None,
            needs: Needs | None = None) -> Job:
    needs = needs or Needs()
    job = Job(kind=kind, status="queued", config=dict(config), skill_ids=list(skill_ids),
              max_attempts=max_attempts, created_by=created_by, history=[],
              needs_device=needs.device, needs_backend=needs.backend,
              needs_gpu_mib=needs.min_gpu_memory_mib, needs_gpus=needs.gpus)
    session.add(job)
    session.flush()
    return job


def _lock(session: Session, job_id: int) -> Job:
    stmt = select(Job).where(Job.id == job_id).with_for_update()
    job = session.execute(stmt).scalar_one_or_none()
    if job is None:
        raise JobNotFound(f"job {job_id} not found")
    return job


def _close_attempt(job: Job, outcome: str, now: datetime, detail: str | None = None) -> None:
    history = list(job.history or [])
    if history and history[-1].get("ended_at") is None:
        entry = dict(history[-1])
        entry.update(ended_at=_iso(now), outcome=outcome)
        if detail:
            entry["detail"] = detail
        history[-1] = entry
    job.history = history


def reap_expired(session: Session, now: datetime | None = None) -> list[int]:
    """Requeue (or fail, or cancel) running jobs whose lease has expired; returns their ids."""
    now = now or utcnow()
    rows = session.execute(
        select(Job).where(Job.status == "running", Job.lease_expires_at < now)
        .order_by(Job.id).with_for_update(skip_locked=True)).scalars().all()
    for job in rows:
        worker = job.worker_id
        reason = f"lease expired on attempt {job.attempts} (worker {worker} stopped heartbeating)"
        _close_attempt(job, "lease expired", now, reason)
        job.worker_id = None
        job.lease_expires_at = None
        if job.cancel_requested:
            job.status, job.finished_at = "cancelled", now
            job.error = "cancelled (the worker stopped before acknowledging)"
        elif job.attempts >= job.max_attempts:
            job.status, job.finished_at = "failed", now
            job.error = f"{reason}; gave up after {job.attempts} of {job.max_attempts} attempts"
        else:
            job.status = "queued"
            job.error = reason
            job.progress = 0.0
    session.flush()
    return [j.id for j in rows]


def claim(session: Session, worker_id: int, kinds: Sequence[str] | None,
          lease_s: float, resources: Resources | None = None) -> Job | None:
    """Give the worker the oldest queued job of the given kinds that its resources can run
    (``resources``: default the worker row's), or None."""
    now = utcnow()
    reap_expired(session, now)
    if resources is None:
        row = session.get(Worker, worker_id)
        resources = Resources.from_json(row.resources if row is not None else None)
    stmt = select(Job).where(Job.status == "queued")
    if kinds:
        stmt = stmt.where(Job.kind.in_(list(kinds)))
    stmt = _fits(stmt, resources)
    stmt = stmt.order_by(Job.id).limit(1).with_for_update(skip_locked=True)
    job = session.execute(stmt).scalar_one_or_none()
    if job is None:
        return None
    job.status = "running"
    job.attempts = (job.attempts or 0) + 1
    job.worker_id = worker_id
    job.lease_expires_at = now + timedelta(seconds=lease_s)
    job.started_at = job.started_at or now
    job.history = [*(job.history or []), {"attempt": job.attempts, "worker": worker_id,
                                          "started_at": _iso(now), "ended_at": None}]
    session.flush()
    return job


def require_owned(session: Session, job_id: int, worker_id: int) -> Job:
    job = _lock(session, job_id)
    if job.status != "running" or job.worker_id != worker_id:
        raise JobConflict(f"job {job_id} is not running on worker {worker_id} "
                          f"(status {job.status}); drop it")
    return job


def heartbeat(session: Session, job_id: int, worker_id: int, lease_s: float,
              progress: float | None = None, message: str | None = None) -> Job:
    """Renew the lease (and record progress); the returned job tells about cancellation."""
    job = require_owned(session, job_id, worker_id)
    now = utcnow()
    job.lease_expires_at = now + timedelta(seconds=lease_s)
    if progress is not None:
        if not math.isfinite(progress) or not 0.0 <= progress <= 1.0:
            raise ValueError("progress must be a number in [0, 1]")
        job.progress = float(progress)
    if message is not None:
        job.message = message[:2000]
    session.execute(update(Worker).where(Worker.id == worker_id).values(last_seen_at=now))
    session.flush()
    return job


def finish(session: Session, job_id: int, worker_id: int, status: str,
           result: dict[str, Any] | None = None, error: str | None = None) -> Job:
    """Record the outcome reported by the worker that holds the job."""
    if status not in FINAL_STATES:
        raise ValueError(f"status must be one of {', '.join(FINAL_STATES)}")
    job = require_owned(session, job_id, worker_id)
    now = utcnow()
    if job.cancel_requested and status != "succeeded":
        status = "cancelled"
    job.status = status
    job.finished_at = now
    job.lease_expires_at = None
    job.result = result
    job.error = error if status != "succeeded" else None
    if status == "succeeded":
        job.progress = 1.0
    _close_attempt(job, status, now, error)
    session.flush()
    return job


def release(session: Session, job_id: int, worker_id: int, reason: str) -> Job:
    """A worker that shuts down gives its job back at once (no wait for the lease); the
    attempt does not count."""
    job = require_owned(session, job_id, worker_id)
    now = utcnow()
    _close_attempt(job, "released", now, reason)
    job.worker_id = None
    job.lease_expires_at = None
    job.attempts = max(0, job.attempts - 1)
    if job.cancel_requested:
        job.status, job.finished_at, job.error = "cancelled", now, "cancelled"
    else:
        job.status, job.progress = "queued", 0.0
    session.flush()
    return job


def cancel(session: Session, job_id: int) -> Job:
    """Cancel a queued job at once; ask the worker of a running job to stop it."""
    job = _lock(session, job_id)
    if job.status in FINAL_STATES:
        raise JobConflict(f"job {job_id} is already {job.status}")
    if job.status == "queued":
        job.status = "cancelled"
        job.finished_at = utcnow()
        job.error = "cancelled before it started"
    else:
        job.cancel_requested = True
    session.flush()
    return job
