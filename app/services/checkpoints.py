"""Checkpoints (from train jobs) and other job artifacts; a checkpoint's ONNX export."""

from __future__ import annotations

import tempfile
import threading
from collections.abc import Callable
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.api.schemas import ArtifactOut, CheckpointOut
from app.errors import NotFound, Unprocessable
from skills.train.ranking import best_by_probe
from storage.blobs import BlobStore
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


def best_checkpoint(session: Session, job_id: int) -> Checkpoint:
    """The job's checkpoint with the best probe (``skills.train.ranking``); NotFound for an
    unknown job or one none of whose checkpoints was evaluated yet."""
    if session.get(Job, job_id) is None:
        raise NotFound(f"job {job_id} not found")
    rows = session.execute(select(Checkpoint).where(Checkpoint.job_id == job_id)).scalars()
    best = best_by_probe((r.meta, r.iteration, r) for r in rows)
    if best is None:
        raise NotFound(f"job {job_id} has no evaluated checkpoint yet: its probe "
                       "(eval/success_rate) runs every eval_interval iterations")
    return best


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


ONNX = "onnx"
_exporting = threading.Lock()  # one export at a time: a second request finds the first's


def _onnx_artifact(session: Session, blobs: BlobStore, ckpt: Checkpoint) -> Artifact | None:
    rows = session.execute(select(Artifact).where(Artifact.kind == ONNX,
                                                  Artifact.job_id == ckpt.job_id)
                           .order_by(Artifact.id.desc())).scalars()
    return next((r for r in rows if (r.meta or {}).get("checkpoint_id") == ckpt.id
                 and blobs.exists(r.blob_sha)), None)


def onnx_export(session_scope: Callable[[], AbstractContextManager[Session]], blobs: BlobStore,
                checkpoint_id: int) -> tuple[str, str]:
    """(blob sha, file name) of the checkpoint's ONNX policy: exported once, on first request,
    and kept as an ``onnx`` artifact of its job that later requests reuse. ``session_scope``
    opens a committed unit of work (``Database.session``, the studio's ``session``); the
    export runs outside any transaction."""
    from skills.robots import RobotError
    from skills.train.checkpoint import CheckpointError
    from skills.train.export import FORMAT, export_onnx

    with session_scope() as session:
        ckpt = get_checkpoint(session, checkpoint_id)
        job_id, iteration, sha = ckpt.job_id, ckpt.iteration, ckpt.blob_sha
        found = _onnx_artifact(session, blobs, ckpt)
        if found is not None:
            return found.blob_sha, found.name
    source = blobs.path(sha)
    if not source.is_file():
        raise NotFound(f"the file of checkpoint {checkpoint_id} is missing from the blob store")
    name = f"policy-c{checkpoint_id}-it{iteration}.onnx"
    with _exporting:
        with session_scope() as session:
            found = _onnx_artifact(session, blobs, get_checkpoint(session, checkpoint_id))
            if found is not None:
                return found.blob_sha, found.name
        with tempfile.TemporaryDirectory(prefix="onnx-") as tmp:
            try:
                out = export_onnx(source, Path(tmp) / name)
            except (CheckpointError, RobotError, ValueError, KeyError, TypeError) as exc:
                raise Unprocessable(f"checkpoint {checkpoint_id} cannot be exported to ONNX: "
                                    f"{exc}") from exc
            onnx_sha, size = blobs.put_file(out)
        with session_scope() as session:
            add_artifact(session, job_id, ONNX, name, onnx_sha, size,
                         meta={"checkpoint_id": checkpoint_id, "iteration": iteration,
                               "format": FORMAT})
    return onnx_sha, name
