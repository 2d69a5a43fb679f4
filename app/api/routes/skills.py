"""/skills: the skill library (docs/architecture.md, "REST API").

Bodies follow the Skill JSON layout."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Body, Depends, Query, Request, Response
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy.orm import Session

from app.api.auth import Principal, require_coach, require_reader
from app.api.deps import get_session, get_state
from app.api.schemas import MAX_ID, IdPath
from app.services import skills as service
from app.services.pagination import MAX_LIMIT

router = APIRouter(prefix="/skills", tags=["skills"])

_NUM = {"allow_inf_nan": False}


class InteractionIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    link: str = Field(min_length=1, max_length=100, examples=["right_hand"])
    contact_frame: int = Field(ge=0, le=10_000_000)
    window: list[int] = Field(min_length=2, max_length=2, examples=[[30, 50]])


class GoalIn(BaseModel):
    model_config = ConfigDict(extra="forbid", **_NUM)
    offset_mean: list[float] | None = Field(None, min_length=3, max_length=3)
    offset_std: list[float] | None = Field(None, min_length=3, max_length=3)
    covariance: list[list[float]] | None = None
    confidence: float | None = None
    cone_deg: float | None = None
    time_jitter_s: float | None = None


class ObjectIn(BaseModel):
    model_config = ConfigDict(extra="forbid", **_NUM)
    kind: str = Field("none", examples=["none", "ball", "box"])
    radius: float | None = None
    size: list[float] | None = None
    mass: float | None = None
    density: float | None = Field(None, description="kg/m^3, instead of mass")
    restitution: float | None = None
    friction: float | None = None
    position: list[float] | None = Field(None, description="where the coach placed it "
                                         "(motion coordinates, m), for a motion without an "
                                         "object channel")
    success: str = Field("none", examples=["none", "pickup", "layup", "dribble", "placed"])


class SkillCreate(BaseModel):
    """A new skill: the robot is the motion's; the nominal interaction is computed."""

    model_config = ConfigDict(extra="forbid", **_NUM)
    name: str = Field(min_length=1, max_length=100)
    motion_id: int = Field(ge=1, le=MAX_ID)  # bounded: SQLite overflows past int64
    robot: str | None = None
    interaction: InteractionIn
    goal: GoalIn | None = None
    object: ObjectIn | None = None
    reward_scale: float = 1.0


class SkillPatch(BaseModel):
    """A partial update; nested objects merge field by field."""

    model_config = ConfigDict(extra="forbid", **_NUM)
    name: str | None = Field(None, min_length=1, max_length=100)
    motion_id: int | None = Field(None, ge=1, le=MAX_ID)
    interaction: dict[str, Any] | None = None
    goal: GoalIn | None = None
    object: ObjectIn | None = None
    reward_scale: float | None = None


def _dump(model: BaseModel) -> dict[str, Any]:
    return model.model_dump(exclude_unset=True, exclude_none=False)


def _clean(d: dict[str, Any]) -> dict[str, Any]:
    """Drop nested None values so that the domain defaults apply to omitted goal fields."""
    out = dict(d)
    for key in ("goal", "object"):
        if isinstance(out.get(key), dict):
            out[key] = {k: v for k, v in out[key].items() if v is not None or k == "covariance"}
    return out


@router.post("", status_code=201, summary="Create a skill from a motion and its window")
def create_skill(request: Request, response: Response, body: SkillCreate,
                 session: Session = Depends(get_session),
                 _: Principal = Depends(require_coach)) -> dict[str, Any]:
    out = service.create_skill(session, _clean(_dump(body)), get_state(request).blobs)
    session.commit()  # visible to the next request before this response is sent
    response.headers["Location"] = f"{request.url.path}/{out['id']}"
    return out


@router.get("", summary="List skills (paginated)")
def list_skills(limit: int = Query(50, ge=1, le=MAX_LIMIT),
                cursor: str | None = Query(None, max_length=40),
                robot: str | None = Query(None, max_length=100),
                session: Session = Depends(get_session),
                _: Principal = Depends(require_reader)) -> dict[str, Any]:
    return service.list_skills(session, limit=limit, cursor=cursor, robot=robot)


@router.get("/{skill_id}", summary="One skill, with its nominal interaction")
def get_skill(skill_id: IdPath, session: Session = Depends(get_session),
              _: Principal = Depends(require_reader)) -> dict[str, Any]:
    return service.get_skill(session, skill_id)


@router.patch("/{skill_id}", summary="Update a skill (re-validated, nominal recomputed)")
def patch_skill(request: Request, skill_id: IdPath, body: SkillPatch = Body(...),
                session: Session = Depends(get_session),
                _: Principal = Depends(require_coach)) -> dict[str, Any]:
    patch = _clean(_dump(body))
    patch = {k: v for k, v in patch.items() if v is not None}
    out = service.update_skill(session, skill_id, patch, get_state(request).blobs)
    session.commit()
    return out


@router.delete("/{skill_id}", status_code=204, summary="Delete a skill not used by a job")
def delete_skill(skill_id: IdPath, session: Session = Depends(get_session),
                 _: Principal = Depends(require_coach)) -> Response:
    service.delete_skill(session, skill_id)
    session.commit()
    return Response(status_code=204)
