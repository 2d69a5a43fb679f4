"""Storing an uploaded demo file (video or motion file) that is already on local disk.

The same steps as POST /demos, for callers that hold the file themselves (the viewer's upload
button): the demos service checks it (import or probe + frame cache) before anything is
stored, then one transaction writes the blob, the Demo row and, for a motion file, its Motion.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session

from app.errors import PayloadTooLarge, Unprocessable
from app.services import demos, motions
from app.services.filenames import base_name
from storage.blobs import BlobStore
from storage.models import Demo

NAME_MAX = 200


def store_demo_file(session: Session, settings: Any, path: Path, *, filename: str | None,
                    name: str, robot: str | None, fps: float | None, fmt: str | None,
                    created_by: int | None = None) -> dict[str, Any]:
    """Check and store one demo; returns its REST representation. 422/413 on bad input."""
    size = path.stat().st_size
    if size > settings.max_upload_bytes:
        raise PayloadTooLarge(f"upload is {size / 2**20:.1f} MB, the limit is "
                              f"{settings.max_upload_mb:g} MB")
    if size == 0:
        raise Unprocessable("the uploaded file is empty")
    filename = base_name(filename)  # the studio's upload names, as REST's (no folders)
    name = (name or filename or "demo").strip()[:NAME_MAX] or "demo"
    blobs = BlobStore(settings.blob_dir)
    frames_tmp: Path | None = None
    try:
        if fmt is not None:
            imported = demos.import_motion(path, fmt, robot, fps)
            info: dict[str, Any] = {}
        else:
            info, frames_tmp = demos.probe_and_cache_frames(path, settings.frames_dir,
                                                            settings.max_video_s)
            imported = None
        sha, size = blobs.put_file(path)
        if imported is not None:
            m = imported.motion
            row = Demo(name=name, kind="motion", status="ready", format=fmt, robot=m.robot,
                       filename=filename, blob_sha=sha, blob_size=size, fps=float(m.fps),
                       frame_count=m.num_frames, duration_s=m.duration_s,
                       meta={"import_report": imported.report})
            row.created_by = created_by
            session.add(row)
            session.flush()
            motions.add_motion(session, blobs, m, name=name, demo_id=row.id,
                               report=imported.report)
        else:
            row = Demo(name=name, kind="video", status="ready", robot=robot, filename=filename,
                       blob_sha=sha, blob_size=size, fps=info["fps"],
                       frame_count=info["frame_count"], width=info["width"],
                       height=info["height"], duration_s=info["duration_s"],
                       codec=info["codec"], meta={})
            row.created_by = created_by
            session.add(row)
            session.flush()
            assert frames_tmp is not None
            frames_tmp.replace(demos.frames_dir(settings.frames_dir, row.id))
            frames_tmp = None
        session.flush()
        return demos.demo_to_dict(row)
    finally:
        if frames_tmp is not None:
            shutil.rmtree(frames_tmp, ignore_errors=True)
