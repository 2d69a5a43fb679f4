"""Scheduling by resources on SQLite and PostgreSQL: a job needs a device, a physics backend
and maybe a GPU memory; a worker registers what it has; the claim gives a worker only jobs it
can run, and a queued job no live worker can run says why (``waiting_reason``).

Workers here are registered over HTTP by hand (registration is data: no GPU is needed to
advertise one) and as real `studio worker` processes with their flags. Each dialect gets its
own server, so that no other test's workers count as live ones.
"""

from __future__ import annotations

import io
import os
import subprocess
import sys
import time
from collections.abc import Iterator

import httpx
import pytest
from alembic import command
from sqlalchemy import select, text

from app.db import Database
from app.jobkinds import config_needs, discover
from app.viewer.panels.train import jobs_table
from storage import queue
from storage.migrate import alembic_config, upgrade
from storage.models import Job, Worker
from storage.queue import LiveWorker, Needs, Resources
from tests.conftest import ServerPool
from tests.helpers import (
    PG_REASON,
    ROOT,
    TEST_JOB_MODULES,
    StudioServer,
    base_env,
    create_pg_database,
    drop_pg_database,
    pg_connect,
    problem,
    require_or_skip,
)
from worker.resources import ResourceError, advertised

KIND = "test_needs"
GPU_24G = {"name": "Test GPU 24G", "memory_mib": 24576}
GPU_80G = {"name": "Test GPU 80G", "memory_mib": 81559}


@pytest.fixture(scope="module", params=["sqlite", "postgres"])
def sched(request: pytest.FixtureRequest, server_pool: ServerPool) -> StudioServer:
    """A server of its own (its live workers are only this module's) with the test_needs
    kind."""
    return server_pool.start(request.param, key=f"sched-{request.param}", env={
        "STUDIO_EXTRA_JOB_MODULES": f"{TEST_JOB_MODULES},tests.queue_kinds.needs"})


def _register(w: httpx.Client, name: str, resources: dict | None = None,
              kinds: list[str] | None = None) -> int:
    body: dict = {"name": name, "kinds": kinds if kinds is not None else [KIND]}
    if resources is not None:
        body["resources"] = resources
    r = w.post("worker/register", json=body)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _enqueue(c: httpx.Client, **config) -> dict:  # type: ignore[no-untyped-def]
    r = c.post("jobs", json={"kind": KIND, "config": config})
    assert r.status_code == 202, r.text
    return r.json()


def _claim(w: httpx.Client, wid: int) -> dict | None:
    r = w.post("worker/claim", json={"worker_id": wid, "kinds": [KIND]})
    assert r.status_code == 200, r.text
    return r.json()["job"]


def _finish(w: httpx.Client, wid: int, job: dict) -> None:
    r = w.post(f"worker/jobs/{job['id']}/finish", json={"worker_id": wid, "status": "succeeded"})
    assert r.status_code == 200, r.text


def _wait_until_no_live(c: httpx.Client, gpu_only: bool = True) -> None:
    """No live worker (with a GPU): hand-registered ones stop counting one lease after they
    were last seen. The tests run in an order that makes this wait short."""
    deadline = time.monotonic() + 15
    while any(x["alive"] and (x["resources"]["gpus"] or not gpu_only)
              for x in c.get("workers", params={"limit": 200}).json()["items"]):
        assert time.monotonic() < deadline, "a worker is still live"
        time.sleep(0.25)


def _cancel_queued(c: httpx.Client) -> None:
    for j in c.get("jobs", params={"kind": KIND, "status": "queued", "limit": 200}
                   ).json()["items"]:
        c.post(f"jobs/{j['id']}/cancel")


@pytest.fixture
def clients(sched: StudioServer) -> Iterator[tuple[httpx.Client, httpx.Client]]:
    """Coach and worker clients; no queued test_needs job before or after the test."""
    with sched.client("coach") as c, sched.client("worker") as w:
        _cancel_queued(c)
        yield c, w
        _cancel_queued(c)


def test_reason_without_live_workers_or_kind(clients) -> None:  # type: ignore[no-untyped-def]
    c, w = clients
    _wait_until_no_live(c, gpu_only=False)
    job = _enqueue(c, tag="nobody")
    assert job["waiting_reason"].startswith("no live worker: none has been seen"), job
    _register(w, "echo-only", {"cpus": 2}, kinds=["test_echo"])
    assert c.get(f"jobs/{job['id']}").json()["waiting_reason"] == (
        "no live worker runs test_needs jobs (1 live worker: kinds test_echo)")


def test_old_registration_body_is_a_cpu_mujoco_worker(clients) -> None:  # type: ignore[no-untyped-def]
    c, w = clients
    _wait_until_no_live(c)
    r = w.post("worker/register", json={"name": "old-worker", "hostname": "h",
                                        "kinds": [KIND]})
    assert r.status_code == 201, r.text
    wid = r.json()["id"]
    listed = {x["id"]: x for x in c.get("workers", params={"limit": 200}).json()["items"]}
    assert listed[wid]["resources"] == {"cpus": None, "gpus": [], "backends": ["mujoco"]}
    cuda = _enqueue(c, device="cuda")
    warp = _enqueue(c, backend="mjwarp")
    plain = _enqueue(c)
    got = _claim(w, wid)
    assert got is not None and got["id"] == plain["id"]
    assert _claim(w, wid) is None
    _finish(w, wid, got)
    assert c.get(f"jobs/{cuda['id']}").json()["waiting_reason"].startswith("needs device cuda")
    assert c.get(f"jobs/{warp['id']}").json()["waiting_reason"].startswith(
        "needs backend mjwarp")


def test_real_cpu_worker_with_flags(sched: StudioServer, clients, start_worker) -> None:  # type: ignore[no-untyped-def]
    c, _ = clients
    _wait_until_no_live(c)
    proc = start_worker(sched, kinds=[KIND], name="flagged-cpu",
                        args=["--device", "cpu", "--cpus", "1"])
    deadline = time.monotonic() + 60
    mine = None
    while mine is None:
        assert time.monotonic() < deadline and proc.alive(), proc.log()
        mine = next((x for x in c.get("workers", params={"limit": 200}).json()["items"]
                     if x["name"] == "flagged-cpu" and x["alive"]), None)
        time.sleep(0.2)
    assert mine["resources"] == {"cpus": 1, "gpus": [], "backends": ["mujoco"]}
    cuda = _enqueue(c, device="cuda", tag="stays")
    plain = _enqueue(c, tag="runs")
    done = sched.wait_job(plain["id"], timeout=60)
    assert done["status"] == "succeeded" and done["worker"] == "flagged-cpu", done
    assert done["result"]["tag"] == "runs"
    time.sleep(1.0)  # a few more claims of the worker's long poll
    still = c.get(f"jobs/{cuda['id']}").json()
    assert still["status"] == "queued" and still["worker"] is None
    assert still["waiting_reason"].startswith("needs device cuda; no live worker has a GPU")


def test_cuda_job_waits_for_a_gpu_worker(clients) -> None:  # type: ignore[no-untyped-def]
    c, w = clients
    _wait_until_no_live(c)
    cpu = _register(w, "cpu-box", {"cpus": 8, "gpus": [], "backends": ["mujoco"]})
    job = _enqueue(c, device="cuda", tag="cuda")
    assert job["needs"] == {"device": "cuda", "backend": "mujoco", "min_gpu_memory_mib": None,
                            "gpus": 1}
    reason = c.get(f"jobs/{job['id']}").json()["waiting_reason"]
    assert reason is not None and reason.startswith(
        "needs device cuda; no live worker has a GPU ("), reason
    assert "cpu only" in reason
    listed = {j["id"]: j for j in c.get("jobs", params={"kind": KIND}).json()["items"]}
    assert listed[job["id"]]["waiting_reason"] == reason
    assert _claim(w, cpu) is None  # the cpu worker does not take it
    # a cpu job queued after it goes to the cpu worker: the cuda job does not block the queue
    cpu_job = _enqueue(c, tag="cpu")
    assert cpu_job["waiting_reason"] is None and cpu_job["needs"]["device"] == "cpu"
    got = _claim(w, cpu)
    assert got is not None and got["id"] == cpu_job["id"] and got["worker"] == "cpu-box"
    _finish(w, cpu, got)
    # a worker that registers a GPU: the reason clears and that worker claims the job
    gpu = _register(w, "gpu-box", {"cpus": 16, "gpus": [GPU_24G], "backends": ["mujoco"]})
    assert c.get(f"jobs/{job['id']}").json()["waiting_reason"] is None
    got = _claim(w, gpu)
    assert got is not None and got["id"] == job["id"] and got["worker"] == "gpu-box"
    now = c.get(f"jobs/{job['id']}").json()
    assert now["status"] == "running" and now["worker"] == "gpu-box"
    assert now["waiting_reason"] is None
    listed = {x["id"]: x for x in c.get("workers", params={"limit": 200}).json()["items"]}
    assert listed[gpu]["resources"] == {"cpus": 16, "gpus": [GPU_24G], "backends": ["mujoco"]}
    assert listed[gpu]["running_jobs"] == [job["id"]]
    _finish(w, gpu, got)
    # the studio's job table: the worker of each job, and why the waiting one waits
    waiting = _enqueue(c, device="cuda", min_gpu_memory_mib=99999, tag="too big")
    rows = c.get("jobs", params={"kind": KIND, "limit": 3}).json()["items"]
    table = jobs_table(rows, {}).splitlines()
    assert "| worker |" in table[0]
    assert table[2].startswith(f"| #{waiting['id']} | {KIND} | queued: waiting, needs a GPU "
                               "with at least 99999 MiB; the largest on a live worker has "
                               "24576 MiB | — |"), table[2]
    assert table[3].startswith(f"| #{cpu_job['id']} | {KIND} | succeeded | cpu-box |")
    assert table[4].startswith(f"| #{job['id']} | {KIND} | succeeded | gpu-box |"), table[4]
    c.post(f"jobs/{waiting['id']}/cancel")
    # a GPU worker takes cpu jobs too
    later = _enqueue(c, tag="cpu on gpu")
    got = _claim(w, gpu)
    assert got is not None and got["id"] == later["id"]
    _finish(w, gpu, got)


def test_gpu_memory_and_backend_needs(clients) -> None:  # type: ignore[no-untyped-def]
    c, w = clients
    small = _register(w, "small-gpu", {"gpus": [GPU_24G], "backends": ["mujoco"]})
    big_job = _enqueue(c, device="cuda", min_gpu_memory_mib=40000)
    assert big_job["needs"]["min_gpu_memory_mib"] == 40000
    assert big_job["waiting_reason"] == ("needs a GPU with at least 40000 MiB; the largest on "
                                         "a live worker has 24576 MiB")
    warp_job = _enqueue(c, device="cuda", backend="mjwarp")
    assert warp_job["needs"] == {"device": "cuda", "backend": "mjwarp",
                                 "min_gpu_memory_mib": None, "gpus": 1}
    reason = warp_job["waiting_reason"]  # earlier tests' GPU workers may still count
    assert reason.startswith("needs backend mjwarp; no live worker offers it ("), reason
    assert reason.endswith(" offer: mujoco)"), reason
    assert _claim(w, small) is None
    big = _register(w, "big-gpu", {"gpus": [GPU_24G, GPU_80G],
                                   "backends": ["mujoco", "mjwarp"]})
    assert c.get(f"jobs/{big_job['id']}").json()["waiting_reason"] is None
    assert c.get(f"jobs/{warp_job['id']}").json()["waiting_reason"] is None
    assert _claim(w, small) is None  # still too small, and no mjwarp
    first, second = _claim(w, big), _claim(w, big)
    assert first is not None and second is not None
    assert (first["id"], second["id"]) == (big_job["id"], warp_job["id"])  # oldest first
    _finish(w, big, first)
    _finish(w, big, second)


def test_registration_resources_bad_input(clients) -> None:  # type: ignore[no-untyped-def]
    _, w = clients
    for resources, field in [
        ({"gpus": [{"name": "x", "memory_mib": -1}]}, "memory_mib"),
        ({"gpus": [{"name": "x", "memory_mib": "8000"}]}, "memory_mib"),
        ({"backends": []}, "backends"),
        ({"backends": ["Bad Name"]}, "backends"),
        ({"cpus": 0}, "cpus"),
        ({"gpu": []}, "gpu"),
    ]:
        p = problem(w.post("worker/register", json={"name": "bad", "resources": resources}),
                    422)
        assert any(field in ".".join(e["loc"]) for e in p["errors"]), (resources, p)


def test_worker_flags_refuse_what_the_machine_lacks() -> None:
    detected = {"cpus": 4, "gpus": [GPU_24G], "backends": ["mujoco", "mjwarp"]}
    assert advertised(detected) == detected
    assert advertised(detected, device="cpu") == {"cpus": 4, "gpus": [], "backends": ["mujoco"]}
    assert advertised(detected, gpus=0)["gpus"] == []
    assert advertised(detected, backends=["mujoco"])["backends"] == ["mujoco"]
    assert advertised(detected, cpus=2)["cpus"] == 2
    for kwargs, msg in [({"gpus": 2}, "1 CUDA device"), ({"cpus": 9}, "4 cores"),
                        ({"device": "cpu", "backends": ["mjwarp"]}, "mjwarp not available")]:
        with pytest.raises(ResourceError, match=msg):
            advertised(detected, **kwargs)
    no_gpu = {"cpus": 2, "gpus": [], "backends": ["mujoco"]}
    with pytest.raises(ResourceError, match="no CUDA device"):
        advertised(no_gpu, device="cuda")
    # the real command on this machine: a clear exit, before it contacts any server
    env = base_env({"STUDIO_TOKEN": "x"})
    out = subprocess.run([sys.executable, "-m", "app.cli", "worker", "--server",
                          "http://127.0.0.1:9", "--backends", "mujoco,nope"], env=env,
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "nope not available" in out.stderr, out.stderr


def test_needs_derived_from_job_configs() -> None:
    kinds = discover()
    train, evaluate = kinds["train"], kinds["evaluate"]
    cfg = train.config_model.model_validate({"device": "cuda", "min_gpu_memory_mib": 16000})
    assert train.needs(cfg.model_dump(mode="json")) == Needs("cuda", "mujoco", 16000)
    default = train.config_model.model_validate({}).model_dump(mode="json")
    assert train.needs(default) == Needs("cpu", "mujoco", None)
    with pytest.raises(ValueError, match="device 'cuda' only"):
        train.config_model.model_validate({"min_gpu_memory_mib": 16000})
    ev = evaluate.config_model.model_validate({"checkpoint_id": 1}).model_dump(mode="json")
    assert evaluate.needs(ev) == Needs()
    assert config_needs({"device": "cuda", "backend": "mjwarp"}) == Needs("cuda", "mjwarp")


def test_train_job_needs_over_rest(sched: StudioServer, clients) -> None:  # type: ignore[no-untyped-def]
    from skills.examples.library import get_example

    c, _ = clients
    ex = get_example("example-forehand")
    r = c.post("demos", data={"name": "forehand", "robot": ex.robot, "format": "npz"},
               files={"file": ("forehand.npz", io.BytesIO(ex.motion().to_bytes()),
                               "application/octet-stream")})
    assert r.status_code == 201, r.text
    r = c.post("skills", json={"name": f"sched-forehand-{time.monotonic_ns()}",
                               "motion_id": r.json()["motion_id"],
                               "interaction": ex.interaction(), "goal": ex.goal})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    base = {"num_envs": 8, "iterations": 1}
    r = c.post("jobs", json={"kind": "train", "skill_ids": [sid], "config": {
        **base, "device": "cuda", "min_gpu_memory_mib": 16000}})
    assert r.status_code == 202, r.text
    job = r.json()
    try:
        assert job["needs"] == {"device": "cuda", "backend": "mujoco",
                                "min_gpu_memory_mib": 16000, "gpus": 1}
        assert job["waiting_reason"] is not None  # no live worker runs train jobs here
        p = problem(c.post("jobs", json={"kind": "train", "skill_ids": [sid], "config": {
            **base, "min_gpu_memory_mib": 16000}}), 422)
        assert "min_gpu_memory_mib" in p["detail"] and "cuda" in p["detail"]
        p = problem(c.post("jobs", json={"kind": "train", "skill_ids": [sid], "config": {
            **base, "backend": "mjwarp"}}), 422)
        assert "backend" in p["detail"]
    finally:
        c.post(f"jobs/{job['id']}/cancel")


def test_waiting_reason_rules() -> None:
    cpu = LiveWorker("a", ("train",), Resources(cpus=2))
    gpu = LiveWorker("b", ("train",), Resources(gpus=(queue.Gpu("g", 8000),)))
    any_kind = LiveWorker("c", (), Resources(gpus=(queue.Gpu("g", 8000),),
                                             backends=("mujoco", "mjwarp")))
    cuda = Needs("cuda")
    assert queue.waiting_reason("train", cuda, []).startswith("no live worker: ")
    assert queue.waiting_reason("evaluate", Needs(), [cpu]) == (
        "no live worker runs evaluate jobs (1 live worker: kinds train)")
    assert queue.waiting_reason("train", cuda, [cpu, cpu]) == (
        "needs device cuda; no live worker has a GPU (2 workers: cpu only)")
    assert queue.waiting_reason("train", cuda, [cpu, gpu]) is None
    assert queue.waiting_reason("train", Needs(), [cpu]) is None
    assert queue.waiting_reason("train", Needs("cuda", min_gpu_memory_mib=9000), [gpu]) == (
        "needs a GPU with at least 9000 MiB; the largest on a live worker has 8000 MiB")
    assert queue.waiting_reason("train", Needs("cuda", "mjwarp"), [cpu, gpu]) == (
        "needs backend mjwarp; no live worker offers it (1 worker offer: mujoco)")
    assert queue.waiting_reason("train", Needs("cuda", "mjwarp"), [gpu, any_kind]) is None
    with pytest.raises(ValueError):
        Needs("tpu")


# --- migration 0003 on a database at 0002 ----------------------------------------------------

T0 = "2026-01-01 00:00:00"


def _at_0002_then_head(url: str) -> None:
    """A database built to 0002 with a worker and queued jobs (one asking for cuda), then
    upgraded: the worker reads as cpu-only mujoco, the cuda job needs cuda, claims agree."""
    db = Database(url)
    try:
        cfg = alembic_config(url)
        with db.engine.begin() as conn:
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, "0002")
        with db.engine.begin() as conn:
            conn.execute(text("INSERT INTO workers (name, kinds, created_at, last_seen_at) "
                              "VALUES ('old', '[\"train\"]', :t, :t)"), {"t": T0})
            for config in ('{"device": "cuda", "num_envs": 8}', '{"device": "cpu"}', "{}"):
                conn.execute(text(
                    "INSERT INTO jobs (kind, status, config, skill_ids, progress, attempts, "
                    "max_attempts, history, cancel_requested, created_at, updated_at) VALUES "
                    "('train', 'queued', :c, '[]', 0, 0, 3, '[]', false, :t, :t)"),
                    {"c": config, "t": "2026-01-01"})
        upgrade(db.engine)
        with db.session() as s:
            worker = s.execute(select(Worker)).scalar_one()
            assert worker.resources is None
            jobs = s.execute(select(Job).order_by(Job.id)).scalars().all()
            assert [j.needs for j in jobs] == [
                {"device": "cuda", "backend": "mujoco", "min_gpu_memory_mib": None,
                 "gpus": 1},
                {"device": "cpu", "backend": "mujoco", "min_gpu_memory_mib": None,
                 "gpus": 1},
                {"device": "cpu", "backend": "mujoco", "min_gpu_memory_mib": None,
                 "gpus": 1}]
            got = queue.claim(s, worker.id, ["train"], 30.0)  # the row's null resources
            assert got is not None and got.id == jobs[1].id
            got = queue.claim(s, worker.id, ["train"], 30.0, Resources(
                gpus=(queue.Gpu("g", 1000),)))
            assert got is not None and got.id == jobs[0].id
    finally:
        db.dispose()


def test_migration_0003_on_a_0002_sqlite_database(tmp_path) -> None:
    _at_0002_then_head(f"sqlite:///{tmp_path / 'old.db'}")


def test_migration_0003_on_a_0002_postgres_database() -> None:
    require_or_skip(pg_connect() is not None, PG_REASON)
    name = f"studio_mig3_{os.getpid()}"
    url = create_pg_database(name)
    try:
        _at_0002_then_head(url)
    finally:
        drop_pg_database(name)
