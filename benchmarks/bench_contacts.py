"""Planted feet and the plausibility check: retargeting quality before/after, and the speed of
reconstruction + check against MediaPipe alone.

Quality: the dancer video (MediaPipe pose, then retargeting) and every BallPlay-M clip (human
mocap, retargeted with the ball as ``skills.importers.ballplay`` does), onto the humanoid and
the G1 (when installed). Each is solved twice in the same process: "before" with
``RetargetConfig(contact_constraints=False)`` (the solver before planted feet: ankle-speed
stance lock, no self push-out), "after" with the defaults; both are measured against the same
detected contacts (``skills.contacts``) and checked for plausibility.

Speed: on the dancer video, MediaPipe alone (``detect_landmarks``) and the whole reconstruction
(landmarks, cleaning, retargeting, plausibility check) each timed ``--repeat`` times, best
taken, in the same run; the ratio of their frame rates is the figure (target >= 0.7).

``--balance``: "after" and the timed reconstruction with the balance pass
(``RetargetConfig(balance=True)``, the reconstruct job's ``"balance": true``).

Run: .venv/bin/python benchmarks/bench_contacts.py [--data ../shared/data] [--repeat 2]
[--balance]. Writes benchmarks/results/bench_contacts-<commit>[-balance].json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from skills.importers.ballplay import (  # noqa: E402
    BALL_RADIUS,
    hand_overrides,
    keypoints_from_clip,
    load_tensor,
    touching_hands,
)
from skills.kinematics import motion_from_qpos, robot_model  # noqa: E402
from skills.plausibility import check_motion  # noqa: E402
from skills.pose import PoseConfig, clean_track, detect_landmarks  # noqa: E402
from skills.retarget import BallContact, RetargetConfig, retarget, solve  # noqa: E402
from skills.robots import get_robot, list_robots  # noqa: E402

CLIPS = ["001_007pickle_pick_000.pt", "031_015pickle_layup_001_001.pt"]
FIGURES = {
    "foot_skating_planted_mm_per_frame": "skate planted mm/f",
    "foot_skating_mm_per_frame": "skate mm/f",
    "foot_penetration_max_mm": "pen mm",
    "both_feet_off_frames": "both off",
    "both_feet_off_frames_while_planted": "off planted",
    "self_penetration_max_mm": "self pen mm",
    "mean_keypoint_error_m": "kp err mean m",
    "max_keypoint_error_m": "kp err max m",
    "stance_agreement": "stance agree",
}


def _motion(robot, solved, fps: float):
    model = robot_model(robot)
    jq = model.jnt_qposadr[[model.joint(n).id for n in robot.joint_names]]
    q = solved.qpos
    return motion_from_qpos(robot, fps, q[:, :3], q[:, 3:7], q[:, jq])


def _row(name: str, robot, before, after, fps: float) -> dict:
    out = {"case": name, "robot": robot.name}
    for tag, solved in (("before", before), ("after", after)):
        rep = solved.report
        plaus = check_motion(robot, _motion(robot, solved, fps))
        out[tag] = {k: rep.get(k) for k in FIGURES}
        out[tag]["plausibility"] = {k: plaus[k] for k in ("verdict", "reasons", "root_help_max",
                                                          "foot_slip_max_mps")}
    return out


def _print(row: dict) -> None:
    cells = []
    for k, label in FIGURES.items():
        b, a = row["before"][k], row["after"][k]
        fmt = (lambda v: f"{v:.3f}") if "error" in k or "agree" in k else (lambda v: f"{v:.1f}")
        cells.append(f"{label} {fmt(b)}->{fmt(a)}")
    verdicts = "->".join(row[tag]["plausibility"]["verdict"] for tag in ("before", "after"))
    print(f"{row['case']:28s} {row['robot']:8s} " + " | ".join(cells) + f" | plausible {verdicts}",
          flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    default = os.environ.get("STUDIO_SHARED_DATA",
                             str(Path(__file__).resolve().parents[2] / "shared" / "data"))
    ap.add_argument("--data", default=default)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--balance", action="store_true",
                    help="retarget 'after' (and the timed reconstruction) with the balance pass")
    args = ap.parse_args()
    data = Path(args.data)
    robots = [get_robot(r["name"]) for r in list_robots()
              if r["available"] and r["name"] in ("humanoid", "g1")]
    before_cfg = RetargetConfig(contact_constraints=False)
    after_cfg = RetargetConfig(balance=args.balance)
    rows, speed = [], []
    video = data / "video" / "dancer_600x600_20fps.mp4"
    pose_cfg = PoseConfig()
    lm = detect_landmarks(video, pose_cfg)  # warm-up (model load)
    track = clean_track(lm, pose_cfg).track
    for robot in robots:
        before = solve(track, robot, before_cfg)
        after = solve(track, robot, after_cfg)
        rows.append(_row("dancer video", robot, before, after, track.fps))
        _print(rows[-1])
        mp, full = float("inf"), float("inf")
        for _ in range(args.repeat):  # interleaved: both see the same machine load
            t0 = time.perf_counter()
            lm = detect_landmarks(video, pose_cfg)
            mp = min(mp, time.perf_counter() - t0)
            t0 = time.perf_counter()
            lm = detect_landmarks(video, pose_cfg)
            tr = clean_track(lm, pose_cfg).track
            rt = retarget(tr, robot, after_cfg)
            check_motion(robot, rt.motion)
            full = min(full, time.perf_counter() - t0)
        n = lm.num_frames
        speed.append({"robot": robot.name, "frames": n, "mediapipe_fps": n / mp,
                      "reconstruct_and_check_fps": n / full, "ratio": mp / full})
        print(f"dancer {robot.name}: MediaPipe alone {n / mp:.1f} frames/s, reconstruction + "
              f"check {n / full:.1f} frames/s: ratio {mp / full:.2f}", flush=True)
    for clip in CLIPS:
        path = data / "ballplay" / clip
        if not path.is_file():
            print(f"skipping {clip}: not in {data / 'ballplay'}")
            continue
        arr = load_tensor(path)
        fps = 60.0
        tr = keypoints_from_clip(arr, fps)
        ball = arr[:, 324:327]
        touching = touching_hands(tr, ball, arr[:, 336])
        ov = hand_overrides(tr, ball, touching)
        contact = BallContact(centre=ball, radius=BALL_RADIUS, touching=touching)
        for robot in robots:
            kw = {"track": tr, "robot": robot, "overrides": ov, "ball": contact}
            rows.append(_row(clip[:28], robot, solve(config=before_cfg, **kw),
                             solve(config=after_cfg, **kw), fps))
            _print(rows[-1])
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True, cwd=Path(__file__).resolve().parents[1]).stdout.strip()
    tag = "-balance" if args.balance else ""
    out = Path(__file__).resolve().parent / "results" / f"bench_contacts-{commit}{tag}.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"commit": commit, "balance": args.balance, "quality": rows,
                               "speed": speed,
                               "cpus": os.cpu_count()}, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
