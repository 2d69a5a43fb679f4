"""Fuzzing: schemathesis against a live `studio serve` on SQLite and PostgreSQL.

Every operation of the OpenAPI document (/api/v1/openapi.json) gets generated requests, valid
and invalid (examples, boundary values, then random cases); each answer must be no 5xx and
exactly what the document says: a documented status code, the documented content type, a body
and headers matching the documented schema; a method the path lacks is a 405 whose Allow
header lists the methods it has; a request without the token is refused. The run is bounded
(a fixed number of cases per operation) and deterministic, so a failure reproduces: its report
prints the curl command.

The fuzzer authenticates as admin and deletes, cancels and revokes whatever it finds, so it
gets a server of its own (not the session's shared one), seeded with a demo, a motion, a skill,
a worker and a running job with a checkpoint so that the id-taking routes reach real rows.
Token revocation runs last: once the fuzzer has revoked its own token, every answer is a 401.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time

import httpx
import pytest

from skills.examples import get_example
from tests.conftest import ServerPool
from tests.helpers import StudioServer

CHECKS = ",".join(["not_a_server_error", "status_code_conformance", "content_type_conformance",
                   "response_headers_conformance", "response_schema_conformance",
                   # a method a path lacks is a 405 whose Allow lists the ones it has; a
                   # request without the token is refused
                   "unsupported_method", "allow_header_conformance", "ignored_auth",
                   "missing_required_header"])
MAX_EXAMPLES = 5  # random cases per operation, after the examples and boundary values
REVOKE = "/api/v1/tokens/{token_id}"
QUEUED = 12  # jobs waiting, so that the fuzzer's claims return at once instead of long-polling


def seed(srv: StudioServer) -> None:
    """Real rows for the fuzzer to find at small ids: demo/motion/skill 1, job 1 (running,
    with a checkpoint and an artifact), worker 1, jobs 2.. queued."""
    kick = get_example("example-kick").motion().to_bytes()
    with srv.client("admin") as c:
        r = c.post("demos", files={"file": ("kick.npz", kick, "application/octet-stream")},
                   data={"name": "kick", "format": "npz", "robot": "humanoid"})
        assert r.status_code == 201, r.text
        motion_id = r.json()["motion_id"]
        r = c.post("skills", json={"name": "kick", "motion_id": motion_id, "interaction": {
            "link": "right_foot", "contact_frame": 75, "window": [73, 77]}})
        assert r.status_code == 201, r.text
        for _ in range(QUEUED):
            r = c.post("jobs", json={"kind": "test_echo", "config": {"value": 1}})
            assert r.status_code == 202, r.text
        worker = c.post("worker/register", json={"name": "fuzz", "kinds": ["test_echo"]})
        assert worker.status_code == 201, worker.text
        wid = worker.json()["id"]
        job = c.post("worker/claim", json={"worker_id": wid, "kinds": ["test_echo"]}).json()["job"]
        assert job is not None
        for kind, meta in (("checkpoint", '{"iteration": 1}'), ("report", "{}")):
            r = c.post(f"worker/jobs/{job['id']}/artifacts",
                       files={"file": (f"{kind}.bin", b"not a real checkpoint")},
                       data={"worker_id": str(wid), "kind": kind, "meta": meta})
            assert r.status_code == 201, r.text


def schemathesis(srv: StudioServer, *filters: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "schemathesis.cli", "run", f"{srv.api}/openapi.json",
           "--header", f"Authorization: Bearer {srv.admin_token}", "--checks", CHECKS,
           "--phases", "examples,coverage,fuzzing", "--max-examples", str(MAX_EXAMPLES),
           "--generation-deterministic", "--no-shrink", "--workers", "1",
           "--request-timeout", "40", "--max-failures", "20", "--no-color",
           "--include-path-regex", "^/api/v1/", *filters]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600)


def findings(run: subprocess.CompletedProcess[str]) -> str:
    """The report's errors and failures (each with its curl command), then its summary."""
    out = run.stdout
    start = min((i for i in (out.find("= ERRORS ="), out.find("= FAILURES =")) if i >= 0),
                default=0)
    end = out.find("= WARNINGS =", start)
    summary = out.find("= SUMMARY =")
    body = out[start:end if end > start else None][:20_000]
    return f"{body}\n{out[summary:] if summary >= 0 else ''}\n{run.stderr[-2000:]}"


@pytest.mark.parametrize("dialect", ["sqlite", pytest.param("postgres",
                                                             marks=pytest.mark.postgres)])
def test_every_operation_answers_as_documented(server_pool: ServerPool, dialect: str) -> None:
    srv = server_pool.start(dialect, key=f"fuzz_{dialect}",
                            env={"STUDIO_RATE_LIMIT_PER_MIN": "100000000",  # no 429s
                                 "STUDIO_SSE_MAX_S": "1"})  # unfinished jobs' event streams
    try:
        seed(srv)
        started = time.monotonic()
        runs = [schemathesis(srv, "--exclude-path", REVOKE),
                schemathesis(srv, "--include-path", REVOKE)]
        took = time.monotonic() - started
        for run in runs:
            assert run.returncode == 0, f"schemathesis found problems:\n{findings(run)}" \
                                        f"\n--- server log ---\n{srv.log_tail()}"
            cases = re.search(r"(\d+) generated", run.stdout)
            assert cases and int(cases[1]) > 0, run.stdout  # it did test something
        print(f"fuzzed {dialect} in {took:.0f} s")
        with httpx.Client(base_url=srv.api + "/", timeout=10) as c:
            assert c.get("health").json()["status"] == "ok"  # still serving after the storm
    finally:
        srv.stop()
