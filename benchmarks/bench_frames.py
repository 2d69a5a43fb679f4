"""Frame scrubbing latency: FrameStore random access vs OpenCV seek-and-decode (baseline).

    python benchmarks/bench_frames.py [--n 300] [--server URL --token T --demo ID]

Both are measured in the same run on the same 720p clip (the shared dancer scaled onto a
1280x720 canvas, mp4v). With --server, also GET /api/v1/demos/{ID}/frames/{i} over HTTP.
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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--server")
    ap.add_argument("--token")
    ap.add_argument("--demo", type=int)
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
        if args.server:
            import httpx

            with httpx.Client(base_url=args.server.rstrip("/") + "/api/v1",
                              headers={"Authorization": f"Bearer {args.token}"}) as client:
                info = client.get(f"demos/{args.demo}").raise_for_status().json()
                m = int(info["frame_count"])
                for width in (None, 640):
                    ts = []
                    for i in rng.integers(0, m, args.n):
                        params = {"width": width} if width else {}
                        t = time.perf_counter()
                        client.get(f"demos/{args.demo}/frames/{int(i)}",
                                   params=params).raise_for_status()
                        ts.append(time.perf_counter() - t)
                    results[f"HTTP route width={width}"] = ts
        base = np.percentile(results["baseline: cv2 seek+decode+encode"], 95)
        for name, ts in results.items():
            print(f"{name:36s} {pct(ts)}  p95 speed-up vs baseline "
                  f"{base / np.percentile(ts, 95):5.1f}x")


if __name__ == "__main__":
    main()
