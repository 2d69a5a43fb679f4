"""Can the servos carry the interaction link to a skill's goal-region targets at all?

A residual policy aims by offsetting the PD targets from the reference. Before asking why a
policy does not learn to aim, this measures what three scripted policies reach on the targets
evaluation draws (same seed, same episodes, same tolerance, episodes starting ``--lead`` s
before the window):

- **zero**: no residual (the reference and its leads alone): the SR a policy that ignores its
  target gets, the floor a learned policy must beat;
- **zero, target lead**: no residual, the environment's ``target_feedforward`` on (the
  joint offsets of IK solutions on a lattice over the GSR region, interpolated:
  ``skills.env.target_lead``; e443b02-d1c88bd: one linear map of the target offset);
- **ik**: per target, the joint offset that puts the link on the target in the reference's
  pose at the target time (mink: the link's position task, a posture task toward the
  reference, the pelvis held), faded in over ``--ramp`` s (raised cosine) ending ``--early`` s
  before the target time and held to the episode's end, times ``--gain``. A kinematic oracle
  with no learning: when it hits, the actuators can; when it misses, the region asks for
  more than they give at that speed.

Per task and policy: SR, mean / p90 target error, the fall rate, and the same against the
target offset from the nominal point (the error of targets nearer or farther than the median
offset), so that "the policy ignores its target" and "the far targets are out of reach" read
apart. Deterministic, no randomisation, one batch of episodes a policy.

    python benchmarks/bench_reach.py --tasks g1-throw forehand --torque-feedforward \
        --retime 108 122 2.5
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_learning import TASKS, git_commit  # noqa: E402
from bench_tracking import add_retime_and_out, mend_tag, mended_library  # noqa: E402

IK_STEPS = 40
POSTURE_COST = 1e-2


def ik_offsets(robot: Any, skill: Any, motion: Any, targets: Any) -> Any:
    """[n, J] joint offsets from the reference pose at each target's time that put the
    interaction link on the target (position only), the pelvis held where the reference has
    it and the other joints drawn toward the reference."""
    import mink
    import numpy as np

    from skills.kinematics import joint_qpos_indices, qpos_trajectory, robot_model

    model = robot_model(robot)
    jq = joint_qpos_indices(model, robot.joint_names)
    q_ref = qpos_trajectory(robot, motion.root_pos.astype(float), motion.root_quat.astype(float),
                            motion.joint_pos.astype(float))
    site = robot.interaction_links[skill.interaction.link]
    config = mink.Configuration(model)
    hand = mink.FrameTask(site, "site", position_cost=1.0, orientation_cost=0.0)
    pelvis = mink.FrameTask(robot.root_body, "body", position_cost=100.0, orientation_cost=100.0)
    posture = mink.PostureTask(model, cost=POSTURE_COST)
    limits = [mink.ConfigurationLimit(model)]
    fps = float(motion.fps)
    out = np.zeros((len(targets), robot.num_joints))
    for i in range(len(targets)):
        t = skill.nominal.time_s + float(targets.time_offset[i])
        f = int(np.clip(round(t * fps), 0, motion.num_frames - 1))
        config.update(q_ref[f])
        pelvis.set_target(config.get_transform_frame_to_world(robot.root_body, "body"))
        posture.set_target(q_ref[f])
        rot = config.get_transform_frame_to_world(site, "site").rotation()
        hand.set_target(mink.SE3.from_rotation_and_translation(rot, targets.position[i]))
        for _ in range(IK_STEPS):
            vel = mink.solve_ik(config, [hand, pelvis, posture], 1.0 / fps, "daqp",
                                damping=1e-3, limits=limits)
            config.integrate_inplace(vel, 1.0 / fps)
        out[i] = config.q[jq] - q_ref[f][jq]
    return out


def schedule(t: Any, t_target: Any, ramp: float, early: float) -> Any:
    """0 before the fade, a raised cosine over ``ramp`` s ending ``early`` s before the target
    time, 1 after: [steps, n]."""
    import numpy as np

    end = t_target - early
    x = np.clip((t[:, None] - (end - ramp)[None]) / max(ramp, 1e-6), 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * x)


def scripted(env: Any, offsets: Any, t_target: Any, start_step: int, ramp: float,
             early: float, gain: float) -> Any:
    """A policy that plays ``gain`` x the offsets' residual (offset / action scale) on the
    schedule; it counts its own calls, one per step from ``start_step``."""
    import numpy as np
    import torch

    n, j = offsets.shape
    steps = int(env.ref.length[0]) + 10
    t = (start_step + 1 + np.arange(steps)) * env.step_dt  # the frame its targets drive to
    s = schedule(t, t_target, ramp, early)  # [steps, n]
    scale = env.action_scale.cpu().double().numpy()
    acts = gain * s[:, :, None] * (offsets / scale)[None]
    full = np.zeros((steps, env.num_envs, j), np.float32)
    full[:, :n] = acts
    calls = [0]

    def policy(obs: Any) -> torch.Tensor:
        k = min(calls[0], steps - 1)
        calls[0] += 1
        return torch.from_numpy(full[k])

    return policy


def summarise(outcomes: list[dict[str, Any]], offsets_m: Any, tol: float) -> dict[str, Any]:
    """SR, errors, falls, and the error of the nearer and farther half of the targets."""
    import numpy as np

    err = np.array([o["min_dist_m"] if o["min_dist_m"] is not None else np.nan for o in outcomes])
    fell = np.array([bool(o["fallen"]) for o in outcomes])
    hit = (err < tol) & ~fell
    near = offsets_m <= np.median(offsets_m)

    def mean(x: Any) -> float:  # NaN where every episode fell before its window
        x = x[np.isfinite(x)]
        return float(x.mean()) if x.size else float("nan")

    fin = err[np.isfinite(err)]
    return {"sr": float(hit.mean()), "error_mean_m": mean(err),
            "error_p90_m": float(np.percentile(fin, 90)) if fin.size else float("nan"),
            "fall_rate": float(fell.mean()), "near_error_m": mean(err[near]),
            "far_error_m": mean(err[~near]),
            "near_sr": float(hit[near].mean()), "far_sr": float(hit[~near].mean())}


def reach(task_name: str, args: argparse.Namespace) -> list[dict[str, Any]]:
    import numpy as np

    from skills.env.config import EnvConfig, with_object
    from skills.evaluate import EvalConfig, _start_step, run_targets

    task = TASKS[task_name]
    robot, skills, motions = mended_library(task, args)
    skill, motion = skills[0], motions[0]
    ev = EvalConfig(episodes=args.episodes)
    rng = np.random.default_rng(ev.seed)
    rows = []
    cfg = EnvConfig(num_envs=args.episodes, root=task["root"], action_mode="residual",
                    nthread=1, torque_feedforward=args.torque_feedforward)
    if args.residual_scale is not None:
        cfg.residual_action_scale = args.residual_scale
    cfg.randomization.disable()
    if skill.object.kind != "none":
        with_object(cfg, "hoi")
    from skills.env.task import TaskEnv

    env = TaskEnv(robot, [skill], [motion], cfg)
    lead_cfg = copy.deepcopy(cfg)
    lead_cfg.target_feedforward = True
    lead_cfg.target_feedforward_ramp_s = args.lead_ramp
    lead_env = TaskEnv(robot, [skill], [motion], lead_cfg)
    try:
        for region, widen in (("goal", 1.0), ("wide", ev.widen)):
            targets = skill.sample_goals(args.episodes, rng, widen=widen)
            off_m = np.linalg.norm(targets.position - skill.nominal.position, axis=1)
            t0 = time.perf_counter()
            dq = ik_offsets(robot, skill, motion, targets)
            ik_s = time.perf_counter() - t0
            t_target = skill.nominal.time_s + targets.time_offset
            start = _start_step(env, 0, ev.lead_s)
            zero = np.zeros_like(dq)
            policies = {"zero": (env, zero, 0.0, 0.0, 0.0),
                        f"zero, target lead {args.lead_ramp:g} s": (lead_env, zero, 0.0, 0.0, 0.0)}
            for ramp in args.ramp:
                for early in args.early:
                    for gain in args.gain:
                        policies[f"ik ramp {ramp:g} early {early:g} gain {gain:g}"] = (
                            env, dq, ramp, early, gain)
            for name, (e, off, ramp, early, gain) in policies.items():
                pol = scripted(e, off, t_target, start, ramp, early, gain)
                out = run_targets(e, pol, 0, targets, ev.lead_s)
                r = summarise(out, off_m, ev.tolerance_m)
                rows.append({"task": task_name, "robot": robot.name, "root": task["root"],
                             "region": region, "policy": name, "ramp_s": ramp,
                             "early_s": early, "gain": gain,
                             "target_feedforward": e is lead_env,
                             "offset_mean_m": float(off_m.mean()),
                             "offset_median_m": float(np.median(off_m)),
                             "ik_offset_max_rad": float(np.abs(dq).max()),
                             "ik_seconds": ik_s, **r})
                print(f"{task_name:12s} {region:4s} {name:32s} SR {r['sr']:.2f}  error "
                      f"{100 * r['error_mean_m']:.1f} / p90 {100 * r['error_p90_m']:.1f} cm  "
                      f"near / far {100 * r['near_error_m']:.1f} / "
                      f"{100 * r['far_error_m']:.1f} cm  falls {r['fall_rate']:.2f}  "
                      f"(offsets {100 * off_m.mean():.1f} cm mean)", flush=True)
    finally:
        env.close()
        lead_env.close()
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", nargs="+", default=["g1-throw", "forehand"], choices=sorted(TASKS))
    p.add_argument("--episodes", type=int, default=64, help="targets per region")
    p.add_argument("--ramp", type=float, nargs="+", default=[0.3],
                   help="s over which the IK offset fades in")
    p.add_argument("--early", type=float, nargs="+", default=[0.1],
                   help="s before the target time the fade ends")
    p.add_argument("--gain", type=float, nargs="+", default=[1.0],
                   help="times the IK offset the residual plays")
    p.add_argument("--lead-ramp", type=float, default=0.6,
                   help="EnvConfig.target_feedforward_ramp_s of the target-lead policy")
    p.add_argument("--torque-feedforward", action="store_true",
                   help="EnvConfig.torque_feedforward (not on a floating base's legs)")
    p.add_argument("--residual-scale", type=float, default=None)
    add_retime_and_out(p)
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    commit, dirty = git_commit()
    rows = [r for name in args.tasks for r in reach(name, args)]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tag = ("-tff" if args.torque_feedforward else "") + mend_tag(args)
    path = out / f"reach-{commit}{'-dirty' if dirty else ''}{tag}.json"
    path.write_text(json.dumps({"commit": commit, "dirty": dirty, "tasks": args.tasks,
                                "episodes": args.episodes, "retime": args.retime,
                                "plant": args.plant,
                                "torque_feedforward": args.torque_feedforward,
                                "rows": rows}, indent=1))
    print(f"result: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
