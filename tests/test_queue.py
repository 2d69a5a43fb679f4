"""The job queue under real concurrency, on SQLite (BEGIN IMMEDIATE) and PostgreSQL
(FOR UPDATE SKIP LOCKED): races, lost workers, cancellation of running jobs."""

from __future__ import annotations

import os
import time
from collections import Counter
from pathlib import Path

import pytest

from tests.helpers import StudioServer


def _runs(mark_dir: Path) -> list[tuple[int, int, int]]:
    path = mark_dir / "runs.log"
    if not path.exists():
        return []
    return [tuple(map(int, line.split())) for line in path.read_text().splitlines()]


def _wait(pred, timeout: float, what: str):  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie counts as gone
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[-1][0] != "Z"
    except OSError:
        return False


@pytest.mark.slow
def test_four_workers_race_for_120_jobs(server: StudioServer, start_worker, tmp_path) -> None:
    """Every job runs exactly once and succeeds; the work is spread over the workers."""
    n = 120
    with server.client("coach") as c:
        ids = []
        for i in range(n):
            r = c.post("jobs", json={"kind": "test_echo", "config": {
                "value": i, "mark_dir": str(tmp_path), "report": False}})
            assert r.status_code == 202
            ids.append(r.json()["id"])
        workers = [start_worker(server, kinds=["test_echo"], name=f"race{k}") for k in range(4)]
        t0 = time.monotonic()
        for jid in ids:
            job = server.wait_job(jid, timeout=240)
            assert job["status"] == "succeeded", job
            assert job["attempts"] == 1 and len(job["history"]) == 1, job
        elapsed = time.monotonic() - t0
        runs = _runs(tmp_path)
        count = Counter(r[0] for r in runs)
        assert set(count) == set(ids), "some jobs never ran"
        assert all(v == 1 for v in count.values()), [k for k, v in count.items() if v > 1]
        values = sorted(server_job["result"]["value"] for server_job in
                        (c.get(f"jobs/{j}").json() for j in ids[:20]))
        assert values == list(range(20))
        by_worker = Counter(c.get(f"jobs/{j}").json()["worker"] for j in ids)
        assert len(by_worker) >= 2, by_worker  # more than one worker took part
        for w in workers:
            assert w.alive(), w.log()[-2000:]
        print(f"{server.dialect}: {n} jobs on 4 workers in {elapsed:.1f}s; per worker "
              f"{dict(by_worker)}")


@pytest.mark.slow
def test_sigkilled_worker_job_requeued_and_finished_elsewhere(server: StudioServer,
                                                              start_worker, tmp_path) -> None:
    with server.client("coach") as c:
        retry = c.post("jobs", json={"kind": "test_echo", "config": {
            "value": 7, "sleep_s": 3.0, "steps": 6, "mark_dir": str(tmp_path)}}).json()
        once = c.post("jobs", json={"kind": "test_echo", "max_attempts": 1, "config": {
            "value": 8, "sleep_s": 3.0, "steps": 6, "mark_dir": str(tmp_path)}}).json()
        victim = start_worker(server, kinds=["test_echo"], concurrency=2, name="victim")
        _wait(lambda: len(_runs(tmp_path)) == 2, 60, "both jobs to start on the victim")
        first = c.get(f"jobs/{retry['id']}").json()
        assert first["status"] == "running" and first["worker"] == "victim"
        victim.kill()  # SIGKILL: no goodbye, the lease just stops being renewed
        # the orphaned job processes notice their parent is gone and exit
        child_pids = [pid for _, _, pid in _runs(tmp_path)]
        _wait(lambda: not any(_alive(p) for p in child_pids), 10, "orphaned job processes")
        t_kill = time.monotonic()
        failed = server.wait_job(once["id"], timeout=60)
        assert failed["status"] == "failed" and failed["attempts"] == 1
        assert "lease expired" in failed["error"] and "1 of 1 attempts" in failed["error"]
        requeued = server.wait_job(retry["id"], timeout=60, states=("queued",))
        assert time.monotonic() - t_kill < 20
        assert requeued["attempts"] == 1 and requeued["worker"] is None
        assert requeued["history"][0]["outcome"] == "lease expired"
        rescuer = start_worker(server, kinds=["test_echo"], name="rescuer")
        done = server.wait_job(retry["id"], timeout=90)
        assert done["status"] == "succeeded", done
        assert done["attempts"] == 2 and done["result"]["attempt"] == 2
        assert done["worker"] == "rescuer"
        assert [h["outcome"] for h in done["history"]] == ["lease expired", "succeeded"]
        assert [h["attempt"] for h in done["history"]] == [1, 2]
        assert [(j, a) for j, a, _ in _runs(tmp_path) if j == retry["id"]] == [
            (retry["id"], 1), (retry["id"], 2)]
        assert rescuer.alive()


@pytest.mark.slow
@pytest.mark.parametrize("ignore_cancel", [False, True], ids=["cooperative", "stubborn"])
def test_cancel_reaches_running_job(server: StudioServer, start_worker, tmp_path,
                                    ignore_cancel: bool) -> None:
    """A cooperative handler returns at its next check; a stubborn one is terminated."""
    with server.client("coach") as c:
        job = c.post("jobs", json={"kind": "test_echo", "config": {
            "value": 1, "sleep_s": 60.0, "steps": 120, "ignore_cancel": ignore_cancel,
            "mark_dir": str(tmp_path)}}).json()
        w = start_worker(server, kinds=["test_echo"], name="canceller")
        _wait(lambda: _runs(tmp_path), 60, "the job to start")
        pid = _runs(tmp_path)[0][2]
        _wait(lambda: c.get(f"jobs/{job['id']}").json()["progress"] > 0, 30, "progress")
        t0 = time.monotonic()
        r = c.post(f"jobs/{job['id']}/cancel")
        assert r.status_code == 200 and r.json()["cancel_requested"] is True
        done = server.wait_job(job["id"], timeout=30)
        took = time.monotonic() - t0
        assert done["status"] == "cancelled", done
        assert took < (4 if not ignore_cancel else 12), took
        assert not _alive(pid), "the job process still runs after cancel"
        assert done["progress"] < 1.0
        assert w.alive()
        # the worker is free for the next job
        nxt = c.post("jobs", json={"kind": "test_echo", "config": {"value": 2}}).json()
        assert server.wait_job(nxt["id"], timeout=60)["status"] == "succeeded"


def test_stopped_worker_gives_its_job_back(server: StudioServer, start_worker, tmp_path) -> None:
    """SIGTERM (e.g. `docker stop`): the job returns to the queue at once, attempt not
    counted, ready for the next worker."""
    with server.client("coach") as c:
        job = c.post("jobs", json={"kind": "test_echo", "config": {
            "value": 3, "sleep_s": 30.0, "steps": 60, "mark_dir": str(tmp_path)}}).json()
        w = start_worker(server, kinds=["test_echo"], name="leaving")
        _wait(lambda: _runs(tmp_path), 60, "the job to start")
        t0 = time.monotonic()
        w.stop()
        back = server.wait_job(job["id"], timeout=20, states=("queued",))
        assert time.monotonic() - t0 < 15
        assert back["attempts"] == 0 and back["history"][0]["outcome"] == "released"
        c.post(f"jobs/{job['id']}/cancel")
        assert c.get(f"jobs/{job['id']}").json()["status"] == "cancelled"
