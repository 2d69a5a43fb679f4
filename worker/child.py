"""The child process that runs one job: imports the handler, runs it, reports the outcome.

Started with multiprocessing's spawn method, so a handler's threads, CUDA state or crashes
never leak into the worker loop. The outcome goes back over a pipe as a small tuple.
"""

from __future__ import annotations

import importlib
import json
import traceback
from pathlib import Path
from typing import Any

from worker.context import JobContext, JobFailed, JobLost


def _describe(exc: BaseException) -> str:
    tb = traceback.format_exception(type(exc), exc, exc.__traceback__)
    tail = "".join(tb[-3:])[-1500:]
    return f"{type(exc).__name__}: {exc}\n{tail}"


def run_child(spec: dict[str, Any], conn: Any, cancel_event: Any) -> None:
    """Entry point of the child: ``spec`` holds the job and the server address."""
    ctx = JobContext(job_id=spec["job_id"], kind=spec["kind"], config=spec["config"],
                     skill_ids=spec["skill_ids"], attempt=spec["attempt"],
                     workdir=Path(spec["workdir"]), server=spec["server"],
                     token=spec["token"], worker_id=spec["worker_id"],
                     cancel_event=cancel_event)
    outcome: tuple[str, Any]
    try:
        module = importlib.import_module(spec["module"])
        result = module.run(ctx)
        if result is not None and not isinstance(result, dict):
            raise JobFailed(f"handler returned {type(result).__name__}, not a dict or None")
        try:
            json.dumps(result, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise JobFailed(f"handler result is not plain JSON: {exc}") from exc
        ctx.close()
        outcome = ("cancelled", None) if ctx.cancelled() else ("succeeded", result)
    except JobFailed as exc:
        outcome = ("failed", str(exc) or "job failed")
    except JobLost as exc:
        outcome = ("lost", str(exc))
    except BaseException as exc:  # the handler's bug becomes the job's error message
        outcome = ("cancelled", None) if ctx.cancelled() else ("failed", _describe(exc))
    try:
        conn.send(outcome)
    finally:
        conn.close()
