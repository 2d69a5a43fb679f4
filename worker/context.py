"""JobContext: what a job handler sees, inside its child process (interfaces: "Worker handlers").

Everything goes over HTTP to the server with the worker's token (app/http_client.py, the
client the CLI uses too); nothing touches the database.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx

from app.http_client import (  # noqa: F401 (re-exported: the worker's HTTP part)
    RETRY_FOR_S,
    RETRY_STATUS,
    ServerError,
    api_client,
    download,
    raise_for_problem,
    with_retries,
)

PROGRESS_MIN_INTERVAL_S = 0.25


class JobFailed(Exception):
    """Raise from a handler to fail the job with this message (no traceback)."""


class JobLost(Exception):
    """The server no longer lets this worker run the job (lease expired or cancelled)."""


@dataclass
class JobContext:
    """The handler's view of its job: config, scratch dir, progress, metrics, files."""

    job_id: int
    kind: str
    config: dict[str, Any]
    skill_ids: list[int]
    attempt: int
    workdir: Path
    server: str
    token: str
    worker_id: int
    cancel_event: Any = None  # multiprocessing.Event set by the parent on cancel
    _client: httpx.Client | None = field(default=None, repr=False)
    _last_progress: float = field(default=0.0, repr=False)
    _pending_progress: tuple[float, str] | None = field(default=None, repr=False)
    _cancel_seen: bool = field(default=False, repr=False)

    @property
    def client(self) -> httpx.Client:
        if self._client is None:
            self._client = api_client(self.server, self.token)
        return self._client

    def close(self) -> None:
        self.flush_progress()
        if self._client is not None:
            self._client.close()

    # --- progress and metrics ---------------------------------------------------------------

    def progress(self, fraction: float, message: str = "") -> None:
        """Report progress in [0, 1] (sent at most every 0.25 s; the last one is kept)."""
        fraction = min(1.0, max(0.0, float(fraction))) if fraction == fraction else 0.0
        self._pending_progress = (fraction, message)
        if time.monotonic() - self._last_progress >= PROGRESS_MIN_INTERVAL_S:
            self.flush_progress()

    def flush_progress(self) -> None:
        if self._pending_progress is None:
            return
        fraction, message = self._pending_progress
        self._pending_progress = None
        self._last_progress = time.monotonic()
        body: dict[str, Any] = {"worker_id": self.worker_id, "progress": fraction}
        if message:
            body["message"] = message[:2000]
        resp = with_retries(lambda: self.client.post(f"worker/jobs/{self.job_id}/heartbeat",
                                                     json=body))
        if resp.status_code == 409:
            raise JobLost(f"job {self.job_id} is no longer ours")
        raise_for_problem(resp)
        if resp.json().get("cancel"):
            self._cancel_seen = True

    def log_metrics(self, iteration: int, values: dict[str, float]) -> None:
        """Store one iteration's metrics (floats; NaN/inf are refused by the server)."""
        items = [{"iteration": int(iteration),
                  "values": {str(k): float(v) for k, v in values.items()}}]
        body = {"worker_id": self.worker_id, "items": items}
        resp = with_retries(lambda: self.client.post(f"worker/jobs/{self.job_id}/metrics",
                                                     json=body))
        if resp.status_code == 409:
            raise JobLost(f"job {self.job_id} is no longer ours")
        raise_for_problem(resp)

    def cancelled(self) -> bool:
        """True once the job was cancelled: stop at the next safe point and return."""
        if self._cancel_seen:
            return True
        return bool(self.cancel_event is not None and self.cancel_event.is_set())

    # --- reading from the server ------------------------------------------------------------

    def get_json(self, path: str) -> Any:
        resp = with_retries(lambda: self.client.get(path.lstrip("/")))
        raise_for_problem(resp)
        return resp.json()

    def download(self, path: str, dest: Path) -> Path:
        """Stream GET /api/v1/<path> into ``dest`` (written to a temporary name first)."""
        download(self.client, path, Path(dest))
        return Path(dest)

    def latest_checkpoint(self) -> dict[str, Any] | None:
        """This job's newest checkpoint ({id, iteration, ...}) or None (for resume)."""
        return self.get_json(f"worker/jobs/{self.job_id}/latest-checkpoint")

    # --- writing artifacts ------------------------------------------------------------------

    def upload_artifact(self, path: Path, kind: str, name: str,
                        meta: dict[str, Any] | None = None) -> dict[str, Any]:
        """Upload a file produced by the job. kind "checkpoint" needs meta["iteration"];
        "motion" is validated as an .npz Motion (meta["demo_id"] links its demo)."""
        data = {"worker_id": str(self.worker_id), "kind": kind, "name": name,
                "meta": json.dumps(meta or {})}

        def send() -> httpx.Response:
            with open(path, "rb") as f:
                return self.client.post(f"worker/jobs/{self.job_id}/artifacts", data=data,
                                        files={"file": (Path(path).name, f,
                                                        "application/octet-stream")})

        resp = with_retries(send)
        if resp.status_code == 409:
            raise JobLost(f"job {self.job_id} is no longer ours")
        raise_for_problem(resp)
        return resp.json()
