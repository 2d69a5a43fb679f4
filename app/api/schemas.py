"""Every request and response body of the REST API, and the problem+json error, in one place.

Request models are strict (``"num_envs": "8"`` or ``true`` is a 422 naming the field) and
refuse unknown fields; text that the database stores refuses NUL characters, which PostgreSQL
cannot store and SQLite would, so both databases answer the same. Response models are the
serialisers of the service layer (``XOut.model_validate(row).model_dump()``) and the schemas
of the OpenAPI document, so the document describes what the server answers.
"""

from __future__ import annotations

import math
from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import Path, Query
from pydantic import (
    AfterValidator,
    AliasChoices,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    computed_field,
    field_validator,
)

MAX_ID = 2**31 - 1
MAX_JSON_DEPTH = 32

# free text the database stores: PostgreSQL text columns refuse NUL, SQLite would keep it
NO_NUL = r"^[^\x00]*$"

# path/query ids bounded so that no database sees an out-of-range integer
IdPath = Annotated[int, Path(ge=1, le=MAX_ID)]
Limit = Annotated[int, Query(ge=1, le=200)]
Cursor = Annotated[str | None, Query(pattern=r"^[0-9]{0,12}$",
                                     description="the `next` of the page before")]


def text_query(max_length: int, description: str | None = None) -> Any:
    """A free-text query filter: bounded, and without NUL (422 on both databases)."""
    return Query(None, max_length=max_length, pattern=NO_NUL, description=description)


def check_json(value: Any, depth: int = 0) -> Any:
    """Reject what JSON columns cannot store faithfully: NaN/inf, NUL chars, lone surrogates,
    deep nesting."""
    if depth > MAX_JSON_DEPTH:
        raise ValueError(f"nested deeper than {MAX_JSON_DEPTH} levels")
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError("numbers must be finite (no NaN or infinity)")
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 2**53:
        raise ValueError("integers must be within +-2**53")
    if isinstance(value, str) and "\x00" in value:
        raise ValueError("strings must not contain NUL characters")
    if isinstance(value, str) and not value.isascii():
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:  # a lone surrogate (\ud800): no response could carry it
            raise ValueError("strings must be valid Unicode (no lone surrogates)") from None
    if isinstance(value, dict):
        for k, v in value.items():
            check_json(k, depth + 1)
            check_json(v, depth + 1)
    elif isinstance(value, list):
        for v in value:
            check_json(v, depth + 1)
    return value


JsonDict = Annotated[dict[str, Any], AfterValidator(check_json)]
Name = Annotated[str, Field(min_length=1, max_length=200, pattern=r"^[^\x00-\x1f]+$")]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


class Strict(BaseModel):
    """A request body: unknown fields and coerced types are refused (422 naming the field)."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


# --- common output types ------------------------------------------------------------------------

def _iso(value: Any) -> Any:
    """Timestamps as the API has always written them: naive UTC ISO 8601 plus "Z"."""
    return value.isoformat() + "Z" if isinstance(value, datetime) else value


Timestamp = Annotated[str, BeforeValidator(_iso), Field(examples=["2026-01-01T12:00:00Z"])]
Size = Annotated[int, Field(validation_alias=AliasChoices("size", "blob_size"),
                            description="bytes")]
Sha256 = Annotated[str, Field(validation_alias=AliasChoices("sha256", "blob_sha"))]


class Out(BaseModel):
    """A response body; built from a database row or a dict of the same fields."""

    model_config = ConfigDict(from_attributes=True)


class ValidationIssue(BaseModel):
    loc: list[str]
    msg: str
    type: str


class Problem(BaseModel):
    """An error (RFC 9457 problem details), served as ``application/problem+json``."""

    model_config = ConfigDict(extra="allow", json_schema_extra={"additionalProperties": True})
    type: str = "about:blank"
    title: str = Field(examples=["Unprocessable Entity"])
    status: int = Field(ge=400, le=599)
    detail: str = Field(description="what went wrong, naming the field or the resource")
    errors: list[ValidationIssue] | None = Field(
        None, description="each refused field (validation errors only)")


PROBLEM_MEDIA_TYPE = "application/problem+json"
_WHY = {
    400: "Malformed request (JSON or multipart syntax)",
    401: "Missing, unknown or revoked token",
    403: "The token's role may not do this",
    404: "No such resource",
    409: "Conflicts with the stored state",
    413: "Request body or upload too large",
    422: "A field or parameter is invalid (named in detail and errors)",
    429: "Too many requests or queued jobs for this token (see Retry-After)",
    503: "The database is unavailable or busy; retry",
}


def problems(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` for the error statuses a route answers, as problem+json."""
    out: dict[int | str, dict[str, Any]] = {}
    for status in statuses:
        entry: dict[str, Any] = {"description": _WHY[status], "content": {PROBLEM_MEDIA_TYPE: {
            "schema": {"$ref": "#/components/schemas/Problem"}}}}
        if status == 401:
            entry["headers"] = {"WWW-Authenticate": {"schema": {"type": "string"}}}
        if status == 429:
            entry["headers"] = {"Retry-After": {"schema": {"type": "integer"},
                                                "description": "seconds to wait"}}
        out[status] = entry
    return out


# what every route behind a token may answer (429: the per-token request rate); routers add
# 404/409/413 where they apply
AUTHED = (401, 403, 422, 429, 503)
WORKER_PROTOCOL = (401, 403, 422, 503)  # not rate limited: its pace is the protocol's
WITH_BODY = (400, 413)


class Page(Out):
    next: str | None = Field(description="cursor of the next page; null on the last")


# --- jobs ------------------------------------------------------------------------------------

class JobCreate(Strict):
    kind: Annotated[str, Field(min_length=1, max_length=64, pattern=NO_NUL)]
    skill_ids: Annotated[list[Annotated[int, Field(ge=1, le=MAX_ID)]], Field(max_length=64)] = []
    config: JsonDict = {}
    max_attempts: Annotated[int, Field(ge=1, le=20)] | None = None


class MetricOut(BaseModel):
    iteration: int
    values: dict[str, float]


class MetricsPage(BaseModel):
    items: list[MetricOut]


class JobNeeds(Out):
    """What a job needs of its worker, derived from its config when it was enqueued."""

    device: Literal["cpu", "cuda"]
    backend: str = Field(examples=["mujoco", "mjwarp"], description="physics backend")
    min_gpu_memory_mib: int | None = Field(None, description="device cuda: the smallest GPU "
                                           "memory that will do")
    gpus: int = Field(1, description="GPUs on one worker (a distributed train job)")


class JobOut(Out):
    id: int
    kind: str
    status: str = Field(examples=["queued", "running", "succeeded", "failed", "cancelled"])
    progress: float
    message: str | None
    attempts: int
    max_attempts: int
    error: str | None
    result: dict[str, Any] | None
    config: dict[str, Any]
    skill_ids: list[int]
    cancel_requested: bool
    created_at: Timestamp | None
    started_at: Timestamp | None
    finished_at: Timestamp | None
    worker: str | int | None = Field(None, validation_alias=AliasChoices("worker", "worker_id"),
                                     description="the worker's name (its id if unnamed)")
    history: list[dict[str, Any]]
    needs: JobNeeds
    waiting_reason: str | None = Field(None, description="a queued job that no live worker "
                                       "can run: why (e.g. needs device cuda and no live "
                                       "worker has a GPU); null otherwise")


class JobPage(Page):
    items: list[JobOut]


# --- tokens ----------------------------------------------------------------------------------

class TokenCreate(Strict):
    role: Literal["coach", "viewer", "worker", "admin"]
    name: Name | None = None


class TokenOut(Out):
    id: int
    name: str
    role: str
    prefix: str
    created_at: Timestamp
    revoked_at: Timestamp | None
    token: str | None = Field(None, description="the secret; only in the response that "
                              "created it")



# --- worker protocol ---------------------------------------------------------------------------

KindName = Annotated[str, Field(min_length=1, max_length=64, pattern=NO_NUL)]


BackendName = Annotated[str, Field(pattern=r"^[a-z][a-z0-9_]{0,31}$",
                                   examples=["mujoco", "mjwarp"])]


class GpuIn(Strict):
    name: Annotated[str, Field(min_length=1, max_length=200, pattern=NO_NUL)]
    memory_mib: Annotated[int, Field(ge=0, le=10_000_000)]


class ResourcesIn(Strict):
    """What a worker can run; a registration without it is a cpu-only "mujoco" worker."""

    cpus: Annotated[int, Field(ge=1, le=65_536)] | None = None
    gpus: Annotated[list[GpuIn], Field(max_length=64)] = []
    backends: Annotated[list[BackendName], Field(min_length=1, max_length=16)] = ["mujoco"]


class WorkerRegister(Strict):
    name: Name
    hostname: Annotated[str, Field(max_length=200, pattern=NO_NUL)] | None = None
    kinds: Annotated[list[KindName], Field(max_length=100)] = []
    resources: ResourcesIn | None = None


class WorkerOut(BaseModel):
    id: int
    name: str
    lease_s: float


class GpuOut(BaseModel):
    name: str
    memory_mib: int


class ResourcesOut(BaseModel):
    cpus: int | None = None
    gpus: list[GpuOut] = []
    backends: list[str] = ["mujoco"]


class WorkerInfo(Out):
    """A registered worker as GET /workers lists it."""

    id: int
    name: str
    hostname: str | None
    kinds: list[str]
    resources: Annotated[ResourcesOut, BeforeValidator(lambda v: v or {})] = Field(
        description="what it registered (a worker that registered none: cpu-only mujoco)")
    created_at: Timestamp
    last_seen_at: Timestamp
    seconds_since_seen: float | None = Field(None, description="since the last sign of life")
    alive: bool | None = Field(None, description="seen within the last lease (STUDIO_LEASE_S)")
    running_jobs: list[int] = []


class WorkerPage(Page):
    items: list[WorkerInfo]


class ClaimIn(Strict):
    worker_id: Annotated[int, Field(ge=1, le=MAX_ID)]
    kinds: Annotated[list[KindName], Field(max_length=100)] = []
    wait_s: Annotated[float, Field(ge=0, le=30, allow_inf_nan=False)] = 0.0


class ClaimOut(BaseModel):
    job: JobOut | None
    lease_s: float


class HeartbeatIn(Strict):
    worker_id: Annotated[int, Field(ge=1, le=MAX_ID)]
    progress: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] | None = None
    message: Annotated[str, Field(max_length=2000, pattern=NO_NUL)] | None = None


class HeartbeatOut(BaseModel):
    cancel: bool
    lease_s: float


class MetricIn(Strict):
    iteration: Annotated[int, Field(ge=0, le=MAX_ID)]
    values: Annotated[dict[Annotated[str, Field(max_length=100, pattern=NO_NUL)], FiniteFloat],
                      Field(max_length=500)]


class MetricsIn(Strict):
    worker_id: Annotated[int, Field(ge=1, le=MAX_ID)]
    items: Annotated[list[MetricIn], Field(max_length=10_000)]


class ReleaseIn(Strict):
    worker_id: Annotated[int, Field(ge=1, le=MAX_ID)]
    reason: Annotated[str, Field(max_length=2000, pattern=NO_NUL)] = "worker shut down"


class FinishIn(Strict):
    worker_id: Annotated[int, Field(ge=1, le=MAX_ID)]
    status: Literal["succeeded", "failed", "cancelled"]
    result: JsonDict | None = None
    error: Annotated[str, Field(max_length=20_000, pattern=NO_NUL)] | None = None


class StoredOut(BaseModel):
    stored: int = Field(description="metric rows stored")


# --- artifacts and checkpoints -------------------------------------------------------------------

class ArtifactOut(Out):
    id: int
    job_id: int | None
    kind: str = Field(examples=["report", "rollout", "keypoints", "plot"])
    name: str
    size: Size
    sha256: Sha256
    meta: dict[str, Any]
    created_at: Timestamp | None


class ArtifactPage(Page):
    items: list[ArtifactOut]


class CheckpointOut(Out):
    id: int
    job_id: int
    iteration: int
    name: str | None
    size: Size
    sha256: Sha256
    meta: dict[str, Any]
    created_at: Timestamp | None


class CheckpointPage(Page):
    items: list[CheckpointOut]


class UploadedArtifact(Out):
    """What a worker's upload became: a checkpoint, a motion or another artifact (the fields
    of CheckpointOut, MotionOut or ArtifactOut), with its ``kind``."""

    model_config = ConfigDict(extra="allow", json_schema_extra={"additionalProperties": True})
    id: int
    kind: str
    job_id: int | None
    size: Size
    sha256: Sha256
    created_at: Timestamp | None


# --- demos and motions ---------------------------------------------------------------------------

class DemoOut(Out):
    id: int
    name: str
    kind: str = Field(examples=["video", "motion"])
    status: str
    format: str | None
    robot: str | None
    filename: str | None
    fps: float | None
    frame_count: int | None
    width: int | None
    height: int | None
    duration_s: float | None
    codec: str | None
    motion_id: int | None
    size: Size
    sha256: Sha256
    error: str | None
    meta: dict[str, Any]
    created_at: Timestamp | None


class DemoPage(Page):
    items: list[DemoOut]


class MotionOut(Out):
    id: int
    name: str | None
    robot: str
    fps: float
    frame_count: int
    size: Size
    sha256: Sha256
    meta: dict[str, Any]
    report: dict[str, Any]
    demo_id: int | None
    job_id: int | None
    created_at: Timestamp | None

    @computed_field  # type: ignore[prop-decorator]
    @property
    def duration_s(self) -> float | None:
        return (self.frame_count - 1) / self.fps if self.fps else None


class MotionPage(Page):
    items: list[MotionOut]


FrameIndex = Annotated[int, Field(ge=0, le=MAX_ID, description="a frame of the motion (from 0)")]


class ContactMark(Strict):
    """Feet marked by hand on frames ``first..last``: they replace the contact detector."""

    first: FrameIndex
    last: FrameIndex
    foot: Literal["left", "right", "both"]
    state: Literal["planted", "airborne", "auto"]


class MendIn(Strict):
    """One edit of a motion on frames ``first..last``; a new motion is stored, the old one kept.

    ``trim`` keeps those frames; ``smooth`` smooths joints and root there over ``window_s``
    (default 0.2 s); ``resolve`` solves them again from the keypoint track, with ``contacts``
    marked by hand replacing the foot-contact detector; ``retime`` plays them ``factor`` times
    as slowly (below 1: faster), e.g. a release that needs more torque than the robot has;
    ``plant`` puts ``foot`` flat on the floor there and holds it (any motion, with or without
    a keypoint track: a recorded foot that hovers a centimetre above the floor)."""

    op: Literal["trim", "smooth", "resolve", "retime", "plant"]
    first: FrameIndex
    last: FrameIndex
    window_s: FiniteFloat | None = Field(None, gt=0, le=2.0, description="smooth only (s)")
    contacts: list[ContactMark] | None = Field(None, max_length=100,
                                               description="resolve only")
    factor: FiniteFloat | None = Field(None, ge=0.25, le=4.0,
                                       description="retime only: how many times as long")
    foot: Literal["left", "right", "both"] | None = Field(None, description="plant only")


class MendOut(MotionOut):
    """The new motion (its ``report`` recomputed after the edit) and the report before it."""

    report_before: dict[str, Any]


class RobotList(BaseModel):
    items: list[dict[str, Any]] = Field(description="each robot: name, available, reason, "
                                        "joints, bodies, interaction_links, description")


class Health(BaseModel):
    status: Literal["ok", "degraded"]
    version: str
    database: str


# --- skills --------------------------------------------------------------------------------------

Text100 = Annotated[str, Field(max_length=100, pattern=NO_NUL)]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]


class InteractionIn(Strict):
    link: Annotated[str, Field(min_length=1, max_length=100, pattern=NO_NUL,
                               examples=["right_hand"])]
    contact_frame: int = Field(ge=0, le=10_000_000)
    window: list[int] = Field(min_length=2, max_length=2, examples=[[30, 50]])


class GoalIn(Strict):
    offset_mean: Vec3 | None = None
    offset_std: Vec3 | None = None
    covariance: list[list[float]] | None = None
    confidence: float | None = None
    cone_deg: float | None = None
    time_jitter_s: float | None = None


class ObjectIn(Strict):
    kind: Text100 = Field("none", examples=["none", "ball", "box"])
    radius: float | None = None
    size: list[float] | None = None
    mass: float | None = None
    density: float | None = Field(None, description="kg/m^3, instead of mass")
    restitution: float | None = None
    friction: float | None = None
    position: list[float] | None = Field(None, description="where the coach placed it "
                                         "(motion coordinates, m), for a motion without an "
                                         "object channel")
    success: Text100 = Field("none", examples=["none", "pickup", "layup", "dribble", "placed"])


SkillName = Annotated[str, Field(min_length=1, max_length=100, pattern=r"^[^\x00-\x1f]+$")]


class SkillCreate(Strict):
    """A new skill: the robot is the motion's; the nominal interaction is computed."""

    name: SkillName
    motion_id: int = Field(ge=1, le=MAX_ID)  # bounded: SQLite overflows past int64
    robot: Text100 | None = None
    interaction: InteractionIn
    goal: GoalIn | None = None
    object: ObjectIn | None = None
    reward_scale: float = 1.0


class SkillPatch(Strict):
    """A partial update; nested objects merge field by field."""

    name: SkillName | None = None
    motion_id: int | None = Field(None, ge=1, le=MAX_ID)
    interaction: JsonDict | None = None
    goal: GoalIn | None = None
    object: ObjectIn | None = None
    reward_scale: float | None = None


class SkillOut(Out):
    """The Skill JSON layout plus timestamps."""

    id: int
    name: str
    robot: str
    motion_id: int
    interaction: dict[str, Any]
    goal: dict[str, Any]
    object: dict[str, Any]
    nominal: Annotated[dict[str, Any] | None, BeforeValidator(lambda v: v or None)] = Field(
        description="the nominal interaction read off the motion (null until computed)")
    reward_scale: float
    created_at: Timestamp | None
    updated_at: Timestamp | None


class SkillPage(Page):
    items: list[SkillOut]


# --- evaluation and rollouts -----------------------------------------------------------------

class TargetIn(Strict):
    """An explicit interaction target (world frame of the motion, like the skill's nominal)."""

    position: Vec3
    direction: Vec3 | None = None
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


class RolloutCreate(Strict):
    skill_id: int = Field(ge=1, le=MAX_ID)
    target: TargetIn | None = Field(None, description="omitted: the skill's nominal target")
    lead_s: float = Field(1.0, ge=0.0, le=10.0)


class RolloutSummary(Out):
    """A stored rollout's metadata (GET /checkpoints/{id}/rollouts)."""

    model_config = ConfigDict(extra="allow", json_schema_extra={"additionalProperties": True})
    id: int
    created_at: Timestamp | None
    checkpoint_id: int
    skill_id: int
    target: dict[str, Any]
    outcome: dict[str, Any]
    frames: int


class RolloutSummaryPage(Page):
    items: list[RolloutSummary]


class RolloutOut(Out):
    """One simulated episode, frame by frame, for replay."""

    model_config = ConfigDict(extra="allow", json_schema_extra={"additionalProperties": True})
    id: int
    created_at: Timestamp | None
    checkpoint_id: int
    skill_id: int
    skill: str
    link: str
    fps: float
    target: dict[str, Any]
    contact_time_s: float
    outcome: dict[str, Any]
    object: dict[str, Any]
    joint_names: list[str]
    frames: list[dict[str, Any]]
