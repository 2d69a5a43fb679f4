"""Environment speed: env-steps/s of the full task against physics alone, same backend, same run.

For each robot and number of envs: (b) the whole TaskEnv.step with random actions (actions ->
PD targets, physics, observations, rewards, terminations, resets, chaining, goal sampling), and
(a) physics alone on the same backend doing the same physics work: the states and PD targets
of a recorded task run of the same length are replayed through MujocoBackend.step (rollout
thread pool + state/sensor copies, nothing else). The ratio (b)/(a) is the share of the
physics rate that the task keeps; target >= 0.7. (a) and (b) alternate ``--repeats`` times;
the rates reported are the best of each, the ratio the median of the adjacent pairs' ratios.
Both run under ``torch.inference_mode``, as the training loop (skills.train.runner) steps the
env.
One env-step = one policy step (decimation 4 physics steps of 5 ms).

    python benchmarks/bench_env.py [--robots humanoid g1] [--envs 16 64 256] [--steps 200]
                                   [--compile] [--baseline COMMIT [--rounds 2]]

``--baseline COMMIT`` also measures that commit, from a git worktree of it, in the same run:
the two versions' measurements alternate (``--rounds`` each, in separate processes), and each
configuration (eager, and compiled with ``--compile``) reports the best task rate of each,
their ratio, and each version's ratio to physics alone.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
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


def example_skill(name: str):
    """A bundled example (e.g. ``example-ball-pickup``: the scene then has its ball)."""
    from skills.examples.library import get_example
    from skills.robots import get_robot

    ex = get_example(name)
    motion = ex.motion()
    return get_robot(ex.robot), ex.skill(motion), motion


def measure(robot, skill, motion, n: int, steps: int, nthread: int,
            compile: bool = False, solver: tuple[int, int] | None = None,
            repeats: int = 5, reward_mode: str = "additive") -> dict:
    import torch

    with torch.inference_mode():  # as the training loop steps the env
        return _measure(robot, skill, motion, n, steps, nthread, compile, solver, repeats,
                        reward_mode)


def _measure(robot, skill, motion, n: int, steps: int, nthread: int, compile: bool,
             solver: tuple[int, int] | None, repeats: int, reward_mode: str) -> dict:
    import numpy as np
    import torch

    from skills.env.config import EnvConfig, with_object
    from skills.env.task import TaskEnv

    cfg = EnvConfig(num_envs=n, seed=0, nthread=nthread, compile=compile)
    if skill.object.kind != "none":  # the object's terms, as a train job declares them
        with_object(cfg, reward_mode)
    if solver is not None:
        cfg.solver_iterations, cfg.solver_ls_iterations = solver
    env = TaskEnv(robot, [skill], [motion], cfg)
    gen = torch.Generator().manual_seed(0)
    actions = [0.3 * torch.randn(n, env.num_actions, generator=gen) for _ in range(8)]
    b = env.backend
    for i in range(10):
        env.step(actions[i % 8])

    # record the physics work of a task run: the state before each step and its PD targets
    recorded: list[tuple[np.ndarray, np.ndarray, np.ndarray | None]] = []
    step = b.step

    def recording_step(targets, root_pose=None):
        recorded.append((b.state.copy(), targets.copy(),
                         None if root_pose is None else root_pose.copy()))
        step(targets, root_pose)

    b.step = recording_step
    for i in range(steps):
        env.step(actions[i % 8])
    b.step = step

    def physics() -> float:
        t0 = time.perf_counter()
        for state, targets, root_pose in recorded:
            np.copyto(b.state, state)
            b.step(targets, root_pose)
        return steps * n / (time.perf_counter() - t0)

    def task() -> float:
        t0 = time.perf_counter()
        for i in range(steps):
            env.step(actions[i % 8])
        return steps * n / (time.perf_counter() - t0)

    rates = {"physics": [], "task": []}
    for _ in range(repeats):  # interleaved, so both see the same machine load
        rates["physics"].append(physics())
        rates["task"].append(task())
    env.close()
    phys, tsk = max(rates["physics"]), max(rates["task"])
    # the ratio of each adjacent (physics, task) pair, which saw the same machine speed; the
    # median of those is the figure (this machine's speed drifts by up to 2x over seconds,
    # so the two best-ofs can come from different moments)
    paired = sorted(t / p for p, t in zip(rates["physics"], rates["task"], strict=True))
    return {"robot": robot.name, "skill": skill.name, "object": skill.object.kind,
            "num_envs": n, "physics_steps_per_s": phys,
            "task_steps_per_s": tsk, "ratio": statistics.median(paired),
            "ratio_of_bests": tsk / phys, "pair_ratios": paired}


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--robots", nargs="+", default=["humanoid", "g1"])
    p.add_argument("--envs", nargs="+", type=int, default=[16, 64, 256])
    p.add_argument("--steps", type=int, default=200, help="policy steps per measurement")
    p.add_argument("--nthread", type=int, default=0)
    p.add_argument("--json", default=None)
    p.add_argument("--repeats", type=int, default=5,
                   help="interleaved physics/task measurements (rates: the best of each; "
                        "ratio: the median of the pairs' ratios)")
    p.add_argument("--solver", type=int, nargs=2, default=None, metavar=("ITER", "LS_ITER"),
                   help="constraint-solver caps (EnvConfig.solver_iterations/_ls_iterations; "
                        "0 0 = the robot model's own, MuJoCo's 100 / 50)")
    p.add_argument("--compile", action="store_true",
                   help="also measure the task with EnvConfig.compile (torch.compile)")
    p.add_argument("--baseline", default=None, metavar="COMMIT",
                   help="compare the eager task with this commit's (a git worktree of it)")
    p.add_argument("--rounds", type=int, default=2,
                   help="with --baseline: alternating runs of each version")
    p.add_argument("--example", default=None, metavar="NAME",
                   help="a bundled example skill instead of the arm swing (its robot; e.g. "
                        "example-ball-pickup: the scene with its ball, physics alone too)")
    p.add_argument("--reward-mode", default="additive", choices=["additive", "hoi"],
                   help="with an object skill: the reward mode")
    args = p.parse_args()
    if args.baseline:
        return compare(args)

    import torch

    torch.set_num_threads(1)  # as in training: the physics pool owns the cores
    rows = []
    for name in ([None] if args.example else args.robots):
        robot, skill, motion = example_skill(args.example) if args.example else demo_skill(name)
        for n in args.envs:
            for compiled in ((False, True) if args.compile else (False,)):
                r = measure(robot, skill, motion, n, args.steps, args.nthread, compiled,
                            args.solver, args.repeats, args.reward_mode)
                r["compile"] = compiled
                rows.append(r)
                print(f"{r['robot']:10s} {n:4d} envs{' compiled' if compiled else ''}  physics "
                      f"{r['physics_steps_per_s']:8.0f}/s  task {r['task_steps_per_s']:8.0f}/s  "
                      f"ratio {r['ratio']:.2f}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


def _run_version(root: Path, args: argparse.Namespace, out: Path) -> list[dict]:
    """This script of the tree at ``root``, in its own process."""
    cmd = [sys.executable, str(root / "benchmarks" / "bench_env.py"), "--robots", *args.robots,
           "--envs", *map(str, args.envs), "--steps", str(args.steps), "--repeats",
           str(args.repeats), "--nthread", str(args.nthread), "--json", str(out)]
    if args.solver:
        cmd += ["--solver", *map(str, args.solver)]
    if args.compile:
        cmd.append("--compile")
    env = {**os.environ, "PYTHONPATH": str(root)}
    subprocess.run(cmd, cwd=root, env=env, check=True, stdout=subprocess.DEVNULL)
    return json.loads(out.read_text())


def compare(args: argparse.Namespace) -> int:
    """Env-steps/s of this tree and of ``args.baseline``, alternating, in one run."""
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "baseline"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(base),
                        args.baseline], check=True, capture_output=True)
        try:
            runs: dict[str, list[list[dict]]] = {"current": [], "baseline": []}
            for r in range(args.rounds):
                order = ("current", "baseline") if r % 2 == 0 else ("baseline", "current")
                for side in order:
                    root = ROOT if side == "current" else base
                    runs[side].append(_run_version(root, args, Path(tmp) / f"{side}{r}.json"))
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)],
                           check=False, capture_output=True)
    rows = []
    for i, row in enumerate(runs["current"][0]):
        kind = "compiled" if row.get("compile") else "eager"
        cur = [run[i] for run in runs["current"]]
        old = [run[i] for run in runs["baseline"]]
        best = max(r["task_steps_per_s"] for r in cur)
        best_old = max(r["task_steps_per_s"] for r in old)
        # each version's task/physics ratio (the median of its runs' paired ratios)
        ratio = statistics.median(r["ratio"] for r in cur)
        ratio_old = statistics.median(r["ratio"] for r in old)
        rows.append({"robot": row["robot"], "num_envs": row["num_envs"], "kind": kind,
                     "task_steps_per_s": best, "baseline_task_steps_per_s": best_old,
                     "ratio_to_baseline": best / best_old, "ratio_to_physics": ratio,
                     "baseline_ratio_to_physics": ratio_old, "baseline": args.baseline,
                     "physics_steps_per_s": max(r["physics_steps_per_s"] for r in cur + old)})
        print(f"{row['robot']:10s} {row['num_envs']:4d} envs {kind:8s} this tree {best:8.0f}/s "
              f"(x{ratio:.2f} of physics)  {args.baseline[:10]} {best_old:8.0f}/s "
              f"(x{ratio_old:.2f})  ratio {best / best_old:.2f}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
