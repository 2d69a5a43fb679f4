"""The viewer's reads and writes, all through the service layer (app/services/*).

Plain dicts come back, so that panels never hold ORM rows across threads. Service errors
(app.errors.ApiError) pass through: the panels show their detail as a notification.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session

from app.services import checkpoints as ck_service
from app.services import demos as demos_service
from app.services import jobs as jobs_service
from app.services import motions as motions_service
from app.services import skills as skills_service
from skills.keypoints import KeypointTrack
from skills.motion import Motion
from storage.blobs import BlobStore

JOB_LIST_LIMIT = 30


def list_skills(session: Session) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    cursor = None
    while True:
        page = skills_service.list_skills(session, limit=200, cursor=cursor)
        out.extend(page["items"])
        cursor = page["next"]
        if not cursor:
            return out


def list_jobs(session: Session) -> list[dict[str, Any]]:
    rows, _ = jobs_service.list_jobs(session, JOB_LIST_LIMIT, None)
    return [jobs_service.job_dict(session, j) for j in rows]


def list_motions(session: Session) -> list[dict[str, Any]]:
    rows, _ = motions_service.list_motions(session, 200, None)
    return [motions_service.motion_to_dict(r) for r in rows]


def list_demos(session: Session) -> list[dict[str, Any]]:
    rows, _ = demos_service.list_demos(session, 200, None)
    return [demos_service.demo_to_dict(r) for r in rows]


def list_checkpoints(session: Session, job_id: int) -> list[dict[str, Any]]:
    rows, _ = ck_service.list_checkpoints(session, job_id)
    return [ck_service.checkpoint_to_dict(r) for r in rows]


def job_artifacts(session: Session, job_id: int, kind: str | None = None
                  ) -> list[dict[str, Any]]:
    """A job's artifacts (e.g. an evaluation's sweep.csv), as GET /jobs/{id}/artifacts."""
    rows, _ = ck_service.list_artifacts(session, job_id=job_id, kind=kind, limit=200)
    return [ck_service.artifact_to_dict(r) for r in rows]


def artifact_bytes(session: Session, settings: Any, artifact_id: int) -> bytes:
    """An artifact's file, as GET /artifacts/{id}/file."""
    row = ck_service.get_artifact(session, artifact_id)
    return blob_path(settings, row.blob_sha).read_bytes()


def blob_path(settings: Any, sha: str) -> Path:
    return BlobStore(settings.blob_dir).path(sha)


def frame_store(settings: Any, demo: dict[str, Any]) -> Any:
    """The demo's decoded video frames (built on upload), or None for a motion demo."""
    from skills.video import FrameStore

    if demo.get("kind") != "video":
        return None
    return FrameStore(demos_service.frames_dir(Path(settings.frames_dir), demo["id"]))


def demo_track(session: Session, settings: Any, demo: dict[str, Any]) -> KeypointTrack | None:
    """The keypoint track the reconstruct job stored next to the demo's motion, if any."""
    motion_id = demo.get("motion_id")
    if not motion_id:
        return None
    motion = motions_service.get_motion(session, motion_id)
    if motion.job_id is None:
        return None
    rows, _ = ck_service.list_artifacts(session, job_id=motion.job_id, kind="keypoints")
    if not rows:
        return None
    return KeypointTrack.load(blob_path(settings, rows[0].blob_sha))


def load_motion(session: Session, motion_id: int) -> Motion:
    _row, motion = skills_service.load_motion(session, motion_id)
    return motion


def mend_motion(session_scope: Any, settings: Any, motion_id: int, edit: dict[str, Any]
                ) -> dict[str, Any]:
    """A motion trimmed, smoothed or re-solved into a new one, exactly as
    POST /motions/{id}/mend (with ``report_before``): read in one session, computed outside
    any, stored in another (no database lock is held while a re-solve runs)."""
    with session_scope() as s:
        src = motions_service.mend_source(s, BlobStore(settings.blob_dir), motion_id, edit)
    full = {"window_s": None, "contacts": None, **edit}
    mended = motions_service.compute_mend(src, full)
    with session_scope() as s:
        return motions_service.store_mend(s, BlobStore(settings.blob_dir), src, mended, full)


def motion_bytes(motion: Motion) -> io.BytesIO:
    return io.BytesIO(motion.to_bytes())


def robot_names() -> list[str]:
    """Robots that can be used on this machine (the G1 only when its MJCF is present)."""
    from skills.robots import list_robots

    return [r["name"] for r in list_robots() if r.get("available")]


def create_demo(session: Session, settings: Any, path: Path, *, name: str, robot: str,
                fmt: str | None, fps: float | None, filename: str | None = None,
                created_by: int | None = None) -> dict[str, Any]:
    """Store an uploaded file (on disk, e.g. an uncommitted blob) as a demo, exactly as
    POST /demos does."""
    from app.services.uploads import store_demo_file

    return store_demo_file(session, settings, path, filename=filename or path.name, name=name,
                           robot=robot, fps=fps, fmt=fmt, created_by=created_by)


class _Db:
    """The ``Database``-shaped handle the rollout service expects, over the viewer's sessions."""

    def __init__(self, session_scope: Any) -> None:
        self.session = session_scope


def run_rollout(session_scope: Any, settings: Any, checkpoint_id: int, skill_id: int,
                target: list[float]) -> dict[str, Any]:
    """One simulated episode of a checkpoint on a skill, stored for replay, exactly as
    POST /checkpoints/{id}/rollouts; returned as arrays the replay panel plays."""
    from app.services import rollouts as rollouts_service

    out = rollouts_service.run_rollout(_Db(session_scope), BlobStore(settings.blob_dir),
                                       checkpoint_id, skill_id, {"position": list(target)})
    return replay_arrays(out)


def stored_rollouts(session: Session, job_ids: list[int]) -> dict[int, list[dict[str, Any]]]:
    """Stored rollouts by checkpoint id, as GET /checkpoints/{id}/rollouts lists them."""
    from app.services import rollouts as rollouts_service

    return rollouts_service.rollouts_by_checkpoint(session, job_ids)


def stored_rollout(session: Session, settings: Any, rollout_id: int) -> dict[str, Any]:
    """A stored rollout as the arrays the replay panel plays (GET /rollouts/{id})."""
    from app.services import rollouts as rollouts_service

    return replay_arrays(rollouts_service.get_rollout(session, BlobStore(settings.blob_dir),
                                                      rollout_id))


def replay_arrays(out: dict[str, Any]) -> dict[str, Any]:
    """A stored rollout (frame dicts) as per-frame arrays: root pose, joints, link path, time,
    and the simulated object's pose when the skill has one."""
    frames = out.get("frames") or []
    if not frames:
        raise ValueError("the rollout recorded no frames")
    arrays = {
        **{k: v for k, v in out.items() if k != "frames"},
        "root_pos": [f["root_pos"] for f in frames],
        "root_quat": [f["root_quat"] for f in frames],
        "joint_pos": [f["joint_pos"] for f in frames],
        "link_path": [f["link_pos"] for f in frames],
        "t": [f.get("t", i / float(out.get("fps") or 50.0)) for i, f in enumerate(frames)],
        "target_position": (out.get("target") or {}).get("position"),
    }
    if all("object_pos" in f for f in frames):  # a skill with an object: the simulated one
        arrays["object_pos"] = [f["object_pos"] for f in frames]
        arrays["object_quat"] = [f.get("object_quat", [1.0, 0.0, 0.0, 0.0]) for f in frames]
    return arrays
