"""Frame scrubbing latency: FrameStore random access vs OpenCV seek-and-decode (baseline).

    python benchmarks/bench_frames.py [--n 300] [--no-http]

Both are measured in the same run on the same 720p clip (the shared dancer scaled onto a
1280x720 canvas, mp4v). Unless --no-http, a real `studio serve` is started on a free port
(temporary data dir, SQLite, no worker), the clip is uploaded with POST /demos and
GET /api/v1/demos/{id}/frames/{i} is timed over HTTP (one keep-alive client).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.media import dancer, make_720p  # noqa: E402
from skills.video import FrameStore, encode_jpeg  # noqa: E402


def pct(xs: list[float]) -> str:
    a = np.asarray(xs) * 1000
    return f"p50 {np.percentile(a, 50):6.2f} ms  p95 {np.percentile(a, 95):6.2f} ms  " \
           f"p99 {np.percentile(a, 99):6.2f} ms"


def http_route(clip: Path, data_dir: Path, n: int, rng: np.random.Generator
               ) -> dict[str, list[float]]:
    """Start a real server, upload ``clip``, time the frame route."""
    import os
    import socket
    import subprocess

    import httpx

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "STUDIO_DATA_DIR": str(data_dir), "PYTHONPATH": str(root)}
    env.pop("STUDIO_DATABASE_URL", None)
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--port", str(port),
                             "--workers", "0", "--no-viewer", "--log-level", "warning"],
                            env=env, cwd=root)
    out: dict[str, list[float]] = {}
    try:
        url = f"http://127.0.0.1:{port}/api/v1"
        for _ in range(600):
            try:
                if httpx.get(url + "/health", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        token = (data_dir / "admin-token").read_text().strip()
        with httpx.Client(base_url=url + "/", timeout=60,
                          headers={"Authorization": f"Bearer {token}"}) as client:
            with open(clip, "rb") as fh:
                t = time.perf_counter()
                demo = client.post("demos", files={"file": (clip.name, fh, "video/mp4")},
                                   data={"name": "bench"}).raise_for_status().json()
                print(f"upload (probe + frame cache) {time.perf_counter() - t:.2f} s")
            m = int(demo["frame_count"])
            client.get(f"demos/{demo['id']}/frames/0").raise_for_status()  # warm
            for width in (None, 640):
                ts = []
                for i in rng.integers(0, m, n):
                    params = {"width": width} if width else {}
                    t = time.perf_counter()
                    client.get(f"demos/{demo['id']}/frames/{int(i)}",
                               params=params).raise_for_status()
                    ts.append(time.perf_counter() - t)
                out[f"HTTP route width={width}"] = ts
    finally:
        proc.terminate()
        proc.wait(15)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--no-http", action="store_true")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        clip = make_720p(Path(tmp) / "clip720.mp4")
        t0 = time.perf_counter()
        store = FrameStore.build(clip, Path(tmp) / "store")
        build_s = time.perf_counter() - t0
        n = store.frame_count
        idx = rng.integers(0, n, args.n)
        print(f"clip: {n} frames 1280x720; store built in {build_s:.2f} s "
              f"({n / build_s:.0f} frames/s), {store.offsets[-1] / n / 1024:.0f} KiB/frame")
        results = {}
        for width in (None, 640):
            ts = []
            for i in idx:
                t = time.perf_counter()
                store.jpeg(int(i), width=width)
                ts.append(time.perf_counter() - t)
            results[f"store width={width}"] = ts
        cold = FrameStore(store.dir)  # scaled frames not cached yet: every request decodes
        ts = []
        for i in rng.permutation(n):
            t = time.perf_counter()
            cold.jpeg(int(i), width=640)
            ts.append(time.perf_counter() - t)
        results["store width=640, cold (each frame once)"] = ts
        cap = cv2.VideoCapture(str(clip), cv2.CAP_FFMPEG)
        ts = []
        for i in idx:
            t = time.perf_counter()
            cap.set(cv2.CAP_PROP_POS_FRAMES, int(i))
            ok, frame = cap.read()
            encode_jpeg(frame)
            ts.append(time.perf_counter() - t)
        cap.release()
        results["baseline: cv2 seek+decode+encode"] = ts
        h264 = dancer()
        cap = cv2.VideoCapture(str(h264), cv2.CAP_FFMPEG)
        m = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        ts = []
        for i in rng.integers(0, m, args.n):
            t = time.perf_counter()
            cap.set(cv2.CAP_PROP_POS_FRAMES, int(i))
            ok, frame = cap.read()
            encode_jpeg(frame)
            ts.append(time.perf_counter() - t)
        cap.release()
        results["(cv2 seek on the H.264 600x600 dancer)"] = ts
        if not args.no_http:
            results.update(http_route(clip, Path(tmp) / "studio", args.n, rng))
        base = np.percentile(results["baseline: cv2 seek+decode+encode"], 95)
        for name, ts in results.items():
            print(f"{name:40s} {pct(ts)}  p95 speed-up vs baseline "
                  f"{base / np.percentile(ts, 95):5.1f}x")


if __name__ == "__main__":
    main()
