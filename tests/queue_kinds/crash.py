"""Test-only job kind: the job process dies (signal or exit code) or raises a bug."""

from __future__ import annotations

import os
import signal
from typing import Literal

from pydantic import BaseModel, ConfigDict

KIND = "test_crash"


class Config(BaseModel):
    model_config = ConfigDict(extra="forbid")
    how: Literal["segv", "exit", "raise"] = "segv"


def run(ctx) -> dict | None:  # type: ignore[no-untyped-def]
    how = ctx.config["how"]
    if how == "segv":
        os.kill(os.getpid(), signal.SIGSEGV)
    if how == "exit":
        os._exit(3)
    raise ZeroDivisionError("the handler divided by zero")
