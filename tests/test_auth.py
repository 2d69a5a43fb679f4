"""Bearer-token auth on SQLite and PostgreSQL: missing, wrong and revoked tokens, roles, and
that a refused request writes nothing."""

from __future__ import annotations

import socket

import httpx

from app.settings import Settings
from tests.helpers import problem

ECHO = {"kind": "test_echo", "config": {"value": 1}}


def _job_count(server) -> int:  # type: ignore[no-untyped-def]
    with server.client("admin") as c:
        items = c.get("jobs", params={"limit": 1}).json()["items"]
        return items[0]["id"] if items else 0


def test_health_needs_no_token_but_everything_else_does(server) -> None:
    with server.client(None) as anon:
        h = anon.get("health")
        assert h.status_code == 200
        assert h.json()["status"] == "ok" and h.json()["database"] == server.dialect
        for method, path in [("GET", "jobs"), ("POST", "jobs"), ("GET", "jobs/1"),
                             ("GET", "demos"), ("POST", "demos"), ("GET", "motions/1"),
                             ("GET", "checkpoints/1/file"), ("POST", "worker/claim"),
                             ("GET", "tokens"), ("GET", "robots"), ("GET", "artifacts")]:
            r = anon.request(method, path, json={} if method == "POST" else None)
            body = problem(r, 401)
            assert "bearer" in body["detail"].lower(), body
            assert r.headers.get("www-authenticate") == "Bearer"


def test_wrong_and_malformed_tokens_are_401(server) -> None:
    before = _job_count(server)
    for bad in ["stu_not-a-real-token", "x" * 500, server.admin_token + "x"]:
        with server.client(bad) as c:
            problem(c.post("jobs", json=ECHO), 401)
            problem(c.get("jobs"), 401)
    r = httpx.get(server.api + "/jobs", headers={"Authorization": "Basic dXNlcjpwdw=="})
    problem(r, 401)
    assert _job_count(server) == before


def test_revoked_token_is_refused(server) -> None:
    with server.client("admin") as admin:
        r = admin.post("tokens", json={"role": "coach", "name": "short-lived"})
        assert r.status_code == 201
        tok = r.json()
        assert tok["token"].startswith("stu_") and tok["prefix"] == tok["token"][:10]
        listed = admin.get("tokens").json()
        assert all("token" not in t or t["token"] is None for t in listed)
        assert any(t["id"] == tok["id"] for t in listed)
        with server.client(tok["token"]) as coach:
            assert coach.get("jobs").status_code == 200
            assert admin.delete(f"tokens/{tok['id']}").json()["revoked_at"]
            before = _job_count(server)
            problem(coach.get("jobs"), 401)
            problem(coach.post("jobs", json=ECHO), 401)
            assert _job_count(server) == before
        problem(admin.delete("tokens/999999"), 404)


def test_coach_cannot_use_worker_protocol_or_manage_tokens(server) -> None:
    with server.client("coach") as coach:
        for path, body in [("worker/register", {"name": "sneaky"}),
                           ("worker/claim", {"worker_id": 1}),
                           ("worker/jobs/1/heartbeat", {"worker_id": 1}),
                           ("worker/jobs/1/metrics", {"worker_id": 1, "items": []}),
                           ("worker/jobs/1/finish", {"worker_id": 1, "status": "failed"})]:
            body403 = problem(coach.post(path, json=body), 403)
            assert "worker" in body403["detail"]
        problem(coach.post("worker/jobs/1/artifacts", files={"file": ("a", b"x")}), 403)
        problem(coach.get("worker/jobs/1/latest-checkpoint"), 403)
        problem(coach.post("tokens", json={"role": "admin"}), 403)
        problem(coach.get("tokens"), 403)


def test_worker_token_cannot_create_or_delete(server) -> None:
    with server.client("coach") as coach:
        job = coach.post("jobs", json=ECHO).json()
    before = _job_count(server)
    with server.client("worker") as w:
        problem(w.post("jobs", json=ECHO), 403)
        problem(w.post(f"jobs/{job['id']}/cancel"), 403)
        problem(w.post("demos", files={"file": ("m.npz", b"x")}, data={"format": "npz"}), 403)
        problem(w.delete("demos/1"), 403)
        problem(w.post("skills", json={"name": "x"}), 403)
        problem(w.delete("skills/1"), 403)
        problem(w.post("tokens", json={"role": "admin"}), 403)
        problem(w.post(f"demos/{1}/reconstruct", json={"robot": "humanoid"}), 403)
        # but it reads what jobs need
        assert w.get(f"jobs/{job['id']}").status_code == 200
        for path in ("jobs", "demos", "motions", "skills", "artifacts"):
            assert w.get(path).status_code == 200, path
    assert _job_count(server) == before
    with server.client("coach") as coach:
        assert coach.get(f"jobs/{job['id']}").json()["status"] == "queued"
        coach.post(f"jobs/{job['id']}/cancel")


def test_worker_ids_are_bound_to_their_token(server) -> None:
    a, b = server.new_token("worker", "wa"), server.new_token("worker", "wb")
    with server.client(a) as wa, server.client(b) as wb:
        reg = wa.post("worker/register", json={"name": "wa", "kinds": ["test_echo"]})
        assert reg.status_code == 201
        wid = reg.json()["id"]
        problem(wb.post("worker/claim", json={"worker_id": wid, "kinds": ["nothing"]}), 403)
        problem(wb.post("worker/claim", json={"worker_id": 999999}), 404)
        r = wa.post("worker/claim", json={"worker_id": wid, "kinds": ["no_such_kind"]})
        assert r.status_code == 200 and r.json()["job"] is None
        problem(wa.post("worker/jobs/999999/heartbeat", json={"worker_id": wid}), 404)
        problem(wa.post("worker/claim", json={"worker_id": wid, "wait_s": 1e9}), 422)


def test_binds_loopback_by_default(server) -> None:
    assert Settings().host == "127.0.0.1"
    assert server.url.startswith("http://127.0.0.1:")
    port = int(server.url.rsplit(":", 1)[1])
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("10.255.255.255", 1))
            other = s.getsockname()[0]
        except OSError:
            other = None
    if other and not other.startswith("127."):
        with socket.socket() as probe:
            probe.settimeout(2)
            assert probe.connect_ex((other, port)) != 0, f"server reachable on {other}"


def test_openapi_and_docs_are_public(server) -> None:
    r = httpx.get(server.api + "/openapi.json")
    assert r.status_code == 200
    paths = r.json()["paths"]
    assert "/api/v1/jobs/{job_id}/events" in paths and "/api/v1/worker/claim" in paths
    assert "multipart/form-data" in paths["/api/v1/demos"]["post"]["requestBody"]["content"]
    assert httpx.get(server.url + "/docs").status_code == 200


def test_worker_with_revoked_token_exits(server, start_worker) -> None:  # type: ignore[no-untyped-def]
    with server.client("admin") as admin:
        tok = admin.post("tokens", json={"role": "worker", "name": "to revoke"}).json()
        w = start_worker(server, token=tok["token"], kinds=["test_echo"], name="revoked")
        import time

        deadline = time.monotonic() + 60
        while "registered as worker" not in w.log() and time.monotonic() < deadline:
            time.sleep(0.2)
        admin.delete(f"tokens/{tok['id']}")
        w.proc.wait(30)
        assert w.proc.returncode == 1
        assert "refuses this worker's token" in w.log()


def test_viewer_token_reads_but_writes_nothing(server) -> None:
    with server.client("admin") as admin:
        tok = admin.post("tokens", json={"role": "viewer", "name": "a coach's guest"}).json()
    assert tok["role"] == "viewer"
    before = _job_count(server)
    with server.client(tok["token"]) as v:
        for path in ("jobs", "demos", "motions", "skills", "artifacts", "robots"):
            assert v.get(path).status_code == 200, path
        for method, path, body in [("POST", "jobs", ECHO), ("POST", "skills", {"name": "x"}),
                                   ("DELETE", "skills/1", None), ("DELETE", "demos/1", None),
                                   ("POST", "checkpoints/1/evaluate", {}),
                                   ("POST", "checkpoints/1/rollouts", {"skill_id": 1}),
                                   ("POST", "tokens", {"role": "admin"}),
                                   ("POST", "worker/claim", {"worker_id": 1})]:
            detail = problem(v.request(method, path, json=body), 403)["detail"]
            assert "viewer token" in detail, (path, detail)
    assert _job_count(server) == before
