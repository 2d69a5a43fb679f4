"""50 concurrent clients polling job status for 60 s against one server on PostgreSQL.

Each client loops GET /api/v1/jobs/{id} (auth + a job row + its worker) over its own
keep-alive connection. Baseline in the same run: the same clients on GET /api/v1/health
(no auth, one SELECT 1), i.e. the server's floor; the ratio is status/health throughput.
The first 5 s of each run are a warm-up that is not timed (50 new connections, the database
pool growing), errors in it are still counted.
Reports requests/s, p50/p99 latency and errors (any non-200 or transport error).

    .venv/bin/python -m benchmarks.bench_poll [--clients 50] [--seconds 60] [--interval 0]
                                              [--sqlite] [--phase random|sync]
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import os
import random
import tempfile
import time
from pathlib import Path

import httpx

from benchmarks._server import create_pg_database, drop_pg_database, start_server


async def client_loop(base: str, path: str, token: str | None, until: float,
                      lat: list[float], errors: list[str], interval: float,
                      phase: str = "random", record_from: float = 0.0) -> None:
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    async with httpx.AsyncClient(base_url=base, headers=headers, timeout=30) as c:
        if interval > 0 and phase == "random":  # independent pollers are not in lock step
            await asyncio.sleep(random.uniform(0, interval))
        while time.perf_counter() < until:
            t0 = time.perf_counter()
            try:
                r = await c.get(path)
                if r.status_code != 200:
                    errors.append(str(r.status_code))
            except httpx.HTTPError as exc:
                errors.append(type(exc).__name__)
            if t0 >= record_from:  # warm-up polls (new connections, pool growth) not timed
                lat.append(time.perf_counter() - t0)
            if interval > 0:
                await asyncio.sleep(max(0.0, interval - (time.perf_counter() - t0)))


async def run(base: str, paths: list[str], token: str | None, clients: int, seconds: float,
              interval: float, phase: str = "random", warmup: float = 5.0) -> dict:
    lat: list[float] = []
    errors: list[str] = []
    gc.collect()
    gc.freeze()  # the client's own collections would show up as server latency
    t0 = time.perf_counter() + warmup
    until = t0 + seconds
    await asyncio.gather(*[client_loop(base, paths[i % len(paths)], token, until, lat, errors,
                                       interval, phase, t0) for i in range(clients)])
    dt = time.perf_counter() - t0
    lat.sort()
    pct = lambda q: lat[min(len(lat) - 1, int(q * len(lat)))] * 1000  # noqa: E731
    return {"n": len(lat), "rps": len(lat) / dt, "p50": pct(0.50), "p99": pct(0.99),
            "errors": len(errors), "kinds": sorted(set(errors))[:5]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--seconds", type=float, default=60)
    ap.add_argument("--sqlite", action="store_true", help="SQLite instead of PostgreSQL")
    ap.add_argument("--interval", type=float, default=0.0,
                    help="seconds between one client's polls (0: as fast as possible)")
    ap.add_argument("--phase", choices=["random", "sync"], default="random",
                    help="random: each client starts at a random point of its interval (what "
                         "independent pollers do); sync: all 50 fire together every interval")
    args = ap.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="bench-poll-"))
    db_name = f"studio_bench_{os.getpid()}"
    url = None if args.sqlite else create_pg_database(db_name)
    server = start_server(folder, url)
    try:
        with server.client("coach") as c:
            ids = [c.post("jobs", json={"kind": "test_echo", "config": {"value": i}}).json()["id"]
                   for i in range(10)]
        token = server.token("coach")
        base = server.api + "/"
        health = asyncio.run(run(base, ["health"], None, args.clients, args.seconds,
                                 args.interval, args.phase))
        status = asyncio.run(run(base, [f"jobs/{i}" for i in ids], token, args.clients,
                                 args.seconds, args.interval, args.phase))
        db = "SQLite" if args.sqlite else "PostgreSQL"
        pace = (f"every {args.interval:g} s ({args.phase} phase)" if args.interval
                else "back to back")
        print(f"{args.clients} clients polling {pace} for {args.seconds:.0f} s, one server on "
              f"{db}, {os.cpu_count()} cores (clients on the same machine)")
        for name, r in (("GET /health (baseline)", health), ("GET /jobs/{id}", status)):
            print(f"  {name:<24} {r['rps']:8.1f} req/s  p50 {r['p50']:6.1f} ms  "
                  f"p99 {r['p99']:6.1f} ms  errors {r['errors']} {r['kinds'] or ''}")
        print(f"  ratio status/health throughput: {status['rps'] / health['rps']:.2f}")
    finally:
        server.stop()
        if url:
            drop_pg_database(db_name)


if __name__ == "__main__":
    main()
