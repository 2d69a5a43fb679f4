"""How well the PD servos alone follow each benchmark skill's reference: residual mode with
zero actions, with and without the velocity lead (``EnvConfig.velocity_feedforward``).

A residual policy learns only what the servos cannot do by themselves, so what they do with
zero actions is where learning starts. Per task and setting: the interaction link's closest
approach to the nominal target inside the window and its distance at the demonstrated contact
time (episodes starting ``--lead`` s before the window, as evaluation starts them), whether
the robot fell, and the share of the motion survived from frame 0. Deterministic (no
randomisation), one env, a few seconds a task.

    python benchmarks/bench_tracking.py --tasks forehand kick pickup g1-throw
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

from bench_learning import TASKS, git_commit, task_library  # noqa: E402

DEFAULT_TASKS = ("forehand", "backhand", "kick", "pickup", "g1-throw", "g1-throw-floating")


def servo_tracking(robot: Any, skill: Any, motion: Any, root: str, feedforward: bool,
                   lead_s: float = 1.0) -> dict[str, Any]:
    """Zero-action residual rollouts of ``skill``: aimed at its nominal target from ``lead_s``
    before the window, and from frame 0 for survival."""
    import numpy as np
    import torch

    from skills.env.config import EnvConfig, with_object
    from skills.env.task import TaskEnv
    from skills.evaluate import run_targets
    from skills.goals import GoalTargets

    cfg = EnvConfig(num_envs=1, root=root, action_mode="residual", nthread=1,
                    velocity_feedforward=feedforward)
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
        aimed = run_targets(env, zero, 0, targets, lead_s)[0]
        whole = run_targets(env, zero, 0, targets, 1e6)[0]  # from frame 0
    finally:
        env.close()
    return {"closest_m": aimed["min_dist_m"], "contact_error_m": aimed["contact_error_m"],
            "fallen": aimed["fallen"], "fallen_from_start": whole["fallen"],
            "motion_s": motion.num_frames / float(motion.fps)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", nargs="+", default=list(DEFAULT_TASKS), choices=sorted(TASKS))
    p.add_argument("--lead", type=float, default=1.0,
                   help="s before the window the aimed episode starts (evaluation's lead_s)")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "out"))
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    commit, dirty = git_commit()
    rows = []
    for name in args.tasks:
        task = TASKS[name]
        robot, skills, motions = task_library(task)
        for ff in (False, True):
            t0 = time.perf_counter()
            r = servo_tracking(robot, skills[0], motions[0], task["root"], ff, args.lead)
            rows.append({"task": name, "robot": robot.name, "root": task["root"],
                         "velocity_feedforward": ff, **r,
                         "seconds": time.perf_counter() - t0})
            cm = lambda v: "-" if v is None else f"{100 * v:.1f}"  # noqa: E731
            print(f"{name:18s} ff={'on ' if ff else 'off'} closest {cm(r['closest_m']):>5} cm  "
                  f"at contact {cm(r['contact_error_m']):>5} cm  fell {r['fallen']!s:5}  "
                  f"fell from frame 0 {r['fallen_from_start']}", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"tracking-{commit}{'-dirty' if dirty else ''}.json"
    path.write_text(json.dumps({"commit": commit, "dirty": dirty, "lead_s": args.lead,
                                "rows": rows}, indent=1))
    print(f"result: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
