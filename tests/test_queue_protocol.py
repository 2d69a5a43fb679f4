"""The worker protocol driven by hand on SQLite and PostgreSQL: the claim/heartbeat/finish
state machine, ownership, and bad input (each refused with problem+json, nothing changed)."""

from __future__ import annotations

import json

import httpx

from tests.helpers import StudioServer, problem


def _register(w: httpx.Client, name: str) -> int:
    r = w.post("worker/register", json={"name": name, "kinds": ["test_echo"]})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _claim_own(server: StudioServer, w: httpx.Client, wid: int, kind: str) -> dict:
    """Create a job of a kind no fixture worker serves and claim it by hand."""
    with server.client("coach") as c:
        job = c.post("jobs", json={"kind": kind, "config": {}}).json()
    for _ in range(50):  # older queued jobs of that kind may come first; finish them
        got = w.post("worker/claim", json={"worker_id": wid, "kinds": [kind]}).json()["job"]
        assert got is not None
        if got["id"] == job["id"]:
            return got
        w.post(f"worker/jobs/{got['id']}/finish", json={"worker_id": wid, "status": "failed",
                                                         "error": "cleanup"})
    raise AssertionError("could not claim the job")


def test_claim_heartbeat_finish_by_hand(server: StudioServer) -> None:
    with server.client("worker") as w, server.client("coach") as c:
        wid = _register(w, "hand")
        job = _claim_own(server, w, wid, "test_files")
        assert job["status"] == "running" and job["attempts"] == 1
        hb = w.post(f"worker/jobs/{job['id']}/heartbeat",
                    json={"worker_id": wid, "progress": 0.5, "message": "half"})
        assert hb.status_code == 200 and hb.json()["cancel"] is False
        listed = {x["id"]: x for x in c.get("workers", params={"limit": 200}).json()["items"]}
        assert listed[wid]["name"] == "hand" and listed[wid]["running_jobs"] == [job["id"]]
        problem(w.get("workers"), 403)
        assert c.get(f"jobs/{job['id']}").json()["progress"] == 0.5
        m = w.post(f"worker/jobs/{job['id']}/metrics", json={"worker_id": wid, "items": [
            {"iteration": 0, "values": {"loss": 1.5}}, {"iteration": 1, "values": {"loss": 1.0}}]})
        assert m.status_code == 200 and m.json() == {"stored": 2}
        # a resumed job re-logs an iteration: it replaces the old values
        w.post(f"worker/jobs/{job['id']}/metrics", json={"worker_id": wid, "items": [
            {"iteration": 1, "values": {"loss": 0.9}}]})
        got = c.get(f"jobs/{job['id']}/metrics").json()["items"]
        assert got == [{"iteration": 0, "values": {"loss": 1.5}},
                       {"iteration": 1, "values": {"loss": 0.9}}]
        assert w.get(f"worker/jobs/{job['id']}/latest-checkpoint").json() is None
        # cancel while running: the next heartbeat says so, finish records cancelled
        assert c.post(f"jobs/{job['id']}/cancel").json()["status"] == "running"
        assert w.post(f"worker/jobs/{job['id']}/heartbeat",
                      json={"worker_id": wid}).json()["cancel"] is True
        fin = w.post(f"worker/jobs/{job['id']}/finish",
                     json={"worker_id": wid, "status": "failed", "error": "stopped"})
        assert fin.status_code == 200 and fin.json()["status"] == "cancelled"
        # a finished job is no longer the worker's
        problem(w.post(f"worker/jobs/{job['id']}/heartbeat", json={"worker_id": wid}), 409)
        problem(w.post(f"worker/jobs/{job['id']}/finish",
                       json={"worker_id": wid, "status": "succeeded"}), 409)
        problem(w.post(f"worker/jobs/{job['id']}/metrics", json={"worker_id": wid, "items": [
            {"iteration": 5, "values": {"x": 1.0}}]}), 409)
        problem(c.post(f"jobs/{job['id']}/cancel"), 409)


def test_other_worker_cannot_touch_a_claimed_job(server: StudioServer) -> None:
    with server.client("worker") as w:
        a, b = _register(w, "a"), _register(w, "b")
        job = _claim_own(server, w, a, "test_files")
        for path, body in [("heartbeat", {"worker_id": b}),
                           ("finish", {"worker_id": b, "status": "succeeded"}),
                           ("metrics", {"worker_id": b, "items": []})]:
            problem(w.post(f"worker/jobs/{job['id']}/{path}", json=body), 409)
        r = w.post(f"worker/jobs/{job['id']}/artifacts",
                   data={"worker_id": str(b), "kind": "report"}, files={"file": ("r", b"x")})
        problem(r, 409)
        done = w.post(f"worker/jobs/{job['id']}/finish",
                      json={"worker_id": a, "status": "succeeded", "result": {"ok": 1}})
        assert done.json()["status"] == "succeeded" and done.json()["result"] == {"ok": 1}


def test_worker_protocol_bad_input(server: StudioServer) -> None:
    with server.client("worker") as w, server.client("coach") as c:
        wid = _register(w, "bad")
        job = _claim_own(server, w, wid, "test_files")
        jid = job["id"]
        raw = {"content-type": "application/json"}
        for body in [b'{"worker_id": %d, "progress": NaN}' % wid,
                     b'{"worker_id": %d, "progress": 1.5}' % wid,
                     b'{"worker_id": %d, "progress": -0.1}' % wid,
                     b'{"worker_id": %d, "bogus": 1}' % wid,
                     b'{"worker_id": "x"}']:
            problem(w.post(f"worker/jobs/{jid}/heartbeat", content=body, headers=raw), 422)
        for items in ('[{"iteration": 0, "values": {"loss": "NaN"}}]',
                      '[{"iteration": -1, "values": {}}]',
                      '[{"iteration": 0, "values": {"loss": 1e400}}]',
                      '[{"iteration": 0, "values": {"loss": -Infinity}}]',
                      '[{"iteration": 1099511627776, "values": {}}]'):
            body = f'{{"worker_id": {wid}, "items": {items}}}'.encode()
            problem(w.post(f"worker/jobs/{jid}/metrics", content=body, headers=raw), 422)
        problem(w.post(f"worker/jobs/{jid}/metrics", content=b'{"worker_id": %d, "items": '
                       b'[{"iteration": 0, "values": {"l": Infinity}}]}' % wid, headers=raw), 422)
        assert c.get(f"jobs/{jid}/metrics").json()["items"] == []
        problem(w.post(f"worker/jobs/{jid}/finish", json={"worker_id": wid, "status": "done"}),
                422)
        problem(w.post(f"worker/jobs/{jid}/finish", content=b'{"worker_id": %d, "status": '
                       b'"succeeded", "result": {"x": NaN}}' % wid, headers=raw), 422)
        # artifacts: missing iteration for a checkpoint, bad kind, bad meta, not a motion
        for data in ({"worker_id": str(wid), "kind": "checkpoint"},
                     {"worker_id": str(wid), "kind": "checkpoint", "meta": '{"iteration": -3}'},
                     {"worker_id": str(wid), "kind": "Bad Kind!"},
                     {"worker_id": str(wid), "kind": "report", "meta": "{not json"},
                     {"worker_id": str(wid), "kind": "report", "meta": "[1, 2]"},
                     {"worker_id": "abc", "kind": "report"},
                     {"worker_id": str(wid), "kind": "motion"},
                     {"worker_id": str(wid), "kind": "motion", "meta": '{"demo_id": 999999}'}):
            problem(w.post(f"worker/jobs/{jid}/artifacts", data=data,
                           files={"file": ("f.bin", b"not a motion")}), 422)
        problem(w.post(f"worker/jobs/{jid}/artifacts", data={"worker_id": str(wid),
                                                             "kind": "report"}), 400)
        assert c.get(f"jobs/{jid}/checkpoints").json()["items"] == []
        assert c.get(f"jobs/{jid}/artifacts").json()["items"] == []
        problem(w.post("worker/register", json={"name": ""}), 422)
        problem(w.post("worker/register", json={"name": "x" * 500}), 422)
        problem(w.post("worker/claim", json={"worker_id": 0}), 422)
        # the job is still running and ours
        assert w.post(f"worker/jobs/{jid}/finish", json={"worker_id": wid,
                                                         "status": "succeeded"}).status_code == 200


def test_lease_expiry_requeues_or_cancels(server: StudioServer) -> None:
    """Without heartbeats a lease (6 s on the test servers) expires: the job is requeued with
    the attempt recorded, or cancelled if a cancel was pending; heartbeats keep a lease."""
    import time

    with server.client("worker") as w, server.client("coach") as c:
        wid = _register(w, "silent")
        kept = _claim_own(server, w, wid, "test_files")
        dropped = _claim_own(server, w, wid, "test_files")
        doomed = _claim_own(server, w, wid, "test_files")
        assert c.post(f"jobs/{doomed['id']}/cancel").json()["cancel_requested"] is True
        t0 = time.monotonic()
        while time.monotonic() - t0 < 30:
            assert w.post(f"worker/jobs/{kept['id']}/heartbeat",
                          json={"worker_id": wid}).status_code == 200
            states = [c.get(f"jobs/{j['id']}").json()["status"] for j in (dropped, doomed)]
            if states == ["queued", "cancelled"]:
                break
            time.sleep(0.5)
        assert states == ["queued", "cancelled"], states
        assert time.monotonic() - t0 > 5  # not before the lease ran out
        again = c.get(f"jobs/{dropped['id']}").json()
        assert again["attempts"] == 1 and "lease expired" in again["error"]
        assert [h["outcome"] for h in again["history"]] == ["lease expired"]
        assert c.get(f"jobs/{kept['id']}").json()["status"] == "running"
        problem(w.post(f"worker/jobs/{dropped['id']}/heartbeat", json={"worker_id": wid}), 409)
        w.post(f"worker/jobs/{kept['id']}/finish", json={"worker_id": wid,
                                                          "status": "succeeded"})
        c.post(f"jobs/{dropped['id']}/cancel")


def test_best_checkpoint_by_its_probe(server: StudioServer) -> None:
    """GET /jobs/{id}/checkpoints/best: the checkpoint whose stored probe is best (the
    object rule first, then SR, fewer falls), not the last one; 404 while none was
    evaluated and for an unknown job."""
    with server.client("worker") as w, server.client(server.new_token("viewer")) as v:
        wid = _register(w, "best")
        job = _claim_own(server, w, wid, "test_files")

        def upload(job_id: int, it: int, **probe: float) -> int:
            meta = {"iteration": it, **{f"eval/{k}": x for k, x in probe.items()}}
            r = w.post(f"worker/jobs/{job_id}/artifacts",
                       files={"file": (f"checkpoint_{it}.pt", b"policy %d" % it)},
                       data={"worker_id": str(wid), "kind": "checkpoint",
                             "meta": json.dumps(meta)})
            assert r.status_code == 201, r.text
            return r.json()["id"]

        upload(job['id'], 10)  # no probe on this one
        p = problem(v.get(f"jobs/{job['id']}/checkpoints/best"), 404)
        assert "no evaluated checkpoint" in p["detail"]
        upload(job['id'], 100, success_rate=0.94, object_success_rate=0.59, fall_rate=0.03)
        lifted = upload(job['id'], 200, success_rate=0.81, object_success_rate=0.91, fall_rate=0.06)
        # the last checkpoint, as the pickup's ended
        upload(job['id'], 300, success_rate=0.02, object_success_rate=0.02, fall_rate=0.98)
        best = v.get(f"jobs/{job['id']}/checkpoints/best")
        assert best.status_code == 200, best.text
        assert best.json()["id"] == lifted and best.json()["iteration"] == 200
        # without an object rule: SR, then fewer falls
        job2 = _claim_own(server, w, wid, "test_files")
        upload(job2['id'], 1, success_rate=0.9, fall_rate=0.2)
        steady = upload(job2['id'], 2, success_rate=0.9, fall_rate=0.05)
        upload(job2['id'], 3, success_rate=0.5, fall_rate=0.0)
        assert v.get(f"jobs/{job2['id']}/checkpoints/best").json()["id"] == steady
        problem(v.get("jobs/987654/checkpoints/best"), 404)
