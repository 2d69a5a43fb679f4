"""Request and response bodies of the spine's routes (pydantic v2)."""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from fastapi import Path, Query
from pydantic import AfterValidator, BaseModel, ConfigDict, Field

MAX_ID = 2**31 - 1
MAX_JSON_DEPTH = 32

# path/query ids bounded so that no database sees an out-of-range integer
IdPath = Annotated[int, Path(ge=1, le=MAX_ID)]
Limit = Annotated[int, Query(ge=1, le=200)]
Cursor = Annotated[str | None, Query(max_length=20)]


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
# free text the database stores: PostgreSQL text columns refuse NUL, SQLite would keep it
NO_NUL = r"^[^\x00]*$"
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class JobCreate(Strict):
    kind: Annotated[str, Field(min_length=1, max_length=64)]
    skill_ids: Annotated[list[Annotated[int, Field(ge=1, le=MAX_ID)]], Field(max_length=64)] = []
    config: JsonDict = {}
    max_attempts: Annotated[int, Field(ge=1, le=20)] | None = None


class JobOut(BaseModel):
    id: int
    kind: str
    status: str
    progress: float
    message: str | None
    attempts: int
    max_attempts: int
    error: str | None
    result: dict[str, Any] | None
    config: dict[str, Any]
    skill_ids: list[int]
    cancel_requested: bool
    created_at: str | None
    started_at: str | None
    finished_at: str | None
    worker: str | int | None
    history: list[dict[str, Any]]


class JobPage(BaseModel):
    items: list[JobOut]
    next: str | None


class MetricOut(BaseModel):
    iteration: int
    values: dict[str, float]


class MetricsPage(BaseModel):
    items: list[MetricOut]


class TokenCreate(Strict):
    role: Literal["coach", "viewer", "worker", "admin"]
    name: Name | None = None


class TokenOut(BaseModel):
    id: int
    name: str
    role: str
    prefix: str
    created_at: str
    revoked_at: str | None
    token: str | None = None  # only in the response that created it


# --- worker protocol ---------------------------------------------------------------------------

KindName = Annotated[str, Field(min_length=1, max_length=64, pattern=NO_NUL)]


class WorkerRegister(Strict):
    name: Name
    hostname: Annotated[str, Field(max_length=200, pattern=NO_NUL)] | None = None
    kinds: Annotated[list[KindName], Field(max_length=100)] = []


class WorkerOut(BaseModel):
    id: int
    name: str
    lease_s: float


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
