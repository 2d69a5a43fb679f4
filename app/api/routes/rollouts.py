"""Evaluation jobs and replayable rollouts of a checkpoint (docs/architecture.md, "REST API")."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Body
from starlette.concurrency import run_in_threadpool

from app.api.auth import CoachDep, ReaderDep
from app.api.deps import SessionDep, StateDep
from app.api.schemas import (
    AUTHED,
    WITH_BODY,
    IdPath,
    JobOut,
    JsonDict,
    RolloutCreate,
    RolloutOut,
    RolloutSummaryPage,
    problems,
)
from app.services import jobs as jobs_service
from app.services import rollouts as service

router = APIRouter(tags=["rollouts"], responses=problems(*AUTHED))


@router.post("/checkpoints/{checkpoint_id}/evaluate", status_code=202,
             summary="Evaluate a checkpoint (an evaluate job): SR, GSR, target errors",
             response_model=JobOut, responses=problems(*WITH_BODY, 404, 429))
def evaluate(checkpoint_id: IdPath, state: StateDep, session: SessionDep, who: CoachDep,
             body: JsonDict = Body(default_factory=dict)) -> dict[str, Any]:
    """body: ``skill_ids`` plus the evaluate job's config (app/jobkinds/evaluate.py)."""
    job = service.evaluate_checkpoint(session, state.job_kinds, checkpoint_id, body,
                                      state.settings.max_attempts, who.token_id)
    out = jobs_service.job_dict(session, job)
    session.commit()
    state.notifier.notify()
    return out


@router.post("/checkpoints/{checkpoint_id}/rollouts", status_code=201,
             summary="Simulate one episode for a skill and target, stored for replay",
             response_model=RolloutOut, responses=problems(*WITH_BODY, 404))
async def create_rollout(checkpoint_id: IdPath, body: RolloutCreate, state: StateDep,
                         _: CoachDep) -> dict[str, Any]:
    target = body.target.model_dump() if body.target is not None else None
    return await run_in_threadpool(service.run_rollout, state.db, state.blobs, checkpoint_id,
                                   body.skill_id, target, body.lead_s)


@router.get("/checkpoints/{checkpoint_id}/rollouts", summary="Rollouts of a checkpoint",
            response_model=RolloutSummaryPage, responses=problems(404))
def list_rollouts(checkpoint_id: IdPath, session: SessionDep, _: ReaderDep) -> dict[str, Any]:
    return {"items": service.list_rollouts(session, checkpoint_id), "next": None}


@router.get("/rollouts/{rollout_id}", summary="A stored rollout, frame by frame",
            response_model=RolloutOut, responses=problems(404))
def get_rollout(rollout_id: IdPath, state: StateDep, session: SessionDep,
                _: ReaderDep) -> dict[str, Any]:
    return service.get_rollout(session, state.blobs, rollout_id)
