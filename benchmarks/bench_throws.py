"""Hit rate of a trained library against thrown balls (``skills.throws``): N random throws at
a speed range, aimed into the skills' goal regions (their closest approach lies inside the
region), the planner choosing and timing the skill from a 240 Hz tracker with 3 mm noise,
10 ms latency and 2 % dropouts. The baseline in the same run is the same throws with the
tracker perfect (no noise, latency or dropouts): what the estimation costs.

    .venv/bin/python benchmarks/bench_throws.py --checkpoint benchmarks/out/forehand-residual.pt \\
        --throws 200 --speed 3 6 [--speed2 6 9] [--bounce]

The checkpoint's skills are the bundled examples of the same name (``bench_learning.py``
trains them); results go to benchmarks/results/throws-<commit>.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def run(ckpt: Path, throws: int, speed: tuple[float, float], bounce: bool, num_envs: int,
        perfect: bool, seed: int) -> dict:
    from skills.env.task import TaskEnv
    from skills.examples.library import get_example
    from skills.planner.ballistics import calibrated
    from skills.robots import get_robot
    from skills.skill import Skill
    from skills.throws import BALL, ThrowConfig, TrackerConfig, draw_launches, run_throws, summarize
    from skills.train.checkpoint import load_policy

    policy, env_cfg = load_policy(ckpt)
    skills = [Skill.from_dict(d) for d in policy.meta["skills"]]
    motions = [get_example(s.name).motion() for s in skills]
    env_cfg.num_envs, env_cfg.seed, env_cfg.compile = num_envs, seed, False
    env_cfg.scene_object, env_cfg.link_contacts = dict(BALL), True
    env_cfg.randomization.disable()
    env = TaskEnv(get_robot(skills[0].robot), skills, motions, env_cfg)
    tracker = TrackerConfig(noise_m=0.0, latency_s=0.0, dropout=0.0) if perfect else \
        TrackerConfig()
    cfg = ThrowConfig(throws=throws, speed=speed, bounce=bounce, num_envs=num_envs,
                      tracker=tracker, seed=seed)
    launches = draw_launches(cfg, skills, calibrated(cfg.ball, env.cfg.sim_dt),
                             np.random.default_rng(seed))
    t0 = time.perf_counter()
    out = run_throws(env, policy, skills, cfg, launches)
    wall = time.perf_counter() - t0
    env.close()
    rep = summarize(out, skills)
    rep["wall_s"] = wall
    rep["speed"] = list(speed)
    rep["bounce"] = bounce
    rep["perfect_tracker"] = perfect
    return rep


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--throws", type=int, default=200)
    ap.add_argument("--speed", type=float, nargs=2, default=[3.0, 6.0])
    ap.add_argument("--speed2", type=float, nargs=2, default=None,
                    help="a second speed range, reported too")
    ap.add_argument("--bounce", action="store_true")
    ap.add_argument("--num-envs", type=int, default=32)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args()
    ckpt = Path(args.checkpoint)
    ranges = [tuple(args.speed)] + ([tuple(args.speed2)] if args.speed2 else [])
    rows = []
    for speed in ranges:
        for perfect in (False, True):
            rep = run(ckpt, args.throws, speed, args.bounce, args.num_envs, perfect, args.seed)
            rows.append(rep)
            print(f"speed {speed} {'perfect' if perfect else 'tracked'}: hit rate "
                  f"{rep['hit_rate']:.3f}, misses {rep['misses']}, contact error "
                  f"{rep['contact_error_mean_m']}, {rep['wall_s']:.0f} s", flush=True)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True, cwd=ROOT).stdout.strip()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = f"throws-{ckpt.stem}-{commit}{'-bounce' if args.bounce else ''}.json"
    (out / name).write_text(json.dumps({"commit": commit, "checkpoint": ckpt.name,
                                        "rows": rows}, indent=1))
    print(json.dumps([{k: r[k] for k in ("speed", "perfect_tracker", "hit_rate", "sr",
                                         "misses", "contact_error_mean_m")} for r in rows],
                     indent=1))


if __name__ == "__main__":
    main()
