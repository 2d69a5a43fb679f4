"""Motions: stored .npz blobs in the stable Motion format, validated before they are kept."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.api.schemas import MotionOut
from app.errors import NotFound, Unprocessable
from skills.motion import Motion as MotionData
from skills.motion import MotionError
from storage.blobs import BlobStore
from storage.models import Demo, Motion

from .pagination import page


def load_motion_file(path: Path) -> MotionData:
    """Read and validate an .npz motion; Unprocessable with the reason when it is bad."""
    try:
        return MotionData.load(path)
    except MotionError as exc:
        raise Unprocessable(f"invalid motion file: {exc}") from exc


def add_motion(session: Session, blobs: BlobStore, motion: MotionData, *, name: str | None = None,
               demo_id: int | None = None, job_id: int | None = None,
               report: dict[str, Any] | None = None, sha_size: tuple[str, int] | None = None
               ) -> Motion:
    """Store ``motion`` (or an already-stored blob of it, ``sha_size``) and its row."""
    if sha_size is None:
        sha_size = blobs.put_bytes(motion.to_bytes())
    sha, size = sha_size
    row = Motion(name=name, robot=motion.robot, fps=float(motion.fps),
                 frame_count=motion.num_frames, blob_sha=sha, blob_size=size,
                 meta=motion.meta or {}, report=report or {}, demo_id=demo_id, job_id=job_id)
    session.add(row)
    session.flush()
    if demo_id is not None:
        demo = session.get(Demo, demo_id)
        if demo is None:
            raise Unprocessable(f"demo {demo_id} does not exist")
        demo.motion_id = row.id
        demo.status = "ready"
        demo.error = None
        session.flush()
    return row


def get_motion(session: Session, motion_id: int) -> Motion:
    row = session.get(Motion, motion_id)
    if row is None:
        raise NotFound(f"motion {motion_id} not found")
    return row


def list_motions(session: Session, limit: int, cursor: str | None, robot: str | None = None
                 ) -> tuple[list[Motion], str | None]:
    stmt = select(Motion)
    if robot:
        stmt = stmt.where(Motion.robot == robot)
    return page(session, stmt, Motion.id, limit, cursor)


def motion_to_dict(row: Motion) -> dict[str, Any]:
    return MotionOut.model_validate(row).model_dump()
