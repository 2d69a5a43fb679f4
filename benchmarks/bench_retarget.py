"""Retargeting speed (frames/s) per robot, against real time (the clip's own fps) as baseline,
plus the quality figures, on the shared BallPlay-M clips (human mocap -> robot).

Each clip x robot is solved twice in the same run: "before" without the ball in the IK (hand
targets beside the ball only, the retargeter before hand-ball contact), "after" with it (the
ball as a mocap geom: collision-avoidance limit plus the hand-on-surface contact task), so the
cost of the contact handling is measured on the same machine under the same load. frames/s is
the best of ``--repeat`` timed solves after a warm-up, before and after interleaved. The
quality columns are the "after" solve's; the hand-ball columns give mean |gap| of the touching
hands on contact frames / worst penetration of any hand on any frame, both measured on the
finished motion (MuJoCo distances).

Run: .venv/bin/python benchmarks/bench_retarget.py [--data ../shared/data] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from skills.importers.ballplay import (  # noqa: E402
    BALL_RADIUS,
    gap_figures,
    hand_ball_gaps,
    hand_overrides,
    keypoints_from_clip,
    load_tensor,
    touching_hands,
)
from skills.kinematics import motion_from_qpos, robot_model  # noqa: E402
from skills.retarget import BallContact, Solved, solve  # noqa: E402
from skills.robots import get_robot, list_robots  # noqa: E402
from skills.robots.base import Robot  # noqa: E402

CLIPS = ["001_007pickle_pick_000.pt", "031_015pickle_layup_001_001.pt"]
FPS = 60.0


def timed_pair(repeat: int, *runs: dict) -> list[tuple[Solved, float]]:
    """Each run's solve (``solve(**run)``) and its best wall time over ``repeat`` timings,
    interleaved so that before and after see the same machine load (one warm-up each)."""
    out = [(solve(**run), float("inf")) for run in runs]
    for _ in range(repeat):
        for i, run in enumerate(runs):
            t0 = time.perf_counter()
            solved = solve(**run)
            out[i] = (solved, min(out[i][1], time.perf_counter() - t0))
    return out


def ball_figures(robot: Robot, s: Solved, ball, touching) -> dict[str, float]:
    """Hand-ball gap figures of a solve, measured on the motion it becomes."""
    model = robot_model(robot)
    jq = model.jnt_qposadr[[model.joint(n).id for n in robot.joint_names]]
    m = motion_from_qpos(robot, FPS, s.qpos[:, :3], s.qpos[:, 3:7], s.qpos[:, jq],
                         object_pos=s.transform(ball))
    return gap_figures(hand_ball_gaps(robot, m, BALL_RADIUS * s.scale), touching)


def main() -> None:
    ap = argparse.ArgumentParser()
    default = os.environ.get("STUDIO_SHARED_DATA",
                             str(Path(__file__).resolve().parents[2] / "shared" / "data"))
    ap.add_argument("--data", default=default)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    robots = [r["name"] for r in list_robots() if r["available"] and r["name"] != "humanoid_racket"]
    print(f"{'clip':32s} {'robot':8s} {'frames':>6s} {'f/s before':>10s} {'f/s after':>9s} "
          f"{'x realtime':>10s} {'kp err mean/max m':>17s} {'limit viol':>10s} {'pen mm':>6s} "
          f"{'skate mm/f':>10s} {'gap/pen mm before':>17s} {'gap/pen mm after':>16s}")
    for clip in CLIPS:
        arr = load_tensor(Path(args.data) / "ballplay" / clip)
        track = keypoints_from_clip(arr, FPS)
        ball = arr[:, 324:327]
        touching = touching_hands(track, ball, arr[:, 336])
        ov = hand_overrides(track, ball, touching)
        contact = BallContact(centre=ball, radius=BALL_RADIUS, touching=touching)
        for name in robots:
            robot = get_robot(name)
            base = {"track": track, "robot": robot, "overrides": ov}
            (s0, wall0), (s1, wall1) = timed_pair(args.repeat, base, {**base, "ball": contact})
            g0, g1 = (ball_figures(robot, s, ball, touching) for s in (s0, s1))
            r = s1.report
            fps0, fps1 = track.num_frames / wall0, track.num_frames / wall1
            gaps = [f"{g['hand_ball_gap_contact_mean_m'] * 1000:.1f}/"
                    f"{g['hand_ball_penetration_max_m'] * 1000:.1f}" for g in (g0, g1)]
            print(f"{clip[:32]:32s} {name:8s} {track.num_frames:6d} {fps0:10.0f} {fps1:9.0f} "
                  f"{fps1 / FPS:10.1f} "
                  f"{r['mean_keypoint_error_m']:8.3f}/{r['max_keypoint_error_m']:.3f} "
                  f"{r['joint_limit_violations']:10d} {r['foot_penetration_max_mm']:6.2f} "
                  f"{r['foot_skating_mm_per_frame']:10.2f} {gaps[0]:>17s} {gaps[1]:>16s}",
                  flush=True)


if __name__ == "__main__":
    main()
