"""Environment speed: env-steps/s of the full task against physics alone, same backend, same run.

For each robot and number of envs, the same MujocoBackend is stepped (a) alone with fixed PD
targets (physics-only baseline: rollout thread pool + state/sensor copies) and (b) through the
whole TaskEnv.step (actions -> PD targets, physics, observations, rewards, terminations, resets,
chaining, goal sampling). The ratio (b)/(a) is the task's overhead; target >= 0.7.
One env-step = one policy step (decimation 4 physics steps of 5 ms).

    python benchmarks/bench_env.py [--robots humanoid g1] [--envs 16 64 256] [--seconds 5]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def demo_skill(robot_name: str):
    """A 3 s arm swing (MuJoCo kinematics) with its window around the swing's middle."""
    import numpy as np

    from skills.kinematics import motion_from_qpos
    from skills.robots import get_robot
    from skills.skill import build_skill

    robot = get_robot(robot_name)
    fps, T = 50.0, 150
    t = np.arange(T) / fps
    jp = np.tile(robot.default_joint_pos, (T, 1)).astype(np.float64)
    for i, name in enumerate(robot.joint_names):
        if "right" in name and "shoulder" in name and "pitch" in name:
            jp[:, i] += 0.8 * np.sin(2 * np.pi * t / 3.0)
        if "elbow" in name:
            jp[:, i] += 0.3 * np.sin(2 * np.pi * t / 1.5)
    root_pos = np.tile([0.0, 0.0, robot.default_root_height], (T, 1))
    root_quat = np.tile([1.0, 0.0, 0.0, 0.0], (T, 1))
    motion = motion_from_qpos(robot, fps, root_pos, root_quat, jp)
    skill = build_skill("bench-swing", robot, motion,
                        {"link": "right_hand", "contact_frame": 75, "window": [70, 80]})
    return robot, skill, motion


def measure(robot, skill, motion, n: int, seconds: float, nthread: int) -> dict:
    import numpy as np
    import torch

    from skills.env.config import EnvConfig
    from skills.env.task import TaskEnv

    env = TaskEnv(robot, [skill], [motion], EnvConfig(num_envs=n, seed=0, nthread=nthread))
    gen = torch.Generator().manual_seed(0)
    actions = [0.3 * torch.randn(n, env.num_actions, generator=gen) for _ in range(8)]
    targets = np.tile(robot.default_joint_pos, (n, 1))

    def run(fn) -> float:
        for i in range(5):
            fn(i)
        steps, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            fn(steps)
            steps += 1
        return steps * n / (time.perf_counter() - t0)

    rates = {"physics": [], "task": []}
    for _ in range(2):  # interleave to share whatever the machine's load is
        rates["physics"].append(run(lambda i: env.backend.step(targets)))
        rates["task"].append(run(lambda i: env.step(actions[i % 8])))
    env.close()
    phys, task = max(rates["physics"]), max(rates["task"])
    return {"robot": robot.name, "num_envs": n, "physics_steps_per_s": phys,
            "task_steps_per_s": task, "ratio": task / phys}


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--robots", nargs="+", default=["humanoid", "g1"])
    p.add_argument("--envs", nargs="+", type=int, default=[16, 64, 256])
    p.add_argument("--seconds", type=float, default=4.0)
    p.add_argument("--nthread", type=int, default=0)
    p.add_argument("--json", default=None)
    args = p.parse_args()

    import torch

    torch.set_num_threads(1)  # as in training: the physics pool owns the cores
    rows = []
    for name in args.robots:
        robot, skill, motion = demo_skill(name)
        for n in args.envs:
            r = measure(robot, skill, motion, n, args.seconds, args.nthread)
            rows.append(r)
            print(f"{r['robot']:10s} {n:4d} envs  physics {r['physics_steps_per_s']:8.0f}/s  "
                  f"task {r['task_steps_per_s']:8.0f}/s  ratio {r['ratio']:.2f}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
