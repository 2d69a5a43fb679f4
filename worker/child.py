"""The child process that runs one job: imports the handler, runs it, reports the outcome.

Started from multiprocessing's fork server (a clean process that preloads this module), so a
handler's threads, CUDA state or crashes never leak into the worker loop. The outcome goes
back over a pipe as a small tuple.
"""

from __future__ import annotations

import importlib
import json
import os
import shutil
import threading
import time
import traceback
from pathlib import Path
from typing import Any

from worker.context import JobContext, JobFailed, JobLost


def _describe(exc: BaseException) -> str:
    tb = traceback.format_exception(type(exc), exc, exc.__traceback__)
    tail = "".join(tb[-3:])[-1500:]
    return f"{type(exc).__name__}: {exc}\n{tail}"


def _exit_with_parent(parent_pid: int, workdir: Path, interval_s: float = 0.5) -> None:
    """If the worker dies (even by SIGKILL) its job must stop too, or the job's own progress
    heartbeats would keep renewing a lease that nobody can finish. The job folder goes with
    it: the dead worker cannot remove it any more (the next worker's sweep would)."""

    def leave() -> None:
        shutil.rmtree(workdir, ignore_errors=True)
        os._exit(70)

    first_ppid = os.getppid()  # the fork server, which exits with the worker

    def watch() -> None:
        while True:
            time.sleep(interval_s)
            try:
                os.kill(parent_pid, 0)
            except ProcessLookupError:
                leave()
            except PermissionError:
                pass
            if os.getppid() != first_ppid:
                leave()

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def run_child(spec: dict[str, Any], conn: Any, cancel_event: Any) -> None:
    """Entry point of the child: ``spec`` holds the job and the server address."""
    _exit_with_parent(spec["parent_pid"], Path(spec["workdir"]))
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
