"""Demos: uploaded videos (probed, frames cached) and motion files (imported as Motions).

Every check runs on the upload's temporary file before anything is committed, so a refused
upload leaves no blob, no row and no frame cache.
"""

from __future__ import annotations

import math
import shutil
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.api.schemas import DemoOut
from app.errors import NotFound, Unprocessable
from skills.motion import Motion as MotionData
from skills.motion import MotionError
from storage.models import Demo

from .pagination import page

MOTION_FORMATS = ("g1_csv", "ballplay_pt", "npz")


@dataclass
class ImportedMotion:
    motion: MotionData
    report: dict[str, Any] = field(default_factory=dict)


def parse_fps(raw: str | None) -> float | None:
    if raw is None or raw.strip() == "":
        return None
    try:
        fps = float(raw)
    except ValueError as exc:
        raise Unprocessable(f"fps must be a number, got {raw[:40]!r}") from exc
    if not math.isfinite(fps) or not 1 <= fps <= 1000:
        raise Unprocessable(f"fps must be a finite number from 1 to 1000, got {raw[:40]}")
    return fps


def _named(message: str, path: Path, display: str | None) -> str:
    """Error messages name the user's file, not our temporary copy of it."""
    return message.replace(path.name, display) if display else message


def import_motion(path: Path, fmt: str, robot: str | None, fps: float | None,
                  display: str | None = None) -> ImportedMotion:
    """Read a motion file of format ``fmt`` (skills.importers); Unprocessable on bad input."""
    if fmt not in MOTION_FORMATS:
        raise Unprocessable(f"unknown format {fmt!r}; use one of {', '.join(MOTION_FORMATS)} "
                            "(or no format for a video)")
    try:
        from skills.importers import import_motion_file
    except ImportError:
        import_motion_file = None
    try:
        if import_motion_file is not None:
            if not robot:
                raise Unprocessable(f"format {fmt} needs the form field 'robot'")
            res = import_motion_file(path, fmt, robot, fps)
            return checked(ImportedMotion(res.motion, dict(res.report or {})))
        if fmt != "npz":
            raise Unprocessable(f"format {fmt} needs skills.importers, not in this build")
        motion = MotionData.load(path)
    except MotionError as exc:
        raise Unprocessable(f"invalid {fmt} motion file: {_named(str(exc), path, display)}"
                            ) from exc
    if robot and motion.robot != robot:
        raise Unprocessable(f"the motion is for robot {motion.robot!r}, not {robot!r}")
    return checked(ImportedMotion(motion, {}))


def checked(imported: ImportedMotion) -> ImportedMotion:
    """The floating-base plausibility check (``skills.plausibility.summary``) of an imported
    motion in its meta and its report, as the reconstruct job stores it for a video: a
    recording or a mocap clip may be no more trackable than a video's motion."""
    try:
        from skills.plausibility import summary
        from skills.robots import get_robot

        robot = get_robot(imported.motion.robot)
    except (ImportError, ValueError, KeyError):  # a build or robot the check cannot run on
        return imported
    verdict = summary(robot, imported.motion)
    imported.motion.meta = {**(imported.motion.meta or {}), "plausibility": verdict}
    imported.report = {**imported.report, "plausibility": verdict}
    return imported


def probe_and_cache_frames(path: Path, frames_root: Path, max_video_s: float,
                           display: str | None = None) -> tuple[dict[str, Any], Path]:
    """Probe the video (VideoError -> 422) and build its frame cache in a fresh folder."""
    from skills.video import FrameStore, VideoError, probe_video

    try:
        info = probe_video(path, max_video_s)
    except VideoError as exc:
        raise Unprocessable(_named(str(exc), path, display)) from exc
    tmp_dir = frames_root / f"tmp-{uuid.uuid4().hex}"
    try:
        FrameStore.build(path, tmp_dir)
    except VideoError as exc:
        shutil.rmtree(tmp_dir, ignore_errors=True)
        raise Unprocessable(_named(str(exc), path, display)) from exc
    except BaseException:
        shutil.rmtree(tmp_dir, ignore_errors=True)
        raise
    return info.to_dict(), tmp_dir


def sweep_frame_temporaries(frames_root: Path, max_age_s: float = 3600.0) -> list[Path]:
    """Remove the half-built frame caches (``tmp-*``) a crash left: those where nothing was
    written for ``max_age_s`` (one being built, maybe by another server, is written to all the
    time)."""
    if not frames_root.is_dir():
        return []
    cutoff = time.time() - max_age_s
    removed = []
    for folder in sorted(frames_root.glob("tmp-*")):
        try:
            if not folder.is_dir() or folder.is_symlink():
                continue
            newest = max([folder.stat().st_mtime, *(f.stat().st_mtime for f in folder.iterdir())])
        except FileNotFoundError:  # finished or removed meanwhile
            continue
        if newest < cutoff:
            shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder)
    return removed


def get_demo(session: Session, demo_id: int) -> Demo:
    row = session.get(Demo, demo_id)
    if row is None:
        raise NotFound(f"demo {demo_id} not found")
    return row


def list_demos(session: Session, limit: int, cursor: str | None, kind: str | None = None
               ) -> tuple[list[Demo], str | None]:
    stmt = select(Demo)
    if kind:
        stmt = stmt.where(Demo.kind == kind)
    return page(session, stmt, Demo.id, limit, cursor)


def frames_dir(frames_root: Path, demo_id: int) -> Path:
    return frames_root / str(demo_id)


def delete_demo(session: Session, demo_id: int, frames_root: Path) -> None:
    row = get_demo(session, demo_id)
    session.delete(row)
    session.flush()
    shutil.rmtree(frames_dir(frames_root, demo_id), ignore_errors=True)


def demo_to_dict(row: Demo) -> dict[str, Any]:
    return DemoOut.model_validate(row).model_dump()
