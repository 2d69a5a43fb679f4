"""Where a floating-base policy's aim goes: the anchor's drift from the reference before the
window, against the link's miss, for a checkpoint of ``bench_learning.py``.

Deterministic episodes (mean action, randomisation off) start ``--lead`` s before the window
and aim at targets drawn from the goal region (the evaluation's). Per policy step before the
contact: the anchor's horizontal distance to the aligned reference anchor (mean over
episodes); then each episode's closest approach within 0.1 s of the contact and how the miss
lines up with the drift (the correlation of the link's horizontal miss vector with the
anchor's at the contact time).

    python benchmarks/bench_drift.py --task kick --checkpoint benchmarks/out/kick-...pt
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_learning import TASKS, task_library  # noqa: E402


def drift_episodes(env: Any, policy: Any, k: int, targets: Any, lead_s: float
                   ) -> dict[str, Any]:
    """Evaluation's episodes of skill ``k`` (``len(targets) <= env.num_envs``); per step the
    anchor's horizontal offset from the aligned reference anchor and the link's offset from
    the target (NaN once an episode has ended)."""
    import numpy as np
    import torch

    from skills.evaluate import run_targets

    m = len(targets)
    target = torch.as_tensor(targets.position, dtype=torch.float32)
    anchor, link, steps = [], [], []

    def measure(env: Any, done: torch.Tensor) -> None:
        ref = env._ref_world(env._ref_rows())["body_pos"][:m, env.anchor]
        gone = done.numpy()[:, None]
        anchor.append(np.where(gone, np.nan, (env.body_pos[:m, env.anchor] - ref)[:, :2]))
        link.append(np.where(gone, np.nan, (env.link_state()[0][:m] - target).numpy()))
        steps.append(env.step_idx[:m].numpy().copy())

    outcomes = run_targets(env, policy, k, targets, lead_s, on_step=measure)
    return {"anchor": np.stack(anchor), "link": np.stack(link), "step": np.stack(steps),
            "fallen": np.array([o["fallen"] for o in outcomes])}


def main(argv: list[str] | None = None) -> int:
    import numpy as np
    import torch

    from skills.env.task import TaskEnv
    from skills.train.checkpoint import load_policy

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", choices=sorted(TASKS), default="kick")
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--episodes", type=int, default=64)
    p.add_argument("--lead", type=float, default=1.0)
    p.add_argument("--out", default=None, help="write the figures to this JSON file")
    args = p.parse_args(argv)
    torch.set_num_threads(2)
    robot, skills, motions = task_library(TASKS[args.task])
    policy, cfg = load_policy(args.checkpoint)
    cfg.num_envs, cfg.nthread, cfg.compile = args.episodes, 2, False
    cfg.randomization.disable()
    env = TaskEnv(robot, skills, motions, cfg)  # the task's skills, as bench_learning trains
    try:
        targets = skills[0].sample_goals(args.episodes, np.random.default_rng(0))
        r = drift_episodes(env, policy, 0, targets, args.lead)
        c = int(env.t_contact0[0] / env.step_dt)
    finally:
        env.close()
    dist = np.linalg.norm(r["anchor"], axis=-1)  # [S, m]
    miss = np.linalg.norm(r["link"], axis=-1)
    rows = []
    print("s to contact   anchor drift (cm)   link to target (cm)")
    for i in range(dist.shape[0]):
        s = int(np.nanmedian(r["step"][i]))
        t = (s - c) * env.step_dt
        if t > 0.1 or not np.isfinite(dist[i]).any():
            break
        rows.append({"t_to_contact_s": t, "anchor_drift_m": float(np.nanmean(dist[i])),
                     "link_to_target_m": float(np.nanmean(miss[i]))})
        if i % 5 == 0 or abs(t) < 0.05:
            print(f"{t:+8.2f}      {100 * rows[-1]['anchor_drift_m']:8.1f}"
                  f"            {100 * rows[-1]['link_to_target_m']:8.1f}")
    t_step = (np.nanmedian(r["step"], axis=1) - c) * env.step_dt
    near = np.abs(t_step) <= 0.1 + 1e-6  # the steps within 0.1 s of the contact
    closest = np.nanmin(miss[near], axis=0)
    at = int(np.nanargmin(np.abs(np.nanmedian(r["step"], axis=1) - c)))
    a, lk = r["anchor"][at], r["link"][at, :, :2]
    ok = np.isfinite(a).all(1) & np.isfinite(lk).all(1)
    norm = np.sqrt(np.sum(a[ok] ** 2) * np.sum(lk[ok] ** 2))
    drifts = np.nanmean(dist[at]) > 1e-3  # a pinned root has none to line up with
    corr = float(np.sum(a[ok] * lk[ok]) / norm) if drifts and norm > 0 else None
    summary = {"task": args.task, "checkpoint": args.checkpoint, "episodes": args.episodes,
               "closest_mean_m": float(np.nanmean(closest)), "fall_rate": float(r["fallen"].mean()),
               "drift_at_contact_m": float(np.nanmean(dist[at])),
               "miss_drift_alignment": corr, "per_step": rows}
    print(f"closest approach {100 * summary['closest_mean_m']:.1f} cm, falls "
          f"{summary['fall_rate']:.2f}, drift at contact {100 * summary['drift_at_contact_m']:.1f}"
          f" cm, miss/drift alignment {'-' if corr is None else f'{corr:+.2f}'}")
    if args.out:
        Path(args.out).write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
