"""Who may call what: every REST operation x {no token, bad, revoked, worker, viewer, coach,
admin} against the real server (SQLite and PostgreSQL).

The operations come from the server's own OpenAPI document, and each must have an entry in
WHO below: a new route without one fails the test until someone decides who may call it.
Refused callers get 401 (no, unknown or revoked token) or 403 (a role that may not), as
problem+json; admitted callers get past authentication to a status the document lists for
that operation (the requests name ids that do not exist and carry empty bodies, so nothing is
changed on the shared server).
"""

from __future__ import annotations

import re
from typing import Any

import httpx

from tests.helpers import StudioServer

PUBLIC = {"none", "bad", "revoked", "worker", "viewer", "coach", "admin"}
READ = {"worker", "viewer", "coach", "admin"}
COACH = {"coach", "admin"}
WORKER = {"worker", "admin"}
ADMIN = {"admin"}

# (method, path under /api/v1) -> identities admitted
WHO: dict[tuple[str, str], set[str]] = {
    ("GET", "/health"): PUBLIC,
    ("GET", "/robots"): READ,
    ("GET", "/artifacts"): READ,
    ("GET", "/artifacts/{artifact_id}"): READ,
    ("GET", "/artifacts/{artifact_id}/file"): READ,
    ("GET", "/checkpoints/{checkpoint_id}"): READ,
    ("GET", "/checkpoints/{checkpoint_id}/file"): READ,
    ("GET", "/checkpoints/{checkpoint_id}/onnx"): READ,
    ("GET", "/checkpoints/{checkpoint_id}/rollouts"): READ,
    ("POST", "/checkpoints/{checkpoint_id}/rollouts"): COACH,
    ("POST", "/checkpoints/{checkpoint_id}/evaluate"): COACH,
    ("GET", "/rollouts/{rollout_id}"): READ,
    ("GET", "/demos"): READ,
    ("POST", "/demos"): COACH,
    ("GET", "/demos/{demo_id}"): READ,
    ("DELETE", "/demos/{demo_id}"): COACH,
    ("GET", "/demos/{demo_id}/file"): READ,
    ("GET", "/demos/{demo_id}/frames/{index}"): READ,
    ("POST", "/demos/{demo_id}/reconstruct"): COACH,
    ("GET", "/motions"): READ,
    ("GET", "/motions/{motion_id}"): READ,
    ("GET", "/motions/{motion_id}/file"): READ,
    ("POST", "/motions/{motion_id}/mend"): COACH,
    ("GET", "/skills"): READ,
    ("POST", "/skills"): COACH,
    ("GET", "/skills/{skill_id}"): READ,
    ("PATCH", "/skills/{skill_id}"): COACH,
    ("DELETE", "/skills/{skill_id}"): COACH,
    ("GET", "/jobs"): READ,
    ("POST", "/jobs"): COACH,
    ("GET", "/jobs/{job_id}"): READ,
    ("POST", "/jobs/{job_id}/cancel"): COACH,
    ("GET", "/jobs/{job_id}/metrics"): READ,
    ("GET", "/jobs/{job_id}/events"): READ,
    ("GET", "/jobs/{job_id}/artifacts"): READ,
    ("GET", "/jobs/{job_id}/checkpoints"): READ,
    ("GET", "/jobs/{job_id}/checkpoints/best"): READ,
    ("GET", "/workers"): COACH,
    ("GET", "/tokens"): ADMIN,
    ("POST", "/tokens"): ADMIN,
    ("DELETE", "/tokens/{token_id}"): ADMIN,
    ("POST", "/worker/register"): WORKER,
    ("POST", "/worker/claim"): WORKER,
    ("POST", "/worker/jobs/{job_id}/heartbeat"): WORKER,
    ("POST", "/worker/jobs/{job_id}/metrics"): WORKER,
    ("GET", "/worker/jobs/{job_id}/latest-checkpoint"): WORKER,
    ("POST", "/worker/jobs/{job_id}/finish"): WORKER,
    ("POST", "/worker/jobs/{job_id}/release"): WORKER,
    ("POST", "/worker/jobs/{job_id}/artifacts"): WORKER,
}
NO_SUCH_ID = "2147483647"  # a valid id that no row has


def operations(srv: StudioServer) -> dict[tuple[str, str], dict[str, Any]]:
    doc = httpx.get(f"{srv.api}/openapi.json", timeout=30).json()
    ops = {}
    for path, item in doc["paths"].items():
        if not path.startswith("/api/v1/"):
            continue
        for method, op in item.items():
            ops[(method.upper(), path.removeprefix("/api/v1"))] = op
    return ops


def identities(srv: StudioServer) -> dict[str, str | None]:
    with srv.client("admin") as c:
        made = c.post("tokens", json={"role": "coach", "name": "auth matrix: revoked"}).json()
        revoked = made["token"]
        assert c.delete(f"tokens/{made['id']}").status_code == 200
    return {"none": None, "bad": "stu_not-a-token", "revoked": revoked,
            "worker": srv.token("worker"), "viewer": srv.token("viewer"),
            "coach": srv.token("coach"), "admin": srv.admin_token}


def test_every_route_admits_exactly_its_roles(server: StudioServer) -> None:
    ops = operations(server)
    assert set(ops) == set(WHO), (
        f"routes without an auth-matrix entry: {sorted(set(ops) - set(WHO))}; "
        f"entries without a route: {sorted(set(WHO) - set(ops))}")
    who = identities(server)
    wrong = []
    with httpx.Client(base_url=server.api, timeout=60) as c:
        for (method, path), op in sorted(ops.items()):
            url = re.sub(r"\{index\}", "0", path)
            url = re.sub(r"\{[a-z_]+\}", NO_SUCH_ID, url)
            documented = {int(s) for s in op["responses"]}
            for name, secret in who.items():
                headers = {"Authorization": f"Bearer {secret}"} if secret else {}
                body = {} if method in ("POST", "PATCH") else None
                r = c.request(method, url, json=body, headers=headers)
                if name in WHO[(method, path)]:
                    ok = r.status_code not in (401, 403) and r.status_code in documented
                else:
                    ok = r.status_code == (401 if name in ("none", "bad", "revoked") else 403)
                    ok = ok and r.headers["content-type"].startswith("application/problem+json")
                if not ok:
                    wrong.append(f"{method} {path} as {name}: {r.status_code} {r.text[:160]}")
    assert not wrong, "\n".join(wrong)
