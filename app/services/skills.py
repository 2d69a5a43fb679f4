"""The skill library: create, list, read, update and delete skills (API and viewer share it).

A skill is validated against its motion and robot by ``skills.skill.build_skill``, which also
reads the nominal interaction off the motion with MuJoCo; domain refusals become 422 with the
offending field named, a duplicate name 409, a skill still used by an unfinished job 409.
"""

from __future__ import annotations

import io
from typing import Any

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.api.schemas import SkillOut
from app.errors import BadRequest, Conflict, NotFound, Unprocessable
from app.settings import get_settings
from skills.goals import GoalError
from skills.motion import Motion, MotionError
from skills.robots import get_robot
from skills.robots.base import RobotError
from skills.skill import Skill, build_skill
from storage import models
from storage.blobs import BlobStore

from .pagination import page

FIELDS = {"name", "motion_id", "robot", "interaction", "goal", "object", "reward_scale"}
NESTED = ("interaction", "goal", "object")


def blob_store() -> BlobStore:
    return BlobStore(get_settings().blob_dir)


def skill_from_row(row: models.Skill) -> Skill:
    """The domain Skill of a stored row."""
    return Skill.from_dict(_row_dict(row))


def _row_dict(row: models.Skill) -> dict[str, Any]:
    return {"id": row.id, "name": row.name, "robot": row.robot, "motion_id": row.motion_id,
            "interaction": row.interaction, "goal": row.goal, "object": row.object,
            "nominal": row.nominal or None, "reward_scale": row.reward_scale}


def skill_out(row: models.Skill) -> dict[str, Any]:
    """The REST representation: the Skill JSON layout plus timestamps."""
    return SkillOut.model_validate(row).model_dump()


def load_motion(session: Session, motion_id: Any, blobs: BlobStore | None = None,
                ) -> tuple[models.Motion, Motion]:
    """The motion row and its decoded file; 422 when the id names no usable motion."""
    if isinstance(motion_id, bool) or not isinstance(motion_id, int):
        raise Unprocessable("motion_id: must be an integer id")
    row = session.get(models.Motion, motion_id)
    if row is None:
        raise Unprocessable(f"motion_id: no motion {motion_id}")
    blobs = blobs or blob_store()
    try:
        data = blobs.path(row.blob_sha).read_bytes()
        motion = Motion.load(io.BytesIO(data))
    except (OSError, MotionError) as exc:
        raise Unprocessable(f"motion_id: motion {motion_id} cannot be read: {exc}") from exc
    return row, motion


def _build(session: Session, payload: dict[str, Any], blobs: BlobStore | None,
           skill_id: int | None = None) -> Skill:
    unknown = set(payload) - FIELDS
    if unknown:
        raise Unprocessable(f"unknown field(s) {sorted(unknown)}")
    for key in ("name", "motion_id", "interaction"):
        if payload.get(key) is None:
            raise Unprocessable(f"{key}: is required")
    motion_row, motion = load_motion(session, payload["motion_id"], blobs)
    robot_name = payload.get("robot") or motion_row.robot
    if robot_name != motion_row.robot:
        raise Unprocessable(f"robot: motion {motion_row.id} is for robot {motion_row.robot!r}, "
                            f"not {robot_name!r}")
    try:
        robot = get_robot(robot_name)
    except RobotError as exc:
        raise Unprocessable(f"robot: {exc}") from exc
    try:
        return build_skill(
            name=payload["name"], robot=robot, motion=motion,
            interaction=payload["interaction"], goal=payload.get("goal"),
            obj=payload.get("object"), reward_scale=payload.get("reward_scale", 1.0),
            motion_id=motion_row.id, skill_id=skill_id)
    except (GoalError, MotionError, RobotError) as exc:
        raise Unprocessable(str(exc)) from exc


def _store(row: models.Skill, skill: Skill) -> None:
    d = skill.to_dict()
    row.name = d["name"]
    row.robot = d["robot"]
    row.motion_id = d["motion_id"]
    row.interaction = d["interaction"]
    row.goal = d["goal"]
    row.object = d["object"]
    row.nominal = d["nominal"]
    row.reward_scale = d["reward_scale"]


def _name_taken(session: Session, name: str, other_than: int | None = None) -> bool:
    q = select(models.Skill.id).where(models.Skill.name == name)
    if other_than is not None:
        q = q.where(models.Skill.id != other_than)
    return session.execute(q).first() is not None


def _flush(session: Session, name: str) -> None:
    try:
        session.flush()
    except IntegrityError as exc:  # a concurrent insert of the same name
        session.rollback()
        raise Conflict(f"name: a skill named {name!r} already exists") from exc


def create_skill(session: Session, payload: dict[str, Any],
                 blobs: BlobStore | None = None, created_by: int | None = None
                 ) -> dict[str, Any]:
    """Validate, compute the nominal interaction, store; returns the REST representation.
    ``created_by``: the token that asked (REST and studio alike)."""
    if not isinstance(payload, dict):
        raise BadRequest("body must be a JSON object")
    skill = _build(session, payload, blobs)
    if _name_taken(session, skill.name):
        raise Conflict(f"name: a skill named {skill.name!r} already exists")
    row = models.Skill(created_by=created_by)
    _store(row, skill)
    session.add(row)
    _flush(session, skill.name)
    return skill_out(row)


def get_row(session: Session, skill_id: int) -> models.Skill:
    row = session.get(models.Skill, skill_id)
    if row is None:
        raise NotFound(f"no skill {skill_id}")
    return row


def get_skill(session: Session, skill_id: int) -> dict[str, Any]:
    return skill_out(get_row(session, skill_id))


def get_skills(session: Session, skill_ids: list[int]) -> list[Skill]:
    """Domain skills for ids (in the order given); 422 naming the first unknown id."""
    out = []
    for sid in skill_ids:
        row = session.get(models.Skill, sid)
        if row is None:
            raise Unprocessable(f"skill_ids: no skill {sid}")
        out.append(skill_from_row(row))
    return out


def list_skills(session: Session, limit: int = 50, cursor: str | None = None,
                robot: str | None = None) -> dict[str, Any]:
    """A page of skills, newest first: ``{items, next}`` (``next`` is the cursor of the rest)."""
    stmt = select(models.Skill)
    if robot:
        stmt = stmt.where(models.Skill.robot == robot)
    rows, nxt = page(session, stmt, models.Skill.id, limit, cursor)
    return {"items": [skill_out(r) for r in rows], "next": nxt}


def update_skill(session: Session, skill_id: int, patch: dict[str, Any],
                 blobs: BlobStore | None = None) -> dict[str, Any]:
    """Apply a partial update (nested objects merge field by field) and re-validate."""
    if not isinstance(patch, dict):
        raise BadRequest("body must be a JSON object")
    row = get_row(session, skill_id)
    unknown = set(patch) - FIELDS
    if unknown:
        raise Unprocessable(f"unknown field(s) {sorted(unknown)}")
    current = _row_dict(row)
    merged: dict[str, Any] = {k: current[k] for k in FIELDS if k in current}
    for key, value in patch.items():
        if key in NESTED and isinstance(value, dict) and isinstance(merged.get(key), dict):
            if key == "object" and value.get("kind", merged[key].get("kind")) != \
                    merged[key].get("kind"):
                merged[key] = value  # a new kind replaces the whole object
            else:
                merged[key] = {**merged[key], **value}
        else:
            merged[key] = value
    if "motion_id" in patch and "robot" not in patch:
        merged.pop("robot", None)  # the new motion decides the robot
    skill = _build(session, merged, blobs, skill_id=row.id)
    if _name_taken(session, skill.name, other_than=row.id):
        raise Conflict(f"name: a skill named {skill.name!r} already exists")
    _store(row, skill)
    _flush(session, skill.name)
    return skill_out(row)


def jobs_using(session: Session, skill_id: int) -> list[int]:
    """Ids of unfinished jobs whose skill list holds this skill."""
    rows = session.execute(select(models.Job.id, models.Job.skill_ids).where(
        models.Job.status.in_(("queued", "running")))).all()
    return [jid for jid, ids in rows if skill_id in (ids or [])]


def delete_skill(session: Session, skill_id: int) -> None:
    row = get_row(session, skill_id)
    busy = jobs_using(session, skill_id)
    if busy:
        raise Conflict(f"skill {skill_id} is used by unfinished job(s) {busy}; cancel them first",
                       jobs=busy)
    session.delete(row)
    session.flush()
