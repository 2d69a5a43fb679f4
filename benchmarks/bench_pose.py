"""Reconstruction throughput: MediaPipe alone (baseline) vs our pose stage vs the whole job.

    python benchmarks/bench_pose.py [--robot humanoid] [--loops 2]

All three on the same 720p clip (the shared dancer scaled onto 1280x720, 20 fps), in one run:
- baseline: BlazePose (full model, video mode) on frames already decoded into memory;
- pose stage: ``reconstruct_track`` from the file (probe, decode, BlazePose, cleaning);
- whole: pose stage + ``skills.retarget.retarget`` onto ``--robot`` (when available).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.media import make_720p  # noqa: E402
from skills.pose import reconstruct_track  # noqa: E402
from skills.robots import get_robot  # noqa: E402


def mediapipe_alone(clip: Path) -> tuple[int, float]:
    import mediapipe as mp

    cap = cv2.VideoCapture(str(clip))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(f, cv2.COLOR_BGR2RGB))
    cap.release()
    with mp.solutions.pose.Pose(static_image_mode=False, model_complexity=1,
                                smooth_landmarks=True) as pose:
        t = time.perf_counter()
        for f in frames:
            pose.process(f)
        return len(frames), time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--robot", default="humanoid")
    ap.add_argument("--loops", type=int, default=2)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        clip = make_720p(Path(tmp) / "clip720.mp4", loops=args.loops)
        n, dt = mediapipe_alone(clip)
        base = n / dt
        print(f"baseline  MediaPipe alone (decoded frames in RAM): {base:6.1f} frames/s "
              f"({n} frames 1280x720)")
        t = time.perf_counter()
        track, quality = reconstruct_track(clip)
        pose_s = time.perf_counter() - t
        fps = n / pose_s
        print(f"pose stage reconstruct_track from the file:        {fps:6.1f} frames/s "
              f"ratio {fps / base:.2f} (detected {quality['detected_fraction']:.0%})")
        try:
            from skills.retarget import retarget
        except ImportError as exc:
            print(f"whole reconstruction: skipped ({exc})")
            return
        robot = get_robot(args.robot)
        t = time.perf_counter()
        retarget(track, robot)
        rt_s = time.perf_counter() - t
        whole = n / (pose_s + rt_s)
        print(f"whole     pose + retarget onto {args.robot:9s}:       {whole:6.1f} frames/s "
              f"ratio {whole / base:.2f} (retarget alone {n / rt_s:.1f} frames/s)")


if __name__ == "__main__":
    main()
