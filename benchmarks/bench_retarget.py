"""Retargeting speed (frames/s) per robot, against real time (the clip's own fps) as baseline,
plus the quality figures, on the shared BallPlay-M clips (human mocap -> robot) and on the
video engineer's dancer keypoints when a track file is given.

Run: .venv/bin/python benchmarks/bench_retarget.py [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from skills.importers.ballplay import (  # noqa: E402
    hand_ball_gap,
    hand_overrides,
    keypoints_from_clip,
    load_tensor,
)
from skills.kinematics import motion_from_qpos, robot_model  # noqa: E402
from skills.retarget import solve  # noqa: E402
from skills.robots import get_robot, list_robots  # noqa: E402

CLIPS = ["001_007pickle_pick_000.pt", "031_015pickle_layup_001_001.pt"]


def main() -> None:
    ap = argparse.ArgumentParser()
    default = os.environ.get("STUDIO_SHARED_DATA",
                             str(Path(__file__).resolve().parents[2] / "shared" / "data"))
    ap.add_argument("--data", default=default)
    args = ap.parse_args()
    robots = [r["name"] for r in list_robots() if r["available"] and r["name"] != "humanoid_racket"]
    print(f"{'clip':34s} {'robot':9s} {'frames':>6s} {'frames/s':>9s} {'x realtime':>10s} "
          f"{'kp err mean/max m':>17s} {'limit viol':>10s} {'pen mm':>6s} {'skate mm/f':>10s} "
          f"{'hand-ball gap m':>15s}")
    for clip in CLIPS:
        arr = load_tensor(Path(args.data) / "ballplay" / clip)
        track = keypoints_from_clip(arr, 60.0)
        ov = hand_overrides(track, arr[:, 324:327], arr[:, 336])
        for name in robots:
            robot = get_robot(name)
            solve(track, robot, overrides=ov)  # warm caches (model compile)
            t0 = time.perf_counter()
            s = solve(track, robot, overrides=ov)
            wall = time.perf_counter() - t0
            model = robot_model(robot)
            jq = model.jnt_qposadr[[model.joint(n).id for n in robot.joint_names]]
            m = motion_from_qpos(robot, 60.0, s.qpos[:, :3], s.qpos[:, 3:7], s.qpos[:, jq],
                                 object_pos=s.transform(arr[:, 324:327]))
            gap = hand_ball_gap(robot, m, 0.12 * s.scale)
            on = arr[:, 336] > 0.5
            r = s.report
            fps = track.num_frames / wall
            print(f"{clip:34s} {name:9s} {track.num_frames:6d} {fps:9.0f} {fps / 60.0:10.1f} "
                  f"{r['mean_keypoint_error_m']:8.3f}/{r['max_keypoint_error_m']:.3f} "
                  f"{r['joint_limit_violations']:10d} {r['foot_penetration_max_mm']:6.2f} "
                  f"{r['foot_skating_mm_per_frame']:10.2f} {abs(gap[on]).mean():15.3f}")


if __name__ == "__main__":
    main()
