"""Shared test helpers: skip-or-fail for optional services, real server and worker processes.

Tests that need something a laptop may lack call ``require_or_skip(condition, reason)``: it
skips with the reason, or fails when STUDIO_REQUIRE_ALL=1 (CI), so CI never skips silently.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest

ROOT = Path(__file__).resolve().parents[1]
REQUIRE_ALL = os.environ.get("STUDIO_REQUIRE_ALL") == "1"
PG_HOST = os.environ.get("STUDIO_TEST_PG_HOST", "127.0.0.1")
PG_PORT = int(os.environ.get("STUDIO_TEST_PG_PORT", "5432"))
PG_USERS = [u for u in [os.environ.get("STUDIO_TEST_PG_USER"), "postgres", "root"] if u]
TEST_JOB_MODULES = "tests.queue_kinds.echo,tests.queue_kinds.crash,tests.queue_kinds.files"
FINAL = ("succeeded", "failed", "cancelled")


def require_or_skip(condition: bool, reason: str) -> None:
    """Skip the test with ``reason`` unless ``condition``; fail instead under CI."""
    if condition:
        return
    if REQUIRE_ALL:
        pytest.fail(f"STUDIO_REQUIRE_ALL=1 but this requirement is missing: {reason}")
    pytest.skip(reason)


def shared_data_dir() -> Path:
    """The real demonstration data (STUDIO_SHARED_DATA, default ../shared/data)."""
    return Path(os.environ.get("STUDIO_SHARED_DATA", ROOT.parent / "shared" / "data"))


def shared_file(relative: str) -> Path:
    path = shared_data_dir() / relative
    require_or_skip(path.is_file(), f"shared data file {path} is absent (set "
                    "STUDIO_SHARED_DATA to the folder holding video/, g1/, ballplay/)")
    return path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# --- PostgreSQL --------------------------------------------------------------------------------

def pg_connect(dbname: str = "test"):  # type: ignore[no-untyped-def]
    """An autocommit psycopg connection as the first user that works, or None."""
    import psycopg

    for user in PG_USERS:
        try:
            conn = psycopg.connect(host=PG_HOST, port=PG_PORT, dbname=dbname, user=user,
                                   autocommit=True, connect_timeout=3)
            conn.info_user = user  # type: ignore[attr-defined]
            return conn
        except psycopg.Error:
            continue
    return None


PG_REASON = (f"PostgreSQL is not reachable at {PG_HOST}:{PG_PORT} (database 'test', trust auth "
             "for user postgres or root); start it to run the PostgreSQL variants")


def create_pg_database(name: str) -> str:
    conn = pg_connect()
    require_or_skip(conn is not None, PG_REASON)
    user = conn.info_user  # type: ignore[attr-defined]
    with conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
        conn.execute(f'CREATE DATABASE "{name}"')
    return f"postgresql+psycopg://{user}@{PG_HOST}:{PG_PORT}/{name}"


def drop_pg_database(name: str) -> None:
    conn = pg_connect()
    if conn is None:
        return
    with conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


# --- server and worker processes ---------------------------------------------------------------

def base_env(extra: dict[str, str] | None = None) -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    env.setdefault("STUDIO_EXTRA_JOB_MODULES", TEST_JOB_MODULES)
    env.update(extra or {})
    return env


@dataclass
class StudioServer:
    """A real `studio serve` process on a free port."""

    url: str
    data_dir: Path
    database_url: str
    dialect: str
    proc: subprocess.Popen
    admin_token: str
    env: dict[str, str]
    log_path: Path
    _tokens: dict[str, str] = field(default_factory=dict)

    @property
    def api(self) -> str:
        return self.url + "/api/v1"

    def client(self, token: str | None = "admin", timeout: float = 60.0) -> httpx.Client:
        """An httpx client on /api/v1; token: a role name, a secret, or None (no auth)."""
        headers = {}
        if token is not None:
            secret = self.token(token) if token in ("admin", "coach", "worker") else token
            headers["Authorization"] = f"Bearer {secret}"
        return httpx.Client(base_url=self.api + "/", headers=headers, timeout=timeout)

    def token(self, role: str) -> str:
        """A token of ``role`` (created once per server through the admin API)."""
        if role == "admin":
            return self.admin_token
        if role not in self._tokens:
            self._tokens[role] = self.new_token(role)
        return self._tokens[role]

    def new_token(self, role: str, name: str | None = None) -> str:
        with httpx.Client(base_url=self.api + "/", timeout=30,
                          headers={"Authorization": f"Bearer {self.admin_token}"}) as c:
            r = c.post("tokens", json={"role": role, "name": name or f"test {role}"})
            r.raise_for_status()
            return r.json()["token"]

    def wait_job(self, job_id: int, timeout: float = 60.0, states: tuple[str, ...] = FINAL
                 ) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        with self.client() as c:
            while True:
                job = c.get(f"jobs/{job_id}").json()
                if job["status"] in states:
                    return job
                if time.monotonic() > deadline:
                    raise AssertionError(f"job {job_id} still {job['status']} after {timeout}s:"
                                         f" {job}\n--- server log ---\n{self.log_tail()}")
                time.sleep(0.1)

    def log_tail(self, n: int = 4000) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-n:]
        except OSError:
            return ""

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


def start_server(data_dir: Path, database_url: str | None = None,
                 env: dict[str, str] | None = None, workers: int = 0,
                 timeout: float = 90.0) -> StudioServer:
    """Start `studio serve` (no viewer) on a free port and wait until /health answers."""
    data_dir.mkdir(parents=True, exist_ok=True)
    port = free_port()
    full_env = base_env({"STUDIO_DATA_DIR": str(data_dir), "STUDIO_LEASE_S": "6",
                         "STUDIO_REAP_INTERVAL_S": "0.5", **(env or {})})
    if database_url:
        full_env["STUDIO_DATABASE_URL"] = database_url
    else:
        full_env.pop("STUDIO_DATABASE_URL", None)
    log_path = data_dir / "server.log"
    with open(log_path, "ab") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--port", str(port), "--workers",
             str(workers), "--no-viewer", "--no-examples", "--log-level", "warning"],
            env=full_env, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + timeout
    while True:
        if proc.poll() is not None:
            raise RuntimeError(f"studio serve exited with {proc.returncode}:\n"
                               f"{log_path.read_text(errors='replace')[-4000:]}")
        try:
            r = httpx.get(url + "/api/v1/health", timeout=2)
            if r.status_code == 200:
                break
        except httpx.HTTPError:
            pass
        if time.monotonic() > deadline:
            proc.kill()
            raise RuntimeError("studio serve did not answer /health in time")
        time.sleep(0.1)
    admin = (data_dir / "admin-token").read_text().strip()
    dialect = "postgresql" if database_url and database_url.startswith("postgres") else "sqlite"
    return StudioServer(url=url, data_dir=data_dir, database_url=database_url or "",
                        dialect=dialect, proc=proc, admin_token=admin, env=full_env,
                        log_path=log_path)


@dataclass
class WorkerProcess:
    proc: subprocess.Popen
    log_path: Path

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout: float = 20.0) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)

    def log(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""


def start_worker(server: StudioServer, *, token: str | None = None, kinds: list[str] | None = None,
                 concurrency: int = 1, name: str | None = None,
                 env: dict[str, str] | None = None, args: list[str] | None = None
                 ) -> WorkerProcess:
    """Start `studio worker` against ``server`` (a worker token by default)."""
    secret = token or server.token("worker")
    cmd = [sys.executable, "-m", "app.cli", "worker", "--server", server.url,
           "--concurrency", str(concurrency), "--claim-wait", "2"]
    if kinds:
        cmd += ["--kinds", ",".join(kinds)]
    if name:
        cmd += ["--name", name]
    cmd += args or []
    wenv = {**server.env, "STUDIO_TOKEN": secret, **(env or {})}
    log_path = server.data_dir / f"worker-{name or 'w'}-{time.monotonic_ns()}.log"
    with open(log_path, "ab") as log:
        proc = subprocess.Popen(cmd, env=wenv, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    return WorkerProcess(proc, log_path)


def problem(resp: httpx.Response, status: int) -> dict[str, Any]:
    """Assert a problem+json answer with ``status``; returns its body."""
    assert resp.status_code == status, f"expected {status}, got {resp.status_code}: {resp.text}"
    assert resp.headers["content-type"].startswith("application/problem+json"), resp.headers
    body = resp.json()
    assert body["status"] == status and body["title"] and isinstance(body["detail"], str), body
    return body


def example_library(name: str, skill_id: int, motion_id: int) -> tuple[list[Any], list[Any]]:
    """A bundled example as a one-skill library (skills, motions) with the ids a stored skill
    would carry: what a training run or a checkpoint's evaluation needs."""
    from dataclasses import replace

    from skills.examples.library import get_example

    ex = get_example(name)
    motion = ex.motion()
    return [replace(ex.skill(motion), id=skill_id, motion_id=motion_id)], [motion]
