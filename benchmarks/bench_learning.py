"""Learning benchmark on the CPU: how far PPO gets within a wall-clock budget.

Tasks (the bundled examples): ``forehand`` = fixed-root racket strike (target: SR >= 0.8 and
mean target error < 5 cm within 15 min on 2 cores); ``kick`` = floating-base kick (target: the
robot survives on average >= 80 % of its motion within 60 min); ball skills with the ball
simulated: ``pickup`` (the bundled pickup), ``ballplay-pickup`` and ``ballplay-layup`` (the
shared BallPlay-M clips imported onto the humanoid; target: the pickup rule's success rate
>= 0.5 within 60 min), in the HOI reward mode by default. Training runs until the budget
is spent; the final policy is then evaluated deterministically (skills.evaluate) on targets
from the goal region. Writes metrics JSON and a PNG of the curves to --out.

    python benchmarks/bench_learning.py --task forehand --minutes 15 --out benchmarks/out
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TASKS = {
    "forehand": {"example": "example-forehand", "root": "fixed"},
    "kick": {"example": "example-kick", "root": "floating"},
    # ball skills (target: the pickup rule's success rate >= 0.5 within 60 min on 2 cores);
    # floating: a root that follows the reference exactly lifts the ball faster than the
    # palms' friction holds it (benchmarks/RESULTS-train.md, "The grip")
    "pickup": {"example": "example-ball-pickup", "root": "floating"},
    "ballplay-pickup": {"clip": "001_007pickle_pick_000.pt", "root": "floating",
                        "success": "pickup"},
    "ballplay-layup": {"clip": "031_015pickle_layup_001_001.pt", "root": "floating",
                       "success": "layup"},
}


def ballplay_skill(clip: str, success: str):
    """A BallPlay-M clip of the shared data imported onto the humanoid as a coach would:
    the importer's motion, its ball, and the window around the first hand-ball contact."""
    import os

    import numpy as np

    from skills.importers import import_motion_file
    from skills.robots import get_robot
    from skills.skill import build_skill

    data = Path(os.environ.get("STUDIO_SHARED_DATA", ROOT.parent / "shared" / "data"))
    motion = import_motion_file(data / "ballplay" / clip, "ballplay_pt", "humanoid").motion
    on = np.flatnonzero(motion.contact[:, 0] > 0.5)
    first = int(on[0]) if len(on) else motion.num_frames // 2
    half = max(2, int(round(0.1 * motion.fps)))
    window = [max(0, first - half), min(motion.num_frames - 1, first + half)]
    robot = get_robot("humanoid")
    obj = {**motion.meta["object"], "success": success}
    skill = build_skill(f"ballplay-{clip.split('_')[2]}", robot, motion,
                        {"link": "right_hand", "contact_frame": first, "window": window},
                        obj=obj)
    return robot, skill, motion


def survival(env, policy, episodes: int) -> float:
    """Mean fraction of the motion survived from frame 0 with the deterministic policy."""
    import torch

    k = 0
    length = int(env.ref.length[k])
    n = env.num_envs
    fractions = []
    for _ in range(max(1, episodes // n)):
        ids = torch.arange(n)
        skill = env.skills[k]
        pos = torch.as_tensor(skill.nominal.position, dtype=torch.float32).expand(n, 3)
        d = torch.as_tensor(skill.nominal.direction, dtype=torch.float32).expand(n, 3)
        env.set_goals(ids, k, pos, d, start_step=0)
        alive = torch.ones(n, dtype=torch.bool)
        survived = torch.zeros(n)
        obs = env.get_observations()
        for _ in range(length - 1):
            obs, _, dones, _ = env.step(policy(obs["actor"]))
            alive &= ~dones
            survived += alive.float()
        fractions.append(survived / (length - 1))
    return float(torch.cat(fractions).mean())


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--task", choices=sorted(TASKS), default="forehand")
    p.add_argument("--minutes", type=float, default=15.0)
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--action-mode", choices=["default", "residual"], default="residual")
    p.add_argument("--steps-per-env", type=int, default=24)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--init-std", type=float, default=1.0)
    p.add_argument("--hidden", type=int, nargs="+", default=None,
                   help="actor and critic hidden sizes (default: PPOConfig's)")
    p.add_argument("--residual-scale", type=float, default=None,
                   help="EnvConfig.residual_action_scale (rad per unit action)")
    p.add_argument("--compile", action="store_true", help="EnvConfig.compile (torch.compile)")
    p.add_argument("--desired-kl", type=float, default=None, help="PPOConfig.desired_kl")
    p.add_argument("--solver", type=int, nargs=2, default=None, metavar=("ITER", "LS_ITER"),
                   help="EnvConfig.solver_iterations / solver_ls_iterations")
    p.add_argument("--eval-episodes", type=int, default=128)
    p.add_argument("--reward-mode", choices=["additive", "hoi"], default="hoi",
                   help="object skills: the reward mode (EnvConfig via with_object)")
    p.add_argument("--root", choices=["fixed", "floating"], default=None,
                   help="override the task's root mode")
    p.add_argument("--tag", default="", help="suffix of the output file names")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "out"))
    args = p.parse_args()

    import torch

    from skills.env.config import EnvConfig, with_object
    from skills.evaluate import EvalConfig, evaluate
    from skills.examples.library import get_example
    from skills.robots import get_robot
    from skills.train.checkpoint import load_policy
    from skills.train.config import PPOConfig
    from skills.train.runner import Trainer

    task = TASKS[args.task]
    if "clip" in task:
        robot, skill, motion = ballplay_skill(task["clip"], task["success"])
    else:
        ex = get_example(task["example"])
        motion = ex.motion()
        skill = ex.skill(motion)
        robot = get_robot(ex.robot)
    cfg = EnvConfig(num_envs=args.num_envs, root=args.root or task["root"],
                    action_mode=args.action_mode, seed=args.seed, compile=args.compile)
    if skill.object.kind != "none":
        with_object(cfg, args.reward_mode)
    if args.residual_scale is not None:
        cfg.residual_action_scale = args.residual_scale
    if args.solver is not None:
        cfg.solver_iterations, cfg.solver_ls_iterations = args.solver
    ppo = PPOConfig(num_steps_per_env=args.steps_per_env, init_noise_std=args.init_std)
    if args.desired_kl is not None:
        ppo.desired_kl = args.desired_kl
    if args.hidden:
        ppo.actor_hidden_dims, ppo.critic_hidden_dims = list(args.hidden), list(args.hidden)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tag = f"{args.task}-{args.action_mode}{args.tag}"
    trainer = Trainer(robot, [skill], [motion], cfg, ppo)
    history: list[dict] = []
    t0 = time.perf_counter()
    budget = args.minutes * 60.0
    while time.perf_counter() - t0 < budget:
        m = trainer.iterate()
        m["wall_s"] = time.perf_counter() - t0
        m["iteration"] = trainer.iteration
        history.append(m)
        if trainer.iteration % 10 == 0:
            print(f"it {trainer.iteration} {m['wall_s']:.0f}s SR {m.get('success_rate', 0):.2f}"
                  f" rule {m.get('object_success_rate', float('nan')):.2f}"
                  f" err {m.get('target_error_m', float('nan')):.3f} fall "
                  f"{m.get('fall_rate', float('nan')):.2f} steps/s {m['env_steps_per_s']:.0f}",
                  flush=True)
    ckpt = trainer.save(out / f"{tag}.pt")
    trainer.close()

    # deterministic evaluation of the final policy (no randomisation)
    policy, env_cfg = load_policy(ckpt)
    env_cfg.num_envs = 32
    env_cfg.randomization.disable()
    from skills.env.task import TaskEnv

    env = TaskEnv(robot, [skill], [motion], env_cfg)
    report = evaluate(env, policy, [skill], EvalConfig(episodes=args.eval_episodes,
                                                       num_envs=32, seed=123))
    surv = survival(env, policy, 64)
    env.close()
    summary = {
        "task": args.task, "action_mode": args.action_mode, "num_envs": args.num_envs,
        "minutes": args.minutes, "iterations": history[-1]["iteration"] if history else 0,
        "eval_sr": report["sr"], "eval_gsr": report["gsr"],
        "eval_target_error_mean_m": report["target_error_mean_m"],
        "eval_target_error_p90_m": report["target_error_p90_m"],
        "eval_fall_rate": report["fall_rate"], "survival_fraction": surv,
        "eval_object_success_rate": report.get("object_success_rate"),
        "object_rule": skill.object.success, "reward_mode": args.reward_mode,
        "root": cfg.root,
        "mean_env_steps_per_s": sum(h["env_steps_per_s"] for h in history) / max(1, len(history)),
        "torch_threads": torch.get_num_threads(),
        "residual_action_scale": cfg.residual_action_scale, "compile": cfg.compile,
        "hidden": ppo.actor_hidden_dims, "init_std": args.init_std,
        "desired_kl": ppo.desired_kl,
        "solver": [cfg.solver_iterations, cfg.solver_ls_iterations],
    }
    (out / f"{tag}.json").write_text(json.dumps({"summary": summary, "history": history},
                                                indent=1))
    print(json.dumps(summary, indent=1))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(14, 4))
    w = [h["wall_s"] / 60 for h in history]
    ax[0].plot(w, [h.get("success_rate", float("nan")) for h in history])
    ax[0].set_title("training success rate (recent motions)")
    ax[1].plot(w, [100 * h.get("target_error_m", float("nan")) for h in history])
    ax[1].set_title("target error at contact (cm)")
    ax[2].plot(w, [h.get("fall_rate", float("nan")) for h in history], label="fall rate")
    main_reward = "reward/hoi" if "reward/hoi" in history[-1] else "reward/body_pos"
    ax[2].plot(w, [h.get(main_reward, float("nan")) for h in history], label=main_reward)
    if skill.object.success != "none":
        ax[0].plot(w, [h.get("object_success_rate", float("nan")) for h in history],
                   label=f"{skill.object.success} rule")
        ax[0].legend()
    ax[2].legend()
    for a in ax:
        a.set_xlabel("wall-clock minutes")
    rule = summary["eval_object_success_rate"]
    rule_text = "" if rule is None else f"{skill.object.success} {rule:.2f}, "
    fig.suptitle(f"{tag}: {rule_text}eval SR {summary['eval_sr']:.2f}, err "
                 f"{100 * (summary['eval_target_error_mean_m'] or float('nan')):.1f} cm, "
                 f"survival {surv:.2f}")
    fig.tight_layout()
    fig.savefig(out / f"{tag}.png", dpi=80)
    return 0


if __name__ == "__main__":
    sys.exit(main())
