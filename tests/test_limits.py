"""Per-token limits: request rate and queued jobs answer 429 with Retry-After, per token, and
the worker protocol keeps working past them. Real servers with low limits."""

from __future__ import annotations

import time

import pytest

from tests.helpers import FINAL, StudioServer, problem

RATE = 40
QUEUED = 2


@pytest.fixture(scope="module", params=["sqlite", "postgres"])
def limited(request: pytest.FixtureRequest, server_pool) -> StudioServer:  # type: ignore[no-untyped-def]
    return server_pool.start(request.param, f"limits-{request.param}", env={
        "STUDIO_RATE_LIMIT_PER_MIN": str(RATE), "STUDIO_MAX_QUEUED_JOBS": str(QUEUED)})


def assert_429(resp, limit: str) -> dict:  # type: ignore[no-untyped-def]
    body = problem(resp, 429)
    assert body["limit"] == limit and limit.upper() in body["detail"].upper(), body
    retry = resp.headers["retry-after"]
    assert retry.isdigit() and 1 <= int(retry) <= 60 and body["retry_after_s"] == int(retry)
    return body


def test_queued_job_limit_per_token(limited: StudioServer) -> None:
    srv = limited
    a, b = srv.new_token("coach", "queue a"), srv.new_token("coach", "queue b")
    echo = {"kind": "test_echo", "config": {"value": 1}}
    with srv.client(a) as ca, srv.client(b) as cb:
        ids = [ca.post("jobs", json=echo).json()["id"] for _ in range(QUEUED)]
        body = assert_429(ca.post("jobs", json=echo), "max_queued_jobs")
        assert "STUDIO_MAX_QUEUED_JOBS" in body["detail"] and f"at most {QUEUED}" in body["detail"]
        assert_429(ca.post("jobs", json=echo), "max_queued_jobs")
        # the refused requests enqueued nothing; another token is not affected
        assert ca.get("jobs", params={"limit": 1}).json()["items"][0]["id"] == ids[-1]
        other = cb.post("jobs", json=echo)
        assert other.status_code == 202, other.text
        # a cancelled job no longer counts
        assert ca.post(f"jobs/{ids[0]}/cancel").status_code in (200, 202)
        again = ca.post("jobs", json=echo)
        assert again.status_code == 202, again.text
        for job_id in (ids[1], again.json()["id"], other.json()["id"]):
            ca.post(f"jobs/{job_id}/cancel")


@pytest.mark.parametrize("limited", ["sqlite"], indirect=True)  # counted in memory: one is enough
def test_request_rate_limit_per_token(limited: StudioServer, start_worker) -> None:  # type: ignore[no-untyped-def]
    srv = limited
    c_token, other = srv.new_token("coach", "rate a"), srv.new_token("coach", "rate b")
    with srv.client(c_token) as c, srv.client(other) as o:
        codes = [c.get("workers").status_code for _ in range(RATE)]
        assert codes == [200] * RATE
        started = time.monotonic()
        body = assert_429(c.get("workers"), "rate_limit_per_min")
        assert "STUDIO_RATE_LIMIT_PER_MIN" in body["detail"]
        assert_429(c.post("jobs", json={"kind": "test_echo"}), "rate_limit_per_min")
        assert o.get("workers").status_code == 200  # per token
        assert time.monotonic() - started < 30  # the window had not passed: a real refusal
    # the worker protocol is not counted: a worker token past the limit still runs a job whose
    # many progress heartbeats and metrics go through it
    w = srv.new_token("worker", "rate worker")
    with srv.client(w) as wc:
        codes = [wc.get("robots").status_code for _ in range(RATE + 1)]
        assert codes[-1] == 429 and set(codes[:-1]) == {200}
    start_worker(srv, token=w, kinds=["test_echo"])
    with srv.client(srv.new_token("coach", "rate poller")) as o:
        job = o.post("jobs", json={"kind": "test_echo", "config": {
            "steps": RATE * 2, "sleep_s": 2.0}}).json()
        deadline = time.monotonic() + 60
        while (done := o.get(f"jobs/{job['id']}").json())["status"] not in FINAL:
            assert time.monotonic() < deadline, done
            time.sleep(1.0)  # slow polling: this token is rate-limited too
        assert done["status"] == "succeeded", done
        metrics = o.get(f"jobs/{job['id']}/metrics", params={"limit": 1000}).json()
    assert len(metrics["items"]) == RATE * 2
