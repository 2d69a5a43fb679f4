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
    ap.add_argument("--repeats", type=int, default=3,
                    help="alternate the measurements this many times; report the best of each")
    args = ap.parse_args()
    try:
        from skills.retarget import retarget
    except ImportError as exc:
        retarget = None
        print(f"whole reconstruction: skipped ({exc})")
    robot = get_robot(args.robot) if retarget is not None else None
    best = {"base": 0.0, "pose": 0.0, "whole": 0.0}
    with tempfile.TemporaryDirectory() as tmp:
        clip = make_720p(Path(tmp) / "clip720.mp4", loops=args.loops)
        for _ in range(args.repeats):
            n, dt = mediapipe_alone(clip)
            best["base"] = max(best["base"], n / dt)
            t = time.perf_counter()
            track, quality = reconstruct_track(clip)
            pose_s = time.perf_counter() - t
            best["pose"] = max(best["pose"], n / pose_s)
            if retarget is not None:
                t = time.perf_counter()
                retarget(track, robot)
                best["whole"] = max(best["whole"], n / (pose_s + time.perf_counter() - t))
    base = best["base"]
    print(f"clip: {n} frames 1280x720, best of {args.repeats}")
    print(f"baseline   MediaPipe alone (decoded frames in RAM): {base:6.1f} frames/s")
    print(f"pose stage reconstruct_track from the file:         {best['pose']:6.1f} frames/s "
          f"ratio {best['pose'] / base:.2f} (detected {quality['detected_fraction']:.0%})")
    if retarget is not None:
        print(f"whole      pose + retarget onto {args.robot}:"
              f"{'':{max(1, 19 - len(args.robot))}}{best['whole']:6.1f} frames/s "
              f"ratio {best['whole'] / base:.2f}")


if __name__ == "__main__":
    main()
