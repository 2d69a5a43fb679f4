"""The worker loop: register, claim over HTTP, run each job in a child process, heartbeat,
finish. ``studio worker --server URL --token T`` runs it.

Each slot (``concurrency``) is a thread that long-polls ``/worker/claim``, starts the job's
child process (multiprocessing's forkserver: a clean interpreter per job, never a fork of the
threaded worker), and heartbeats every lease/3 seconds while it runs. The heartbeat answer carries
cancellation: the slot sets the child's cancel event, waits a short grace period for the
handler to return, then sends SIGTERM and finally SIGKILL. A child that crashes fails its job
with the exit reason; the worker lives on.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import shutil
import signal
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx

from worker.child import run_child
from worker.context import ServerError, api_client, raise_for_problem
from worker.handlers import discover
from worker.resources import detect
from worker.workroot import WorkRoot, default_root

log = logging.getLogger("studio.worker")


@dataclass
class WorkerConfig:
    server: str
    token: str
    kinds: list[str] | None = None  # None: every installed handler
    concurrency: int = 1
    name: str = field(default_factory=lambda: f"{socket.gethostname()}-{os.getpid()}")
    workdir: Path | None = None  # root of the job folders (default: worker.workroot)
    claim_wait_s: float = 5.0
    cancel_grace_s: float = 3.0
    kill_grace_s: float = 3.0
    extra_modules: list[str] = field(default_factory=list)
    max_jobs: int | None = None  # stop after this many jobs (tests, batch use)
    # what the registration advertises (worker.resources); None: detected on this machine
    resources: dict[str, Any] | None = None


def exit_reason(code: int | None) -> str:
    if code is None:
        return "job process did not exit"
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return f"job process was killed by {name}"
    return f"job process exited with code {code} without reporting a result"


class Worker:
    """One worker process with ``concurrency`` job slots."""

    def __init__(self, config: WorkerConfig) -> None:
        self.config = config
        self.handlers = discover(config.extra_modules)
        if config.kinds:
            unknown = sorted(set(config.kinds) - set(self.handlers))
            if unknown:
                raise ValueError(f"no handler for job kinds {unknown}; installed: "
                                 f"{sorted(self.handlers)}")
            self.kinds = list(config.kinds)
        else:
            self.kinds = sorted(self.handlers)
        if not self.kinds:
            raise ValueError("no job handlers installed")
        self.resources = config.resources if config.resources is not None else detect()
        self.stop = threading.Event()
        self.worker_id: int | None = None
        self.lease_s = 30.0
        # forkserver: a clean single-threaded server process (started like spawn, never a
        # fork of this threaded worker) that preloads the job runner, so each job's child
        # starts in milliseconds; handler modules (torch, mediapipe) load in the child only
        self.mp = mp.get_context("forkserver")
        self.mp.set_forkserver_preload(["worker.child", "worker.context", "httpx", "pydantic"])
        # this process's locked folder; left-overs of killed workers are removed first
        self.workroot = WorkRoot(Path(config.workdir or default_root()))
        self.jobs_done = 0
        self.fatal: ServerError | None = None
        self._lock = threading.Lock()

    # --- HTTP ------------------------------------------------------------------------------

    def client(self) -> httpx.Client:
        return api_client(self.config.server, self.config.token,
                          timeout=self.config.claim_wait_s + 30)

    def register(self, client: httpx.Client) -> None:
        while not self.stop.is_set():
            try:
                resp = client.post("worker/register", json={
                    "name": self.config.name[:200], "hostname": socket.gethostname()[:200],
                    "kinds": self.kinds, "resources": self.resources})
                raise_for_problem(resp)
                body = resp.json()
                self.worker_id, self.lease_s = body["id"], float(body["lease_s"])
                gpus = ", ".join(f"{g['name']} {g['memory_mib']} MiB"
                                 for g in self.resources["gpus"]) or "none"
                log.info("registered as worker %s (%s), kinds %s; %s cores, GPUs: %s, "
                         "backends %s", self.worker_id, self.config.name, self.kinds,
                         self.resources.get("cpus"), gpus, self.resources["backends"])
                return
            except ServerError as exc:
                if exc.status in (401, 403):
                    raise
                log.warning("register failed: %s; retrying", exc)
            except httpx.HTTPError as exc:
                log.warning("server unreachable (%s); retrying", exc)
            self.stop.wait(1.0)

    # --- running ---------------------------------------------------------------------------

    def run(self) -> None:
        try:
            self._run()
        finally:
            self.workroot.close()

    def _run(self) -> None:
        with self.client() as client:
            self.register(client)
        threads = [threading.Thread(target=self._slot, name=f"slot-{i}", daemon=True)
                   for i in range(max(1, self.config.concurrency))]
        for t in threads:
            t.start()
        try:
            while any(t.is_alive() for t in threads):
                for t in threads:
                    t.join(0.5)
        finally:
            self.stop.set()
            for t in threads:
                t.join(self.config.cancel_grace_s + self.config.kill_grace_s + 5)
        if self.fatal is not None:
            raise self.fatal

    def _count_job(self) -> None:
        with self._lock:
            self.jobs_done += 1

    def _slot(self) -> None:
        with self.client() as client:
            while not self.stop.is_set():
                if self.config.max_jobs is not None and self.jobs_done >= self.config.max_jobs:
                    return
                try:
                    resp = client.post("worker/claim", json={
                        "worker_id": self.worker_id, "kinds": self.kinds,
                        "wait_s": self.config.claim_wait_s})
                    raise_for_problem(resp)
                    job = resp.json().get("job")
                except ServerError as exc:
                    if exc.status in (401, 403):  # revoked or wrong token: nothing to retry
                        log.error("the server refuses this worker's token: %s", exc.detail)
                        self.fatal = exc
                        self.stop.set()
                        return
                    log.warning("claim failed: %s", exc)
                    self.stop.wait(1.0)
                    continue
                except httpx.HTTPError as exc:
                    log.warning("claim failed: %s", exc)
                    self.stop.wait(1.0)
                    continue
                if job is None:
                    continue
                self._count_job()
                try:
                    self.run_job(client, job)
                except Exception:  # never let one job take the slot down
                    log.exception("job %s: worker-side error", job["id"])

    def run_job(self, client: httpx.Client, job: dict[str, Any]) -> None:
        job_id = job["id"]
        workdir = self.workroot.job_dir(job_id)  # removed when the job ends (below)
        spec = {"job_id": job_id, "kind": job["kind"], "config": job["config"],
                "skill_ids": job["skill_ids"], "attempt": job["attempts"],
                "workdir": str(workdir), "server": self.config.server,
                "token": self.config.token, "worker_id": self.worker_id,
                "module": self.handlers[job["kind"]], "parent_pid": os.getpid()}
        parent_conn, child_conn = self.mp.Pipe(duplex=False)
        cancel_event = self.mp.Event()
        proc = self.mp.Process(target=run_child, args=(spec, child_conn, cancel_event),
                               name=f"job-{job_id}", daemon=True)
        log.info("job %s (%s) attempt %s: starting", job_id, job["kind"], job["attempts"])
        proc.start()
        child_conn.close()
        outcome: tuple[str, Any] | None = None
        cancelled_at: float | None = None
        lost = False
        interval = max(0.2, self.lease_s / 3)
        next_beat = time.monotonic() + interval
        try:
            while True:
                if outcome is None and parent_conn.poll(0.1):
                    try:
                        outcome = parent_conn.recv()
                    except EOFError:
                        outcome = None
                        proc.join(5)
                        break
                if outcome is not None or not proc.is_alive():
                    proc.join(10)
                    if outcome is None and parent_conn.poll(0):
                        try:
                            outcome = parent_conn.recv()
                        except EOFError:
                            pass
                    break
                now = time.monotonic()
                if cancelled_at is not None:
                    waited = now - cancelled_at
                    if waited > self.config.cancel_grace_s + self.config.kill_grace_s:
                        proc.kill()
                    elif waited > self.config.cancel_grace_s:
                        proc.terminate()
                if now >= next_beat:
                    next_beat = now + interval
                    status = self._heartbeat(client, job_id)
                    if status == "lost":
                        lost = True
                        cancel_event.set()
                        proc.terminate()
                        proc.join(self.config.kill_grace_s)
                        if proc.is_alive():
                            proc.kill()
                            proc.join(5)
                        break
                    if status == "cancel" and cancelled_at is None:
                        log.info("job %s: cancel requested; stopping it", job_id)
                        cancelled_at = now
                        cancel_event.set()
                if self.stop.is_set() and cancelled_at is None:
                    cancelled_at = now  # worker shutting down: stop the child, lease requeues
                    cancel_event.set()
                    lost = True
        finally:
            if proc.is_alive():
                proc.kill()
                proc.join(5)
            parent_conn.close()
            shutil.rmtree(workdir, ignore_errors=True)
        if lost and self.stop.is_set():
            if outcome is not None and outcome[0] == "succeeded":
                self._finish(client, job_id, "succeeded", outcome[1], None)
            else:
                self._release(client, job_id)
            return
        if lost:
            log.warning("job %s: no longer ours; dropped", job_id)
            return
        if outcome is None:
            if cancelled_at is not None:
                self._finish(client, job_id, "cancelled", None, "cancelled")
            else:
                self._finish(client, job_id, "failed", None, exit_reason(proc.exitcode))
            return
        status, payload = outcome
        if status == "lost":
            log.warning("job %s: %s", job_id, payload)
        elif status == "succeeded":
            self._finish(client, job_id, "succeeded", payload, None)
        elif status == "cancelled" or cancelled_at is not None:
            self._finish(client, job_id, "cancelled", None, "cancelled")
        else:
            self._finish(client, job_id, "failed", None, str(payload))

    def _release(self, client: httpx.Client, job_id: int) -> None:
        try:
            resp = client.post(f"worker/jobs/{job_id}/release",
                               json={"worker_id": self.worker_id, "reason": "worker shut down"})
            if resp.status_code < 400:
                log.info("job %s: given back to the queue", job_id)
        except httpx.HTTPError as exc:  # the lease will requeue it
            log.warning("job %s: release failed (%s)", job_id, exc)

    def _heartbeat(self, client: httpx.Client, job_id: int) -> str:
        try:
            resp = client.post(f"worker/jobs/{job_id}/heartbeat",
                               json={"worker_id": self.worker_id})
        except httpx.HTTPError as exc:
            log.warning("job %s: heartbeat failed (%s)", job_id, exc)
            return "ok"
        if resp.status_code in (404, 409):
            return "lost"
        if resp.status_code >= 400:
            log.warning("job %s: heartbeat answered %s", job_id, resp.status_code)
            return "ok"
        return "cancel" if resp.json().get("cancel") else "ok"

    def _finish(self, client: httpx.Client, job_id: int, status: str,
                result: dict[str, Any] | None, error: str | None) -> None:
        body = {"worker_id": self.worker_id, "status": status, "result": result,
                "error": error[:20_000] if error else None}
        for attempt in range(5):
            try:
                resp = client.post(f"worker/jobs/{job_id}/finish", json=body)
                if resp.status_code == 409:
                    log.warning("job %s: finish refused (no longer ours)", job_id)
                    return
                if resp.status_code == 422 and status == "succeeded":
                    body = {**body, "status": "failed", "result": None,
                            "error": f"the server refused the result: {resp.text[:500]}"}
                    continue
                raise_for_problem(resp)
                log.info("job %s: %s", job_id, status)
                return
            except (httpx.HTTPError, ServerError) as exc:
                log.warning("job %s: finish failed (%s), retry %s", job_id, exc, attempt + 1)
                time.sleep(1.0)
