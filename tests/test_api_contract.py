"""The REST contract a client relies on, through the real server (SQLite and PostgreSQL):

- the OpenAPI document describes every operation's answers, errors as problem+json;
- NUL characters in names and query values are a 422 saying so on both databases
  (PostgreSQL cannot store NUL in text, SQLite would have stored it silently);
- request fields are strict where the type matters: ``true`` or ``"8"`` for a number is a 422
  naming the field, never coerced.
"""

from __future__ import annotations

import httpx

from tests.helpers import StudioServer, problem

PROBLEM = "application/problem+json"


def test_openapi_documents_answers_and_problem_errors(server: StudioServer) -> None:
    doc = httpx.get(f"{server.api}/openapi.json", timeout=30).json()
    problem_schema = doc["components"]["schemas"]["Problem"]
    assert {"type", "title", "status", "detail"} <= set(problem_schema["properties"])
    for path, item in doc["paths"].items():
        if not path.startswith("/api/v1/"):
            continue
        for method, op in item.items():
            where = f"{method.upper()} {path}"
            statuses = {int(s) for s in op["responses"]}
            ok = [s for s in statuses if s < 400]
            assert len(ok) == 1, where
            success = op["responses"][str(ok[0])]
            if ok[0] != 204:
                assert success.get("content"), f"{where}: no documented body"
            if path == "/api/v1/health":
                continue
            assert {401, 403, 422} <= statuses, where
            for status in statuses - set(ok):
                content = op["responses"][str(status)]["content"]
                assert list(content) == [PROBLEM], f"{where} {status}: {list(content)}"
            if "{" in path:
                assert 404 in statuses, f"{where}: takes an id but documents no 404"
            if "requestBody" in op:
                assert {400, 413} <= statuses, where


def test_nul_in_names_and_query_values_is_422_on_both_databases(server: StudioServer) -> None:
    with server.client("admin") as c:
        for what, r in [
            ("token name", c.post("tokens", json={"role": "coach", "name": "a\x00b"})),
            ("worker name", c.post("worker/register", json={"name": "w\x00"})),
            ("skill name", c.post("skills", json={
                "name": "kick\x00", "motion_id": 1,
                "interaction": {"link": "right_foot", "contact_frame": 1, "window": [0, 2]}})),
            ("skill patch name", c.patch("skills/1", json={"name": "\x00"})),
            ("job kind", c.post("jobs", json={"kind": "test_echo\x00"})),
        ]:
            body = problem(r, 422)
            assert "NUL" in body["detail"] or "control characters" in body["detail"], \
                (what, body)
        r = c.post("demos", files={"file": ("kick.npz", b"PK", "application/octet-stream")},
                   data={"name": "kick\x00", "format": "npz"})
        assert "NUL" in problem(r, 422)["detail"]  # a form field as a JSON field
        for url, param in [("skills", "robot"), ("motions", "robot"), ("jobs", "kind"),
                           ("jobs", "status"), ("artifacts", "kind")]:
            body = problem(c.get(url, params={param: "x\x00y"}), 422)
            assert param in body["detail"] and "NUL" in body["detail"], (url, body)
        names = [t["name"] for t in c.get("tokens").json()]
        assert not any("\x00" in n for n in names)  # nothing half-stored


def test_numbers_are_not_coerced_from_booleans_or_strings(server: StudioServer) -> None:
    with server.client("coach") as c:
        for bad, field in [({"value": True}, "value"), ({"value": "8"}, "value"),
                           ({"steps": 2.0}, "steps"), ({"ignore_cancel": 1}, "ignore_cancel")]:
            body = problem(c.post("jobs", json={"kind": "test_echo", "config": bad}), 422)
            assert f"{field}:" in body["detail"], body
        body = problem(c.post("jobs", json={"kind": "train", "config": {"num_envs": True}}), 422)
        assert "num_envs" in body["detail"], body
        body = problem(c.post("jobs", json={"kind": "train", "config": {"num_envs": "8"}}), 422)
        assert "num_envs" in body["detail"], body
        body = problem(c.post("jobs", json={"kind": "test_echo", "max_attempts": "3"}), 422)
        assert body["errors"][0]["loc"][-1] == "max_attempts", body
        body = problem(c.post("jobs", json={"kind": "test_echo", "skill_ids": [True]}), 422)
        assert "skill_ids" in body["detail"], body
        # the same config with real numbers is accepted, and stored as given
        r = c.post("jobs", json={"kind": "test_echo", "config": {"value": 8, "steps": 2}})
        assert r.status_code == 202, r.text
        job = r.json()
        assert job["config"]["value"] == 8 and job["config"]["steps"] == 2
        assert c.post(f"jobs/{job['id']}/cancel").status_code == 200
