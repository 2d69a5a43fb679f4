"""Inputs that once made the server answer 500, on SQLite and PostgreSQL: each is refused with
problem+json and leaves nothing written (the session also fails on any logged 500)."""

from __future__ import annotations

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
