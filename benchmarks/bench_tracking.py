"""How well the PD servos alone follow each benchmark skill's reference: residual mode with
zero actions, with and without the velocity lead (``EnvConfig.velocity_feedforward``), and
with the lead and the torque the reference needs (``EnvConfig.torque_feedforward``; on a
floating base the planted legs carry the body).

A residual policy learns only what the servos cannot do by themselves, so what they do with
zero actions is where learning starts. Per task and setting: the interaction link's closest
approach to the nominal target inside the window and its distance at the demonstrated contact
time (episodes starting ``--lead`` s before the window, as evaluation starts them), whether
the robot fell and whether it falls from frame 0. Deterministic (no randomisation), one env,
a few seconds a task. And the residual the reference needs: the PD-target offset that makes
the servos give the reference's own joint torques (MuJoCo's inverse dynamics: with a fixed
root placed, with a floating one moving as recorded and carried by the planted soles,
``skills.plausibility.stance_torques``), in rad and in units of ``--residual-scale``; and how
far that torque asks past the motors' effort limits (its peak ratio, the frames over).
``--retime FIRST LAST FACTOR`` plays the G1 throw's frames FIRST..LAST FACTOR times as slowly
first (``skills.mend.retime``).

    python benchmarks/bench_tracking.py --tasks forehand kick pickup g1-throw
    python benchmarks/bench_tracking.py --tasks g1-throw --retime 108 122 2.5
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_learning import TASKS, git_commit, plant_spec, task_library  # noqa: E402

DEFAULT_TASKS = ("forehand", "backhand", "kick", "pickup", "g1-throw", "g1-throw-floating")


def add_retime_and_out(p: argparse.ArgumentParser) -> None:
    """The G1 throw's ``--retime`` and ``--plant`` and the ``--out`` folder, as the servo
    benchmarks take them."""
    p.add_argument("--retime", type=float, nargs=3, default=None,
                   metavar=("FIRST", "LAST", "FACTOR"),
                   help="the G1 throw with frames FIRST..LAST played FACTOR times as slowly")
    p.add_argument("--plant", type=plant_spec, action="append", default=None,
                   metavar="FOOT:FIRST-LAST",
                   help="the G1 throw with a foot put on the floor on those frames (after "
                        "--retime; skills.mend.plant; repeatable)")
    p.add_argument("--trim", type=int, nargs=2, default=None, metavar=("FIRST", "LAST"),
                   help="a BallPlay clip with only frames FIRST..LAST kept (skills.mend.trim)")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "out"))


def mended_library(task: dict[str, Any], args: argparse.Namespace):
    """``task_library`` with the G1 throw's ``--retime`` and ``--plant`` and a BallPlay clip's
    ``--trim`` (each ignored elsewhere)."""
    if "clip" in task:
        return task_library(task, trim=args.trim)
    if "g1_csv" not in task:
        return task_library(task)
    return task_library(task, args.retime, args.plant)


def mend_tag(args: argparse.Namespace) -> str:
    """The result file's suffix for ``--retime`` / ``--plant`` / ``--trim``."""
    rt = "-rt" + "x".join(f"{v:g}" for v in args.retime) if args.retime else ""
    tr = "-tr" + "x".join(str(v) for v in args.trim) if args.trim else ""
    return rt + ("-pl" + "x".join(args.plant) if args.plant else "") + tr


def servo_tracking(robot: Any, skill: Any, motion: Any, root: str, feedforward: bool,
                   lead_s: float = 1.0, torque: bool = False) -> dict[str, Any]:
    """Zero-action residual rollouts of ``skill``: aimed at its nominal target from ``lead_s``
    before the window, and from frame 0 for survival."""
    import numpy as np
    import torch

    from skills.env.config import EnvConfig, with_object
    from skills.env.task import TaskEnv
    from skills.evaluate import run_targets
    from skills.goals import GoalTargets

    cfg = EnvConfig(num_envs=1, root=root, action_mode="residual", nthread=1,
                    velocity_feedforward=feedforward, torque_feedforward=torque)
    cfg.randomization.disable()
    if skill.object.kind != "none":
        with_object(cfg, "hoi")
    env = TaskEnv(robot, [skill], [motion], cfg)
    try:
        def zero(obs: Any) -> torch.Tensor:  # the reference alone: no residual
            return torch.zeros(1, robot.num_joints)

        nom = skill.nominal
        one = lambda v: np.asarray(v, dtype=np.float64)[None]  # noqa: E731
        targets = GoalTargets(position=one(nom.position), direction=one(nom.direction),
                              axis=one(nom.axis), time_offset=np.zeros(1))
        aimed = run_targets(env, zero, 0, targets, lead_s, record=True)[0]
        whole = run_targets(env, zero, 0, targets, 1e6, record=True)[0]  # from frame 0
        step_dt = env.step_dt
    finally:
        env.close()
    return {"closest_m": aimed["min_dist_m"], "contact_error_m": aimed["contact_error_m"],
            "fallen": aimed["fallen"], "fallen_from_start": whole["fallen"],
            # how long the episodes lasted (s): the fall's time where they fell
            "aimed_s": len(aimed.get("frames", [])) * step_dt,
            "from_start_s": len(whole.get("frames", [])) * step_dt,
            "motion_s": motion.num_frames / float(motion.fps),
            # an object skill's success rule (the pickup: the ball above 1 m at the end)
            "rule_success": aimed.get("rule_success"),
            "rule_success_from_start": whole.get("rule_success")}


def needed_residual(robot: Any, motion: Any, feedforward: bool, torque: bool = False,
                    root: str = "floating") -> dict[str, float]:
    """The offset from the reference pose (rad) at which the PD servos give the reference's
    inverse-dynamics torque while on the reference: tau / kp with the velocity lead (the
    servo then adds kd (qd_ref - qd) = 0), (tau + kd qd_ref) / kp without it, and with the
    torque lead only what the effort limit cut off it (a fixed root is placed, as the
    training env's mocap root is: its motion exerts no inertial force). Its 95th percentile
    and maximum over frames and joints."""
    import numpy as np

    from skills.kinematics import joint_dof_indices, qpos_trajectory
    from skills.plausibility import (
        PlausibilityConfig,
        finite_qvel_qacc,
        reference_torques,
        sim_model,
        stance_torques,
    )

    dt = 1.0 / float(motion.fps)
    tau = (reference_torques(robot, motion, dt, root_still=True) if root == "fixed"
           else stance_torques(robot, motion, dt)[0])
    effort = np.asarray(robot.effort_limit, float)
    over = np.abs(tau) / effort  # how far the reference asks past the motors' limits
    if torque:
        tau = tau - np.clip(tau, -effort, effort)
    model = sim_model(robot, PlausibilityConfig(sim_dt=1.0 / float(motion.fps)))
    q = qpos_trajectory(robot, motion.root_pos.astype(float), motion.root_quat.astype(float),
                        motion.joint_pos.astype(float))
    dof = joint_dof_indices(model, robot.joint_names)
    qd = finite_qvel_qacc(model, q, float(motion.fps))[0][:, dof]
    kp, kd = np.asarray(robot.kp, float), np.asarray(robot.kd, float)
    lead = 0.0 if feedforward else kd * qd
    offset = np.abs((tau + lead) / kp)
    return {"needed_residual_p95_rad": float(np.percentile(offset, 95)),
            "needed_residual_max_rad": float(offset.max()),
            "torque_over_effort_max": float(over.max()),
            "frames_over_effort": int((over > 1.0).any(axis=1).sum())}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", nargs="+", default=list(DEFAULT_TASKS), choices=sorted(TASKS))
    p.add_argument("--lead", type=float, default=1.0,
                   help="s before the window the aimed episode starts (evaluation's lead_s)")
    p.add_argument("--residual-scale", type=float, default=0.2,
                   help="rad per unit action, to express the needed residual in units")
    add_retime_and_out(p)
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    commit, dirty = git_commit()
    rows = []
    for name in args.tasks:
        task = TASKS[name]
        robot, skills, motions = mended_library(task, args)
        settings = [(False, False), (True, False), (True, True)]
        for ff, torque in settings:
            t0 = time.perf_counter()
            r = servo_tracking(robot, skills[0], motions[0], task["root"], ff, args.lead,
                               torque)
            r.update(needed_residual(robot, motions[0], ff, torque, task["root"]))
            rows.append({"task": name, "robot": robot.name, "root": task["root"],
                         "velocity_feedforward": ff, "torque_feedforward": torque, **r,
                         "seconds": time.perf_counter() - t0})
            cm = lambda v: "-" if v is None else f"{100 * v:.1f}"  # noqa: E731
            lead = "lead+torque" if torque else ("lead" if ff else "none")
            print(f"{name:18s} {lead:11s} closest {cm(r['closest_m']):>5} cm  "
                  f"at contact {cm(r['contact_error_m']):>5} cm  fell {r['fallen']!s:5}  "
                  f"fell from frame 0 {r['fallen_from_start']!s:5} (after "
                  f"{r['from_start_s']:.2f} s)  needed residual p95 "
                  f"{r['needed_residual_p95_rad']:.3f} rad "
                  f"({r['needed_residual_p95_rad'] / args.residual_scale:.2f} units)  torque "
                  f"up to {r['torque_over_effort_max']:.2f}x the effort limit "
                  f"({r['frames_over_effort']} frames over)"
                  + ("" if r["rule_success"] is None else
                     f"  rule {r['rule_success']!s} / from frame 0 "
                     f"{r['rule_success_from_start']!s}"), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"tracking-{commit}{'-dirty' if dirty else ''}{mend_tag(args)}.json"
    path.write_text(json.dumps({"commit": commit, "dirty": dirty, "lead_s": args.lead,
                                "retime": args.retime, "plant": args.plant,
                                "residual_scale": args.residual_scale, "rows": rows},
                               indent=1))
    print(f"result: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
