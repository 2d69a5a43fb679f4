"""The ``evaluate`` job kind: SR/GSR and target errors of a checkpoint on its skills.

The worker side is worker/handlers/evaluate.py (skills/evaluate.py does the work). ``skill_ids``
picks skills of the checkpoint's library (empty: all of them); each must be one the checkpoint
was trained on, since the policy knows skills by their index in that library.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator
from sqlalchemy.orm import Session

from app.errors import Unprocessable
from storage.models import Checkpoint, Skill

KIND = "evaluate"


class Config(BaseModel):
    """What an evaluation runs (per skill: ``episodes`` targets in the goal region and as many
    in the region ``widen`` times as wide)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    checkpoint_id: int = Field(ge=1, description="the checkpoint to evaluate")
    episodes: int = Field(32, ge=1, le=1000, description="targets per skill and region")
    tolerance_m: float = Field(0.1, gt=0.0, le=1.0,
                               description="a hit: the link this close to the target")
    widen: float = Field(2.0, ge=1.0, le=10.0, description="GSR region width factor")
    lead_s: float = Field(1.0, ge=0.0, le=10.0,
                          description="episodes start this long before the window")
    num_envs: int = Field(32, ge=1, le=1024)
    seed: int = Field(0, ge=0, le=2**31 - 1)
    randomize: bool = Field(False, description="keep pushes and other randomisation on")
    mode: Literal["standard", "sweep", "throws"] = Field(
        "standard", description="'sweep': replay under scaled object properties, one at a "
        "time (SkillMimic's robustness table): the object success rate per value; 'throws': "
        "balls thrown at the library, the planner choosing and timing the skill: hit rate, "
        "contact error, chosen skills, prediction error, why each miss happened")
    sweep: dict[Literal["radius", "density", "restitution"], list[float]] | None = Field(
        None, description="sweep mode: the factors per property (default: radius x0.5-1.5, "
        "density x0.1-4, restitution x0.6-1.8)")

    throws: dict[str, Any] | None = Field(
        None, description="throws mode: the distribution (skills.throws.ThrowConfig: throws, "
        "speed, distance, height, lateral, aim ('region' | 'launcher'), elevation_deg, "
        "azimuth_deg, bounce, bounce_at, ball, tracker {rate_hz, noise_m, latency_s, dropout}, "
        "lead_s, tolerance_m); default: 20 throws at 3-6 m/s aimed into the goal regions")

    @field_validator("throws")
    @classmethod
    def _throws(cls, v: dict[str, Any] | None) -> dict[str, Any] | None:
        if v is None:
            return v
        from skills.throws import ThrowConfig

        return ThrowConfig.from_dict(v).to_dict()  # ValueError names the field: a 422

    @field_validator("sweep")
    @classmethod
    def _factors(cls, v: dict[str, list[float]] | None) -> dict[str, list[float]] | None:
        if v is None:
            return v
        for prop, factors in v.items():
            if not 1 <= len(factors) <= 20:
                raise ValueError(f"{prop}: give 1 to 20 factors")
            if any(not 0.01 <= f <= 100 for f in factors):
                raise ValueError(f"{prop}: factors must be in [0.01, 100]")
        return v


def checkpoint_skill_ids(session: Session, checkpoint: Checkpoint) -> list[int] | None:
    """The skill ids a checkpoint was trained on (its job's skills), if known."""
    from storage.models import Job

    job = session.get(Job, checkpoint.job_id)
    if job is None:
        return None
    return [int(i) for i in (job.skill_ids or [])]


def check(session: Session, skill_ids: list[int], config: dict[str, Any]) -> None:
    """The checkpoint exists, the skills exist and were part of its training."""
    ckpt = session.get(Checkpoint, config["checkpoint_id"])
    if ckpt is None:
        raise Unprocessable(f"checkpoint_id: checkpoint {config['checkpoint_id']} does not exist")
    for sid in skill_ids:
        if session.get(Skill, sid) is None:
            raise Unprocessable(f"skill_ids: skill {sid} does not exist")
    if config.get("mode") == "sweep":
        ids = skill_ids or checkpoint_skill_ids(session, ckpt) or []
        rows = [session.get(Skill, sid) for sid in ids]
        if ids and not any(r is not None and (r.object or {}).get("kind", "none") != "none"
                           for r in rows):
            raise Unprocessable("mode: a sweep scales the object, and none of the skills "
                                f"{ids} has one")
    trained = checkpoint_skill_ids(session, ckpt)
    if trained:
        extra = [s for s in skill_ids if s not in trained]
        if extra:
            raise Unprocessable(f"skill_ids: checkpoint {ckpt.id} was not trained on skills "
                                f"{extra} (its skills: {trained})")
