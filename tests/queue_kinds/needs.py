"""Test-only job kind with what a job may need of its worker: device, backend, GPU memory.

Its needs come from the generic config keys (app.jobkinds.config_needs); the run echoes them.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

KIND = "test_needs"


class Config(BaseModel):
    model_config = ConfigDict(extra="forbid")
    device: Literal["cpu", "cuda"] = "cpu"
    backend: Literal["mujoco", "mjwarp"] = "mujoco"
    min_gpu_memory_mib: Annotated[int, Field(ge=1, le=10_000_000)] | None = None
    tag: Annotated[str, Field(max_length=100)] = ""


def run(ctx) -> dict | None:  # type: ignore[no-untyped-def]
    return {"device": ctx.config["device"], "backend": ctx.config["backend"],
            "tag": ctx.config["tag"]}
