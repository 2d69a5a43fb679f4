"""Test-only job kind: sleeps in small steps (progress, metrics, cancel checks), echoes input."""

from __future__ import annotations

import os
import time
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

KIND = "test_echo"


class Config(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    value: Annotated[int, Field(ge=-1_000_000, le=1_000_000)] = 0
    sleep_s: Annotated[float, Field(ge=0, le=60)] = 0.0
    steps: Annotated[int, Field(ge=1, le=1000)] = 1
    fail: str | None = None
    ignore_cancel: bool = False
    mark_dir: Annotated[str, Field(max_length=500)] | None = None  # record each run there
    report: bool = True  # progress and metrics per step (off: the fastest possible job)


def run(ctx) -> dict | None:  # type: ignore[no-untyped-def]
    cfg = Config.model_validate(ctx.config)
    from worker.context import JobFailed

    if cfg.mark_dir:
        line = f"{ctx.job_id} {ctx.attempt} {os.getpid()}\n".encode()
        fd = os.open(os.path.join(cfg.mark_dir, "runs.log"), os.O_WRONLY | os.O_APPEND
                     | os.O_CREAT, 0o644)
        try:
            os.write(fd, line)  # one small O_APPEND write: atomic between processes
        finally:
            os.close(fd)
    for i in range(cfg.steps):
        if ctx.cancelled() and not cfg.ignore_cancel:
            return None
        time.sleep(cfg.sleep_s / cfg.steps)
        if cfg.report:
            ctx.progress((i + 1) / cfg.steps, f"step {i + 1}/{cfg.steps}")
            ctx.log_metrics(i, {"step": float(i), "value": float(cfg.value)})
    if cfg.fail:
        raise JobFailed(cfg.fail)
    return {"value": cfg.value, "pid": os.getpid(), "attempt": ctx.attempt,
            "workdir_exists": ctx.workdir.is_dir()}
