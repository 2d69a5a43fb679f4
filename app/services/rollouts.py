"""Evaluating checkpoints and recording single rollouts for replay.

A rollout runs one simulated episode of a checkpoint's policy for one skill and target (the
environment built as in training, randomisation off) and is stored as a ``rollout`` artifact:
per-frame root pose, joint angles and link position, the target, contact time and outcome.
It runs in the caller's thread (the route hands it to a thread pool); at most two run at once.
"""

from __future__ import annotations

import json
import threading
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.api.schemas import RolloutOut, RolloutSummary
from app.errors import NotFound, Unprocessable
from app.services import jobs as jobs_service
from app.services.checkpoints import add_artifact, get_checkpoint
from app.services.skills import load_motion
from storage.blobs import BlobStore
from storage.models import Artifact, Job

ROLLOUT = "rollout"
MAX_ID = 2**31 - 1  # ids are int32 in PostgreSQL; past int64 SQLite overflows
_running = threading.BoundedSemaphore(2)


def evaluate_checkpoint(session: Session, kinds: dict, checkpoint_id: int,
                        body: dict[str, Any], max_attempts: int,
                        created_by: int | None = None) -> Job:
    """Enqueue an ``evaluate`` job for the checkpoint (body: skill_ids + evaluate config)."""
    get_checkpoint(session, checkpoint_id)
    body = dict(body)
    skill_ids = body.pop("skill_ids", [])
    if not isinstance(skill_ids, list) or not all(
            isinstance(s, int) and not isinstance(s, bool) and 1 <= s <= MAX_ID
            for s in skill_ids):
        raise Unprocessable("skill_ids: must be a list of skill ids")
    if "checkpoint_id" in body and body["checkpoint_id"] != checkpoint_id:
        raise Unprocessable("checkpoint_id: the path names the checkpoint")
    body["checkpoint_id"] = checkpoint_id
    return jobs_service.create_job(session, kinds, "evaluate", skill_ids, body, max_attempts,
                                   created_by)


def run_rollout(db: Any, blobs: BlobStore, checkpoint_id: int, skill_id: int,
                target: dict[str, Any] | None, lead_s: float = 1.0) -> dict[str, Any]:
    """Simulate, store and return one rollout (``db``: app.db.Database)."""
    from skills.evaluate import policy_env, rollout
    from skills.motion import MotionError
    from skills.robots import RobotError
    from skills.train.checkpoint import CheckpointError

    with db.session() as session:
        ckpt = get_checkpoint(session, checkpoint_id)
        job_id, path = ckpt.job_id, blobs.path(ckpt.blob_sha)

        def motion_of(motion_id: int):  # type: ignore[no-untyped-def]
            return load_motion(session, motion_id, blobs)[1]

        with _running:
            try:
                env, policy, skills = policy_env(path, motion_of, num_envs=1, nthread=1)
            except (CheckpointError, MotionError, RobotError, ValueError) as exc:
                raise Unprocessable(f"checkpoint {checkpoint_id} cannot be replayed: {exc}"
                                    ) from exc
            try:
                ids = [s.id for s in skills]
                if skill_id not in ids:
                    raise Unprocessable(f"skill_id: checkpoint {checkpoint_id} was not trained "
                                        f"on skill {skill_id} (its skills: {ids})")
                k = ids.index(skill_id)
                try:
                    data = rollout(env, policy, k, skills[k], target, lead_s=lead_s)
                except ValueError as exc:
                    raise Unprocessable(str(exc)) from exc
            finally:
                env.close()
    data["checkpoint_id"] = checkpoint_id
    blob = json.dumps(data).encode()
    sha, size = blobs.put_bytes(blob)
    with db.session() as session:
        row = add_artifact(session, job_id, ROLLOUT,
                           f"rollout-c{checkpoint_id}-s{skill_id}.json", sha, size,
                           meta={"checkpoint_id": checkpoint_id, "skill_id": skill_id,
                                 "target": data["target"], "outcome": data["outcome"],
                                 "frames": len(data["frames"])})
        return RolloutOut.model_validate({**data, "id": row.id, "created_at": row.created_at}
                                         ).model_dump()


def _rollout_row(session: Session, rollout_id: int) -> Artifact:
    row = session.get(Artifact, rollout_id)
    if row is None or row.kind != ROLLOUT:
        raise NotFound(f"rollout {rollout_id} not found")
    return row


def get_rollout(session: Session, blobs: BlobStore, rollout_id: int) -> dict[str, Any]:
    row = _rollout_row(session, rollout_id)
    data = json.loads(blobs.path(row.blob_sha).read_bytes())
    return RolloutOut.model_validate({**data, "id": row.id, "created_at": row.created_at}
                                     ).model_dump()


def list_rollouts(session: Session, checkpoint_id: int) -> list[dict[str, Any]]:
    """Rollouts of a checkpoint (metadata only, newest first)."""
    ckpt = get_checkpoint(session, checkpoint_id)
    rows = session.execute(select(Artifact).where(Artifact.kind == ROLLOUT,
                                                  Artifact.job_id == ckpt.job_id)
                           .order_by(Artifact.id.desc())).scalars()
    return [RolloutSummary.model_validate({**r.meta, "id": r.id, "created_at": r.created_at}
                                          ).model_dump()
            for r in rows if (r.meta or {}).get("checkpoint_id") == checkpoint_id]


def rollouts_by_checkpoint(session: Session, job_ids: list[int], per_checkpoint: int = 50
                           ) -> dict[int, list[dict[str, Any]]]:
    """The stored rollouts of these jobs' checkpoints (metadata only, newest first), in one
    query: what the studio lists for replay, coach and viewer alike."""
    if not job_ids:
        return {}
    rows = session.execute(select(Artifact).where(Artifact.kind == ROLLOUT,
                                                  Artifact.job_id.in_(job_ids))
                           .order_by(Artifact.id.desc())).scalars()
    out: dict[int, list[dict[str, Any]]] = {}
    for r in rows:
        meta = r.meta or {}
        ck = meta.get("checkpoint_id")
        if not isinstance(ck, int) or len(out.get(ck, ())) >= per_checkpoint:
            continue
        out.setdefault(ck, []).append(RolloutSummary.model_validate(
            {**meta, "id": r.id, "created_at": r.created_at}).model_dump())
    return out
