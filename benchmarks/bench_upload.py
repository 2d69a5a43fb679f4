"""Upload a 1 GB file to a real server: MB/s and the server's peak memory growth.

Baseline (same run, same disk): writing the same bytes to a file in the data dir with
hash + fsync, i.e. what the blob store cannot beat. Reported as a ratio.
Two routes: the worker artifact upload (stored as a blob, 201) and POST /demos (the
coach's path; the bytes are not a motion, so it streams everything, then refuses with 422).

    .venv/bin/python -m benchmarks.bench_upload [--mb 1024] [--repeats 3] [--dir /tmp/x]
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

from benchmarks._server import rss_kb, start_server

BLOCK = os.urandom(4 * 1024 * 1024)


class RepeatReader:
    """A file-like object of ``size`` bytes made of one random block (no disk, no RAM)."""

    def __init__(self, size: int) -> None:
        self.size, self.pos = size, 0

    def read(self, n: int = -1) -> bytes:
        left = self.size - self.pos
        if left <= 0:
            return b""
        n = left if n < 0 else min(n, left)
        start = self.pos % len(BLOCK)
        out = BLOCK[start:start + n]
        while len(out) < n:
            out += BLOCK[:n - len(out)]
        self.pos += n
        return out

    def __iter__(self):  # type: ignore[no-untyped-def]
        while chunk := self.read(1024 * 1024):
            yield chunk


def disk_baseline(folder: Path, size: int) -> float:
    path = folder / "baseline.bin"
    h = hashlib.sha256()
    t0 = time.perf_counter()
    with open(path, "wb") as f:
        for chunk in RepeatReader(size):
            h.update(chunk)
            f.write(chunk)
        f.flush()
        os.fsync(f.fileno())
    dt = time.perf_counter() - t0
    path.unlink()
    return size / dt / 1e6


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mb", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--dir", default=None, help="data dir (default: a temp dir)")
    args = ap.parse_args()
    size = args.mb * 1024 * 1024
    folder = Path(args.dir or tempfile.mkdtemp(prefix="bench-upload-"))
    folder.mkdir(parents=True, exist_ok=True)
    server = start_server(folder / "data", None, env={"STUDIO_MAX_UPLOAD_MB": str(args.mb + 16),
                                                       "STUDIO_LEASE_S": "600"})
    try:
        admin = server.client("admin", timeout=600)
        wid = admin.post("worker/register", json={"name": "bench", "kinds": ["test_echo"]}
                         ).json()["id"]
        job = admin.post("jobs", json={"kind": "test_echo", "config": {}}).json()
        claimed = admin.post("worker/claim", json={"worker_id": wid, "kinds": ["test_echo"]}
                             ).json()["job"]
        assert claimed and claimed["id"] == job["id"]
        # warm-up: the first motion import loads the robot model; the first large write on a
        # fresh disk area is slow on this VM (thin-provisioned blocks), for the baseline too
        admin.post("demos", data={"format": "npz", "robot": "humanoid"},
                   files={"file": ("w.npz", b"warm-up")})
        disk_baseline(folder, 256 * 1024 * 1024)
        rss0, _ = rss_kb(server.proc.pid)
        bases, arts, demos, peak = [], [], [], 0
        for _ in range(args.repeats):  # interleaved, median of each
            bases.append(disk_baseline(folder, size))
            t0 = time.perf_counter()
            r = admin.post(f"worker/jobs/{job['id']}/artifacts",
                           data={"worker_id": str(wid), "kind": "report", "name": "big.bin"},
                           files={"file": ("big.bin", RepeatReader(size))})
            dt = time.perf_counter() - t0
            assert r.status_code == 201, r.text
            assert r.json()["size"] == size
            arts.append(size / dt / 1e6)
            t0 = time.perf_counter()
            r = admin.post("demos", data={"format": "npz", "robot": "humanoid"},
                           files={"file": ("big.npz", RepeatReader(size))})
            dt2 = time.perf_counter() - t0
            assert r.status_code == 422, r.text
            demos.append(size / dt2 / 1e6)
            peak = max(peak, rss_kb(server.proc.pid)[1])
        growth = (peak - rss0) / 1024
        base, art_mbs, demo_mbs = (statistics.median(v) for v in (bases, arts, demos))
        admin.post(f"worker/jobs/{job['id']}/finish", json={"worker_id": wid,
                                                           "status": "succeeded"})
        print(f"upload of {args.mb} MB (SQLite + local blob store, {os.cpu_count()} cores), "
              f"median of {args.repeats} interleaved runs after a warm-up")
        print(f"  disk baseline (hash + write + fsync):   {base:8.1f} MB/s")
        print(f"  artifact upload (stored, 201):          {art_mbs:8.1f} MB/s  "
              f"ratio {art_mbs / base:.2f}")
        print(f"  POST /demos (streamed, refused 422):    {demo_mbs:8.1f} MB/s  "
              f"ratio {demo_mbs / base:.2f}")
        print(f"  server peak RSS growth:                 {growth:8.1f} MB "
              f"(RSS before {rss0 / 1024:.0f} MB)")
    finally:
        server.stop()
        if not args.dir:
            shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
