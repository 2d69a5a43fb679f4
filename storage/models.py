"""SQLAlchemy 2 models: the studio's tables (docs/architecture.md, "Jobs" and "REST API").

Timestamps are naive UTC (``utcnow()``) so that SQLite and PostgreSQL compare them alike.
Large payloads (uploads, motions, checkpoints, artifacts) live in the blob store; rows hold
their sha256 and size only.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column


def utcnow() -> datetime:
    """Naive UTC now (both databases store it without a zone)."""
    return datetime.now(UTC).replace(tzinfo=None)


class Base(DeclarativeBase):
    type_annotation_map = {dict[str, Any]: JSON, list[Any]: JSON}


JOB_STATES = ("queued", "running", "succeeded", "failed", "cancelled")
FINAL_STATES = ("succeeded", "failed", "cancelled")


class Demo(Base):
    """An uploaded demonstration: a video, or a motion file imported as a Motion."""

    __tablename__ = "demos"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    kind: Mapped[str] = mapped_column(String(16))  # video | motion
    status: Mapped[str] = mapped_column(String(16), default="ready")  # ready|processing|failed
    format: Mapped[str | None] = mapped_column(String(32), nullable=True)
    robot: Mapped[str | None] = mapped_column(String(100), nullable=True)
    filename: Mapped[str | None] = mapped_column(String(300), nullable=True)
    blob_sha: Mapped[str] = mapped_column(String(64))
    blob_size: Mapped[int] = mapped_column(BigInteger)
    fps: Mapped[float | None] = mapped_column(Float, nullable=True)
    frame_count: Mapped[int | None] = mapped_column(Integer, nullable=True)
    width: Mapped[int | None] = mapped_column(Integer, nullable=True)
    height: Mapped[int | None] = mapped_column(Integer, nullable=True)
    duration_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    codec: Mapped[str | None] = mapped_column(String(32), nullable=True)
    motion_id: Mapped[int | None] = mapped_column(
        ForeignKey("motions.id", use_alter=True, name="fk_demos_motion_id", ondelete="SET NULL"),
        nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    meta: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_by: Mapped[int | None] = mapped_column(  # the token that uploaded it
        ForeignKey("api_tokens.id", name="fk_demos_created_by", ondelete="SET NULL"),
        nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)


class Motion(Base):
    """A stored reference motion (.npz blob in the stable Motion format)."""

    __tablename__ = "motions"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str | None] = mapped_column(String(200), nullable=True)
    robot: Mapped[str] = mapped_column(String(100))
    fps: Mapped[float] = mapped_column(Float)
    frame_count: Mapped[int] = mapped_column(Integer)
    blob_sha: Mapped[str] = mapped_column(String(64))
    blob_size: Mapped[int] = mapped_column(BigInteger)
    meta: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    report: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    demo_id: Mapped[int | None] = mapped_column(
        ForeignKey("demos.id", ondelete="SET NULL"), nullable=True)
    job_id: Mapped[int | None] = mapped_column(
        ForeignKey("jobs.id", ondelete="SET NULL"), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)


class Skill(Base):
    """A skill: motion + interaction window + goal region + object (see skills/skill.py)."""

    __tablename__ = "skills"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    robot: Mapped[str] = mapped_column(String(100))
    motion_id: Mapped[int] = mapped_column(ForeignKey("motions.id", ondelete="RESTRICT"))
    interaction: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    goal: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    object: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    nominal: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    reward_scale: Mapped[float] = mapped_column(Float, default=1.0)
    created_by: Mapped[int | None] = mapped_column(  # the token that created it
        ForeignKey("api_tokens.id", name="fk_skills_created_by", ondelete="SET NULL"),
        nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow, onupdate=utcnow)


class Worker(Base):
    """A registered worker process (one per `studio worker`)."""

    __tablename__ = "workers"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    hostname: Mapped[str | None] = mapped_column(String(200), nullable=True)
    kinds: Mapped[list[Any]] = mapped_column(JSON, default=list)
    # what it can run ({cpus, gpus: [{name, memory_mib}], backends}); null: registered
    # before resources were reported, treated as cpu-only "mujoco" (storage.queue.Resources)
    resources: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    token_id: Mapped[int | None] = mapped_column(
        ForeignKey("api_tokens.id", ondelete="SET NULL"), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    last_seen_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)


class Job(Base):
    """A unit of background work with a lease-based claim (docs/architecture.md, "Jobs")."""

    __tablename__ = "jobs"
    __table_args__ = (Index("ix_jobs_status_kind_id", "status", "kind", "id"),
                      Index("ix_jobs_status_lease", "status", "lease_expires_at"))

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    kind: Mapped[str] = mapped_column(String(64))
    status: Mapped[str] = mapped_column(String(16), default="queued")
    config: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    skill_ids: Mapped[list[Any]] = mapped_column(JSON, default=list)
    # what the job needs of its worker, derived from its config at enqueue (job kind's
    # ``needs``); plain columns so that the claim filters them in SQL on both databases
    needs_device: Mapped[str] = mapped_column(String(8), default="cpu", server_default="cpu")
    needs_backend: Mapped[str] = mapped_column(String(32), default="mujoco",
                                               server_default="mujoco")
    needs_gpu_mib: Mapped[int | None] = mapped_column(Integer, nullable=True)
    needs_gpus: Mapped[int] = mapped_column(Integer, default=1, server_default="1")
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    message: Mapped[str | None] = mapped_column(Text, nullable=True)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    max_attempts: Mapped[int] = mapped_column(Integer, default=3)
    history: Mapped[list[Any]] = mapped_column(JSON, default=list)  # one entry per attempt
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    result: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    worker_id: Mapped[int | None] = mapped_column(
        ForeignKey("workers.id", ondelete="SET NULL"), nullable=True)
    lease_expires_at: Mapped[datetime | None] = mapped_column(DateTime, nullable=True)
    created_by: Mapped[int | None] = mapped_column(
        ForeignKey("api_tokens.id", ondelete="SET NULL"), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(DateTime, nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(DateTime, nullable=True)
    updated_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow, onupdate=utcnow)

    @property
    def needs(self) -> dict[str, Any]:
        """The job's needs as the API shows them (``JobNeeds``)."""
        return {"device": self.needs_device or "cpu", "backend": self.needs_backend or "mujoco",
                "min_gpu_memory_mib": self.needs_gpu_mib, "gpus": self.needs_gpus or 1}


class JobMetric(Base):
    """One iteration's metrics of a job (e.g. training losses and rewards)."""

    __tablename__ = "job_metrics"
    __table_args__ = (UniqueConstraint("job_id", "iteration", name="uq_job_metrics_iter"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), index=True)
    iteration: Mapped[int] = mapped_column(Integer)
    values: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)


class Checkpoint(Base):
    """A policy checkpoint uploaded by a train job."""

    __tablename__ = "checkpoints"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), index=True)
    iteration: Mapped[int] = mapped_column(Integer)
    name: Mapped[str | None] = mapped_column(String(200), nullable=True)
    blob_sha: Mapped[str] = mapped_column(String(64))
    blob_size: Mapped[int] = mapped_column(BigInteger)
    meta: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)


class Artifact(Base):
    """Any other file a job produced (report, rollout, keypoints, plot, ...)."""

    __tablename__ = "artifacts"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    job_id: Mapped[int | None] = mapped_column(
        ForeignKey("jobs.id", ondelete="CASCADE"), index=True, nullable=True)
    kind: Mapped[str] = mapped_column(String(32))
    name: Mapped[str] = mapped_column(String(200))
    blob_sha: Mapped[str] = mapped_column(String(64))
    blob_size: Mapped[int] = mapped_column(BigInteger)
    meta: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)


class ApiToken(Base):
    """A bearer token; only its sha256 is stored."""

    __tablename__ = "api_tokens"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    role: Mapped[str] = mapped_column(String(16))  # admin | coach | viewer | worker
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    prefix: Mapped[str] = mapped_column(String(16))
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    revoked_at: Mapped[datetime | None] = mapped_column(DateTime, nullable=True)
