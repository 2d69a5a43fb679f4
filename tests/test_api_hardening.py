"""Inputs that once made the server answer 500, on SQLite and PostgreSQL: each is refused with
problem+json and leaves nothing written (the session also fails on any logged 500)."""

from __future__ import annotations

import json

import httpx

from tests.helpers import StudioServer, problem

LISTS = ["jobs", "demos", "motions", "skills", "artifacts", "workers"]
HUGE_INT = "9" * 5000  # past Python's 4300-digit limit of int(str)


def _register(w: httpx.Client, name: str) -> int:
    r = w.post("worker/register", json={"name": name, "kinds": ["test_files"]})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _claim_own(server: StudioServer, w: httpx.Client, wid: int) -> dict:
    """A fresh test_files job, claimed by hand (older queued ones are failed on the way)."""
    with server.client("coach") as c:
        job = c.post("jobs", json={"kind": "test_files", "config": {}}).json()
    for _ in range(50):
        got = w.post("worker/claim", json={"worker_id": wid, "kinds": ["test_files"]}).json()
        got = got["job"]
        assert got is not None
        if got["id"] == job["id"]:
            return got
        w.post(f"worker/jobs/{got['id']}/finish", json={"worker_id": wid, "status": "failed",
                                                         "error": "cleanup"})
    raise AssertionError("could not claim the job")


def _blob_temporaries(server: StudioServer) -> list[str]:
    tmp = server.data_dir / "blobs" / "tmp"
    return sorted(p.name for p in tmp.iterdir()) if tmp.is_dir() else []


def test_cursor_with_unicode_digits_or_past_int32_is_422(server: StudioServer) -> None:
    """'²'.isdigit() is True but int('²') raises; a cursor past int32 overflowed PostgreSQL."""
    with server.client("admin") as c:
        for route in LISTS:
            for cursor in ["²", "١٢", "999999999999", "-1", "1e3"]:
                body = problem(c.get(route, params={"cursor": cursor}), 422)
                assert "cursor" in body["detail"], (route, cursor, body)
            ok = c.get(route, params={"cursor": "2147483647"})
            assert ok.status_code == 200, (route, ok.text)


def test_artifact_form_fields_that_int_or_json_cannot_parse_are_422(server: StudioServer
                                                                     ) -> None:
    with server.client("worker") as w, server.client("coach") as c:
        wid = _register(w, "hardening")
        job = _claim_own(server, w, wid)
        before = _blob_temporaries(server)
        url = f"worker/jobs/{job['id']}/artifacts"
        files = {"file": ("report.json", b'{"ok": true}', "application/json")}
        for worker_id in ["²", "١", HUGE_INT, " ", "0", "2147483648"]:
            body = problem(w.post(url, data={"worker_id": worker_id, "kind": "report"},
                                  files=files), 422)
            assert "worker_id" in body["detail"], body
        body = problem(w.post(url, data={"worker_id": str(wid), "kind": "report",
                                         "meta": '{"n": ' + HUGE_INT + '}'}, files=files), 422)
        assert "meta" in body["detail"], body
        # nothing stored: no artifact row, no blob left behind
        assert c.get(f"jobs/{job['id']}/artifacts").json()["items"] == []
        assert _blob_temporaries(server) == before
        # the same upload with sane fields is stored
        ok = w.post(url, data={"worker_id": str(wid), "kind": "report"}, files=files)
        assert ok.status_code == 201, ok.text
        w.post(f"worker/jobs/{job['id']}/finish", json={"worker_id": wid, "status": "failed",
                                                         "error": "done"})


def _json(value: object) -> dict[str, object]:
    """A request body as JSON text: ensure_ascii keeps a lone surrogate as the escape \\ud800."""
    return {"headers": {"content-type": "application/json"}, "content": json.dumps(value)}


def test_lone_surrogates_in_json_are_422_and_not_stored(server: StudioServer) -> None:
    """'\\ud800' parses from JSON but cannot be encoded as UTF-8: the answer (or every later
    read of the row) failed with a serialization 500."""
    lone = "\ud800"
    with server.client("worker") as w, server.client("coach") as c:
        wid = _register(w, "surrogates")
        job = _claim_own(server, w, wid)
        url = f"worker/jobs/{job['id']}"
        for result in [{"x": lone}, {lone: 1}, {"x": [{"y": "ok " + lone}]}]:
            r = w.post(f"{url}/finish", **_json({"worker_id": wid, "status": "succeeded",
                                                  "result": result}))
            assert "surrogate" in problem(r, 422)["detail"]
        assert c.get(f"jobs/{job['id']}").json()["status"] == "running"
        body = problem(w.post(f"{url}/artifacts", data={"worker_id": str(wid), "kind": "report",
                                                        "meta": json.dumps({"a": lone})},
                              files={"file": ("r.txt", b"x")}), 422)
        assert "surrogate" in body["detail"]
        assert c.get(f"jobs/{job['id']}/artifacts").json()["items"] == []
        newest = c.get("jobs", params={"limit": 1}).json()["items"][0]["id"]
        r = c.post("jobs", **_json({"kind": "test_echo", "config": {"fail": lone}}))
        assert "surrogate" in problem(r, 422)["detail"]
        assert c.get("jobs", params={"limit": 1}).json()["items"][0]["id"] == newest
        w.post(f"{url}/finish", json={"worker_id": wid, "status": "failed", "error": "done"})


def test_nul_in_worker_free_text_is_422_on_both_databases(server: StudioServer) -> None:
    """PostgreSQL refused a NUL in a text column with a vague 422, SQLite stored it: both now
    name the field, and nothing is written."""
    with server.client("worker") as w, server.client("coach") as c:
        wid = _register(w, "nul")
        job = _claim_own(server, w, wid)
        url = f"worker/jobs/{job['id']}"
        bad = [("heartbeat", {"worker_id": wid, "progress": 0.5, "message": "a\x00b"}, "message"),
               ("metrics", {"worker_id": wid, "items": [{"iteration": 0, "values": {"a\x00": 1}}]},
                "values"),
               ("release", {"worker_id": wid, "reason": "\x00"}, "reason"),
               ("finish", {"worker_id": wid, "status": "failed", "error": "x\x00"}, "error")]
        for route, payload, field in bad:
            assert field in problem(w.post(f"{url}/{route}", json=payload), 422)["detail"]
        now = c.get(f"jobs/{job['id']}").json()
        assert (now["status"], now["progress"], now["message"]) == ("running", 0.0, None)
        assert c.get(f"jobs/{job['id']}/metrics").json()["items"] == []
        w.post(f"{url}/finish", json={"worker_id": wid, "status": "failed", "error": "done"})


def test_skill_ids_past_int32_are_422(server: StudioServer) -> None:
    """An unbounded motion_id overflowed SQLite's INTEGER (OverflowError, a 500)."""
    interaction = {"link": "right_hand", "contact_frame": 1, "window": [0, 2]}
    with server.client("coach") as c:
        before = c.get("skills", params={"limit": 200}).json()["items"]
        for motion_id in [2**70, 2**31, 0]:
            body = problem(c.post("skills", json={"name": "overflow", "motion_id": motion_id,
                                                  "interaction": interaction}), 422)
            assert "motion_id" in body["detail"], body
            body = problem(c.patch("skills/1", json={"motion_id": motion_id}), 422)
            assert "motion_id" in body["detail"], body
        # the skill id in the path: past int64 it overflowed SQLite, past int32 PostgreSQL
        for skill_id in ["99999999999999999999", "9223372036854775807", "2147483648", "0"]:
            for resp in [c.get(f"skills/{skill_id}"), c.delete(f"skills/{skill_id}"),
                         c.patch(f"skills/{skill_id}", json={"name": "renamed"})]:
                assert "skill_id" in problem(resp, 422)["detail"]
        assert c.get("skills", params={"limit": 200}).json()["items"] == before


def test_evaluate_skill_ids_past_int32_are_422(server: StudioServer) -> None:
    """The evaluate body's skill_ids were only checked >= 1: past int64 SQLite overflowed."""
    with server.client("worker") as w, server.client("coach") as c:
        wid = _register(w, "evaluate")
        job = _claim_own(server, w, wid)
        r = w.post(f"worker/jobs/{job['id']}/artifacts",
                   data={"worker_id": str(wid), "kind": "checkpoint", "meta": '{"iteration": 0}'},
                   files={"file": ("c.pt", b"weights")})
        assert r.status_code == 201, r.text
        cid = r.json()["id"]
        newest = c.get("jobs", params={"limit": 1}).json()["items"][0]["id"]
        for skill_ids in [[2**70], [2**31], [0], [True]]:
            body = problem(c.post(f"checkpoints/{cid}/evaluate", json={"skill_ids": skill_ids}),
                           422)
            assert "skill_ids" in body["detail"], body
        assert c.get("jobs", params={"limit": 1}).json()["items"][0]["id"] == newest
        w.post(f"worker/jobs/{job['id']}/finish", json={"worker_id": wid, "status": "failed",
                                                         "error": "done"})


def test_json_integer_past_the_digit_limit_is_a_clear_400(server: StudioServer) -> None:
    """json.loads refuses integers past Python's 4300-digit limit: the answer names that,
    instead of a bare "error parsing the body", and nothing is created."""
    with server.client("coach") as c:
        before = c.get("jobs").json()["items"]
        r = c.post("jobs", headers={"content-type": "application/json"},
                   content='{"kind": "test_files", "config": {"n": ' + HUGE_INT + '}}')
        body = problem(r, 400)
        assert "more than 4300 digits" in body["detail"], body
        assert c.get("jobs").json()["items"] == before
