"""Checkpoints (from train jobs) and other job artifacts."""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.api.schemas import ArtifactOut, CheckpointOut
from app.errors import NotFound
from storage.models import Artifact, Checkpoint, Job

from .pagination import page


def add_checkpoint(session: Session, job_id: int, iteration: int, sha: str, size: int,
                   name: str | None = None, meta: dict[str, Any] | None = None) -> Checkpoint:
    row = Checkpoint(job_id=job_id, iteration=iteration, name=name, blob_sha=sha,
                     blob_size=size, meta=meta or {})
    session.add(row)
    session.flush()
    return row


def get_checkpoint(session: Session, checkpoint_id: int) -> Checkpoint:
    row = session.get(Checkpoint, checkpoint_id)
    if row is None:
        raise NotFound(f"checkpoint {checkpoint_id} not found")
    return row


def list_checkpoints(session: Session, job_id: int, limit: int = 200, cursor: str | None = None
                     ) -> tuple[list[Checkpoint], str | None]:
    if session.get(Job, job_id) is None:
        raise NotFound(f"job {job_id} not found")
    return page(session, select(Checkpoint).where(Checkpoint.job_id == job_id),
                Checkpoint.id, limit, cursor)


def latest_checkpoint(session: Session, job_id: int) -> Checkpoint | None:
    return session.execute(select(Checkpoint).where(Checkpoint.job_id == job_id)
                           .order_by(Checkpoint.iteration.desc(), Checkpoint.id.desc())
                           .limit(1)).scalar_one_or_none()


def checkpoint_to_dict(row: Checkpoint) -> dict[str, Any]:
    return CheckpointOut.model_validate(row).model_dump()


def add_artifact(session: Session, job_id: int | None, kind: str, name: str, sha: str,
                 size: int, meta: dict[str, Any] | None = None) -> Artifact:
    row = Artifact(job_id=job_id, kind=kind, name=name, blob_sha=sha, blob_size=size,
                   meta=meta or {})
    session.add(row)
    session.flush()
    return row


def get_artifact(session: Session, artifact_id: int) -> Artifact:
    row = session.get(Artifact, artifact_id)
    if row is None:
        raise NotFound(f"artifact {artifact_id} not found")
    return row


def list_artifacts(session: Session, job_id: int | None = None, kind: str | None = None,
                   limit: int = 50, cursor: str | None = None
                   ) -> tuple[list[Artifact], str | None]:
    stmt = select(Artifact)
    if job_id is not None:
        if session.get(Job, job_id) is None:
            raise NotFound(f"job {job_id} not found")
        stmt = stmt.where(Artifact.job_id == job_id)
    if kind:
        stmt = stmt.where(Artifact.kind == kind)
    return page(session, stmt, Artifact.id, limit, cursor)


def artifact_to_dict(row: Artifact) -> dict[str, Any]:
    return ArtifactOut.model_validate(row).model_dump()
