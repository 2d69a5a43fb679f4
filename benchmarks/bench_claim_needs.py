"""Claim latency with 500 queued jobs of mixed needs, against the plain claim before needs.

The queue: ``--jobs`` train jobs in a shuffled order, 40 % needing cuda, 20 % cuda and the
mjwarp backend, 40 % cpu (seeded). Timed, each claim one committed transaction as the server
runs it (SQLite ``BEGIN IMMEDIATE``, PostgreSQL ``FOR UPDATE SKIP LOCKED``), reaping included:

- ``cpu worker``: a cpu-only worker drains its jobs (it must pass over the cuda ones);
- ``nothing fits``: that worker claims again when only cuda jobs are left (the filter runs
  through every queued job and finds none);
- ``gpu worker``: a worker with a GPU and mjwarp drains a fresh queue (every job fits);
- baseline, same run: the claim before scheduling by resources (status and kind only, the
  oldest row) drains a fresh queue of the same jobs.

Reports p50 / p99 per claim in ms and the ratio to the baseline's p50.

    .venv/bin/python -m benchmarks.bench_claim_needs [--jobs 500] [--rounds 3] [--sqlite-only]
"""

from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import tempfile
import time
from collections.abc import Callable
from datetime import timedelta
from pathlib import Path

from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from benchmarks._server import create_pg_database, drop_pg_database
from storage import queue
from storage.models import Job, Worker, utcnow

LEASE_S = 30.0
CPU = queue.Resources(cpus=8)
GPU = queue.Resources(cpus=16, gpus=(queue.Gpu("bench GPU", 81559),),
                      backends=("mujoco", "mjwarp"))


def plain_claim(session: Session, worker_id: int, kinds: list[str], lease_s: float,
                _resources: queue.Resources | None = None) -> Job | None:
    """The claim as it was before needs: the oldest queued job of the kinds."""
    now = utcnow()
    queue.reap_expired(session, now)
    stmt = (select(Job).where(Job.status == "queued", Job.kind.in_(kinds)).order_by(Job.id)
            .limit(1).with_for_update(skip_locked=True))
    job = session.execute(stmt).scalar_one_or_none()
    if job is None:
        return None
    job.status, job.attempts, job.worker_id = "running", job.attempts + 1, worker_id
    job.lease_expires_at = now + timedelta(seconds=lease_s)
    job.started_at = job.started_at or now
    job.history = [*(job.history or []), {"attempt": job.attempts, "worker": worker_id}]
    session.flush()
    return job


def mixed_needs(n: int, seed: int) -> list[queue.Needs]:
    rng = random.Random(seed)
    out = ([queue.Needs("cuda")] * (n * 2 // 5) + [queue.Needs("cuda", "mjwarp")] * (n // 5))
    out += [queue.Needs()] * (n - len(out))
    rng.shuffle(out)
    return out


def fill(db, needs: list[queue.Needs]) -> int:  # type: ignore[no-untyped-def]
    """A fresh queue of ``needs`` and one registered worker; returns the worker's id."""
    with db.session() as s:
        s.execute(delete(Job))
        s.execute(delete(Worker))
        for n in needs:
            queue.enqueue(s, "train", {"num_envs": 8}, [1], needs=n)
        w = Worker(name="bench", kinds=["train"])
        s.add(w)
        s.flush()
        return w.id


def drain(db, claim: Callable, worker_id: int, resources: queue.Resources  # type: ignore[no-untyped-def]
          ) -> list[float]:
    """Claim until nothing is given; the latency of every claim that got a job."""
    lat = []
    while True:
        t0 = time.perf_counter()
        with db.session() as s:
            job = claim(s, worker_id, ["train"], LEASE_S, resources)
        dt = time.perf_counter() - t0
        if job is None:
            return lat
        lat.append(dt)


def empty_claims(db, worker_id: int, resources: queue.Resources, n: int = 50  # type: ignore[no-untyped-def]
                 ) -> list[float]:
    lat = []
    for _ in range(n):
        t0 = time.perf_counter()
        with db.session() as s:
            assert queue.claim(s, worker_id, ["train"], LEASE_S, resources) is None
        lat.append(time.perf_counter() - t0)
    return lat


def stats(lat: list[float]) -> dict[str, float]:
    lat = sorted(lat)
    return {"n": len(lat), "p50_ms": round(1e3 * statistics.median(lat), 3),
            "p99_ms": round(1e3 * lat[min(len(lat) - 1, int(0.99 * len(lat)))], 3)}


def bench(url: str, jobs: int, rounds: int) -> dict[str, dict[str, float]]:
    from app.db import Database
    from storage.migrate import upgrade

    db = Database(url)
    upgrade(db.engine)
    runs: dict[str, list[float]] = {"plain claim (baseline)": [], "cpu worker": [],
                                    "nothing fits": [], "gpu worker": []}
    try:
        for r in range(rounds):
            needs = mixed_needs(jobs, seed=r)
            wid = fill(db, needs)
            runs["plain claim (baseline)"] += drain(db, plain_claim, wid, CPU)
            wid = fill(db, needs)
            got = drain(db, queue.claim, wid, CPU)
            assert len(got) == sum(n.device == "cpu" for n in needs)
            runs["cpu worker"] += got
            runs["nothing fits"] += empty_claims(db, wid, CPU)
            wid = fill(db, needs)
            got = drain(db, queue.claim, wid, GPU)
            assert len(got) == jobs
            runs["gpu worker"] += got
    finally:
        db.dispose()
    out = {k: stats(v) for k, v in runs.items()}
    base = out["plain claim (baseline)"]["p50_ms"]
    for v in out.values():
        v["p50_vs_plain"] = round(v["p50_ms"] / base, 2)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=500)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--sqlite-only", action="store_true")
    ap.add_argument("--out", type=Path, default=None, help="also write the figures as JSON")
    args = ap.parse_args()
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        results["sqlite"] = bench(f"sqlite:///{Path(tmp) / 'bench.db'}", args.jobs, args.rounds)
    if not args.sqlite_only:
        name = f"studio_bench_claim_{os.getpid()}"
        url = create_pg_database(name)
        try:
            results["postgresql"] = bench(url, args.jobs, args.rounds)
        finally:
            drop_pg_database(name)
    for dialect, rows in results.items():
        print(f"{dialect}: {args.jobs} queued jobs, {args.rounds} rounds")
        for what, v in rows.items():
            print(f"  {what:24s} n={v['n']:5d}  p50 {v['p50_ms']:7.3f} ms  "
                  f"p99 {v['p99_ms']:7.3f} ms  p50 {v['p50_vs_plain']:.2f}x plain")
    if args.out:
        args.out.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
