"""Motions: stored .npz blobs in the stable Motion format, validated before they are kept."""

from __future__ import annotations

import threading
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.api.schemas import MotionOut
from app.errors import NotFound, Unprocessable
from skills.keypoints import KeypointError, KeypointTrack
from skills.motion import Motion as MotionData
from skills.motion import MotionError
from storage.blobs import BlobStore
from storage.models import Artifact, Demo, Motion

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


MEND_LABELS = {"trim": "trimmed", "smooth": "smoothed", "resolve": "re-solved",
               "retime": "retimed", "plant": "planted"}


def motion_track(session: Session, blobs: BlobStore, row: Motion) -> KeypointTrack | None:
    """The keypoint track the motion was retargeted from: the ``keypoints`` artifact of the
    reconstruct job that made it (mended motions keep that job), or None."""
    if row.job_id is None:
        return None
    art = session.scalars(select(Artifact).where(Artifact.job_id == row.job_id,
                                                 Artifact.kind == "keypoints")
                          .order_by(Artifact.id)).first()
    if art is None:
        return None
    try:
        return KeypointTrack.load(blobs.path(art.blob_sha))
    except (OSError, KeypointError, ValueError, KeyError):
        return None  # an unreadable track: the motion is mended as one without a track


@dataclass
class MendSource:
    """What an edit needs of the stored motion, read before the (slow) edit is computed."""

    id: int
    name: str | None
    job_id: int | None
    demo_id: int | None
    motion: MotionData
    robot: Any
    track: KeypointTrack | None
    sha: str = ""  # the motion blob's: its report before an edit is the same for every edit


def mend_source(session: Session, blobs: BlobStore, motion_id: int, edit: dict[str, Any]
                ) -> MendSource:
    """The motion, its robot and (if any) its keypoint track; 404/422 before any work."""
    from skills.robots import RobotError, get_robot

    row = get_motion(session, motion_id)
    op = edit["op"]
    if edit.get("window_s") is not None and op != "smooth":
        raise Unprocessable(f"window_s: only the smooth op takes a window (op is {op!r})")
    if edit.get("contacts") and op != "resolve":
        raise Unprocessable(f"contacts: only the resolve op takes feet marked by hand "
                            f"(op is {op!r})")
    if edit.get("factor") is not None and op != "retime":
        raise Unprocessable(f"factor: only the retime op takes a factor (op is {op!r})")
    if edit.get("foot") is not None and op != "plant":
        raise Unprocessable(f"foot: only the plant op takes a foot (op is {op!r}; resolve "
                            "takes feet in contacts)")
    try:
        motion = MotionData.load(blobs.path(row.blob_sha))
        robot = get_robot(row.robot)
    except (OSError, MotionError, RobotError) as exc:
        raise Unprocessable(f"motion {motion_id} cannot be mended: {exc}") from exc
    return MendSource(id=row.id, name=row.name, job_id=row.job_id, demo_id=row.demo_id,
                      motion=motion, robot=robot, track=motion_track(session, blobs, row),
                      sha=row.blob_sha)


BEFORE_CACHE = 64  # reports of recently mended source motions, by blob sha and track
_before_reports: dict[tuple[str, bool], dict[str, Any]] = {}
_before_lock = threading.Lock()


def compute_mend(src: MendSource, edit: dict[str, Any]) -> Any:
    """The edit applied (skills.mend.apply: no database); 422 naming the field it refuses."""
    from skills.mend import MendError, apply

    clean = {k: v for k, v in edit.items() if v is not None}
    key = (src.sha, src.track is not None)
    try:
        with _before_lock:
            before = _before_reports.get(key)
        mended = apply(src.motion, src.robot, clean, src.track, before=before)
    except MendError as exc:
        msg = str(exc)
        loc = ["body", *exc.field.replace("[", ".").replace("]", "").split(".")]
        raise Unprocessable(msg if msg.startswith(exc.field) else f"{exc.field}: {msg}",
                            errors=[{"loc": loc, "msg": msg, "type": "value_error"}]) from exc
    except (MotionError, KeypointError) as exc:
        raise Unprocessable(f"motion {src.id} cannot be mended: {exc}") from exc
    if src.sha:
        with _before_lock:  # a coach mends one motion again and again: compute its report once
            _before_reports[key] = mended.before
            while len(_before_reports) > BEFORE_CACHE:
                _before_reports.pop(next(iter(_before_reports)))
    return mended


def mend_motion(session: Session, blobs: BlobStore, motion_id: int, edit: dict[str, Any],
                read_session: Callable[[], AbstractContextManager[Session]] | None = None
                ) -> dict[str, Any]:
    """Store the motion edited by ``edit`` (POST /motions/{id}/mend) as a new motion whose
    meta says what it was mended from; the old motion and the skills on it are unchanged.
    Returns the new motion with ``report_before``.

    ``read_session`` (a factory of read-only sessions) reads the source there, so that no
    write transaction (SQLite's one write lock) is held while a re-solve takes seconds;
    ``session`` is then used for the insert alone."""
    if read_session is None:
        src = mend_source(session, blobs, motion_id, edit)
    else:
        with read_session() as reader:
            src = mend_source(reader, blobs, motion_id, edit)
    return store_mend(session, blobs, src, compute_mend(src, edit), edit)


def store_mend(session: Session, blobs: BlobStore, src: MendSource, mended: Any,
               edit: dict[str, Any]) -> dict[str, Any]:
    """The edited motion as a new row named after the edit (``<name> (trimmed 10-90)``), on
    the source's job (its keypoint track) and demo; the response of POST .../mend."""
    new = mended.motion
    new.meta = {**new.meta, "mended_from": src.id}
    base = src.name or f"motion {src.id}"
    foot = f" {edit['foot']}" if edit.get("foot") else ""
    name = f"{base} ({MEND_LABELS[edit['op']]}{foot} {edit['first']}-{edit['last']})"
    if len(name) > 200:
        name = name[:100] + "…" + name[-99:]
    new_row = add_motion(session, blobs, new, name=name, job_id=src.job_id, report=mended.after)
    new_row.demo_id = src.demo_id  # the demo keeps pointing at the motion it had
    session.flush()
    return {**motion_to_dict(new_row), "report_before": mended.before}
