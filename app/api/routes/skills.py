"""/skills: the skill library (docs/architecture.md, "REST API").

Bodies follow the Skill JSON layout."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Body, Query, Request, Response
from pydantic import BaseModel

from app.api.auth import CoachDep, ReaderDep
from app.api.deps import SessionDep, StateDep
from app.api.schemas import (
    AUTHED,
    WITH_BODY,
    Cursor,
    IdPath,
    SkillCreate,
    SkillOut,
    SkillPage,
    SkillPatch,
    problems,
    text_query,
)
from app.services import skills as service
from app.services.pagination import MAX_LIMIT

router = APIRouter(prefix="/skills", tags=["skills"], responses=problems(*AUTHED))


def _dump(model: BaseModel) -> dict[str, Any]:
    return model.model_dump(exclude_unset=True, exclude_none=False)


def _clean(d: dict[str, Any]) -> dict[str, Any]:
    """Drop nested None values so that the domain defaults apply to omitted goal fields."""
    out = dict(d)
    for key in ("goal", "object"):
        if isinstance(out.get(key), dict):
            out[key] = {k: v for k, v in out[key].items() if v is not None or k == "covariance"}
    return out


@router.post("", status_code=201, summary="Create a skill from a motion and its window",
             response_model=SkillOut, responses=problems(*WITH_BODY, 409))
def create_skill(request: Request, response: Response, body: SkillCreate, state: StateDep,
                 session: SessionDep, who: CoachDep) -> dict[str, Any]:
    out = service.create_skill(session, _clean(_dump(body)), state.blobs, who.token_id)
    session.commit()  # visible to the next request before this response is sent
    response.headers["Location"] = f"{request.url.path}/{out['id']}"
    return out


@router.get("", summary="List skills (paginated)", response_model=SkillPage)
def list_skills(session: SessionDep, _: ReaderDep, limit: int = Query(50, ge=1, le=MAX_LIMIT),
                cursor: Cursor = None,
                robot: str | None = text_query(100)) -> dict[str, Any]:
    return service.list_skills(session, limit=limit, cursor=cursor, robot=robot)


@router.get("/{skill_id}", summary="One skill, with its nominal interaction",
            response_model=SkillOut, responses=problems(404))
def get_skill(skill_id: IdPath, session: SessionDep, _: ReaderDep) -> dict[str, Any]:
    return service.get_skill(session, skill_id)


@router.patch("/{skill_id}", summary="Update a skill (re-validated, nominal recomputed)",
              response_model=SkillOut, responses=problems(*WITH_BODY, 404, 409))
def patch_skill(skill_id: IdPath, state: StateDep, session: SessionDep, _: CoachDep,
                body: SkillPatch = Body(...)) -> dict[str, Any]:
    patch = _clean(_dump(body))
    patch = {k: v for k, v in patch.items() if v is not None}
    out = service.update_skill(session, skill_id, patch, state.blobs)
    session.commit()
    return out


@router.delete("/{skill_id}", status_code=204, summary="Delete a skill not used by a job",
               response_class=Response, responses=problems(404, 409))
def delete_skill(skill_id: IdPath, session: SessionDep, _: CoachDep) -> Response:
    service.delete_skill(session, skill_id)
    session.commit()
    return Response(status_code=204)
