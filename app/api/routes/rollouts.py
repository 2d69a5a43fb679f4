"""Evaluation jobs and replayable rollouts of a checkpoint (docs/architecture.md, "REST API")."""

from __future__ import annotations

import math
from typing import Any

from fastapi import APIRouter, Body, Depends, Request
from pydantic import BaseModel, ConfigDict, Field, field_validator
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from app.api.auth import Principal, require_coach, require_reader
from app.api.deps import get_session, get_state
from app.api.schemas import IdPath
from app.services import jobs as jobs_service
from app.services import rollouts as service

router = APIRouter(tags=["rollouts"])


class TargetIn(BaseModel):
    """An explicit interaction target (world frame of the motion, like the skill's nominal)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    position: list[float] = Field(min_length=3, max_length=3)
    direction: list[float] | None = Field(None, min_length=3, max_length=3)
    time_offset_s: float = Field(0.0, ge=-5.0, le=5.0)

    @field_validator("position")
    @classmethod
    def _near(cls, v: list[float]) -> list[float]:
        if any(abs(x) > 100.0 for x in v):
            raise ValueError("target position must be within 100 m")
        return v

    @field_validator("direction")
    @classmethod
    def _unit(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and math.sqrt(sum(x * x for x in v)) < 1e-6:
            raise ValueError("direction must be a non-zero vector")
        return v


class RolloutCreate(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    skill_id: int = Field(ge=1, le=2**31 - 1)
    target: TargetIn | None = Field(None, description="omitted: the skill's nominal target")
    lead_s: float = Field(1.0, ge=0.0, le=10.0)


@router.post("/checkpoints/{checkpoint_id}/evaluate", status_code=202,
             summary="Evaluate a checkpoint (an evaluate job): SR, GSR, target errors")
def evaluate(checkpoint_id: IdPath, request: Request,
             body: dict[str, Any] = Body(default_factory=dict),
             session: Session = Depends(get_session),
             who: Principal = Depends(require_coach)) -> dict[str, Any]:
    state = get_state(request)
    job = service.evaluate_checkpoint(session, state.job_kinds, checkpoint_id, body,
                                      state.settings.max_attempts, who.token_id)
    out = jobs_service.job_dict(session, job)
    session.commit()
    state.notifier.notify()
    return out


@router.post("/checkpoints/{checkpoint_id}/rollouts", status_code=201,
             summary="Simulate one episode for a skill and target, stored for replay")
async def create_rollout(checkpoint_id: IdPath, body: RolloutCreate, request: Request,
                         _: Principal = Depends(require_coach)) -> dict[str, Any]:
    state = get_state(request)
    target = body.target.model_dump() if body.target is not None else None
    return await run_in_threadpool(service.run_rollout, state.db, state.blobs, checkpoint_id,
                                   body.skill_id, target, body.lead_s)


@router.get("/checkpoints/{checkpoint_id}/rollouts", summary="Rollouts of a checkpoint")
def list_rollouts(checkpoint_id: IdPath, session: Session = Depends(get_session),
                  _: Principal = Depends(require_reader)) -> dict[str, Any]:
    return {"items": service.list_rollouts(session, checkpoint_id), "next": None}


@router.get("/rollouts/{rollout_id}", summary="A stored rollout, frame by frame")
def get_rollout(rollout_id: IdPath, request: Request, session: Session = Depends(get_session),
                _: Principal = Depends(require_reader)) -> dict[str, Any]:
    return service.get_rollout(session, get_state(request).blobs, rollout_id)
