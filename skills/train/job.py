"""From a ``train`` job config (app/jobkinds/train.py, already validated) to a training run.

Shared by the worker handler and ``studio train``: builds the EnvConfig/PPOConfig, the
Trainer, resumes from a checkpoint when given, and calls back after every iteration.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

from skills.env.config import (
    EnvConfig,
    RandomizationConfig,
    apply_reward_overrides,
    with_object,
)
from skills.motion import Motion
from skills.robots import get_robot
from skills.skill import Skill
from skills.train.config import PPOConfig
from skills.train.runner import Trainer

PPO_FIELDS = {f.name for f in fields(PPOConfig)}


def env_config(config: dict[str, Any], skills: list[Skill] | None = None) -> EnvConfig:
    """The env of a train config; a library with an object gets the object's terms
    (``with_object``: observations, success rules, the ``reward_mode``) before the config's
    reward overrides apply to whichever terms that declares."""
    cfg = EnvConfig(num_envs=int(config.get("num_envs", 64)), seed=int(config.get("seed", 0)),
                    root=config.get("root", "floating"),
                    action_mode=config.get("action_mode", "default"),
                    action_scale=float(config.get("action_scale", 1.0)),
                    residual_action_scale=float(config.get("residual_action_scale", 0.1)),
                    nthread=int(config.get("nthread", 0)),
                    compile=bool(config.get("compile", False)),
                    solver_iterations=int(config.get("solver_iterations", 0)),
                    solver_ls_iterations=int(config.get("solver_ls_iterations", 0)),
                    device=config.get("device", "cpu"))
    rand = dict(config.get("randomization") or {})
    for k in ("push_interval_s", "foot_friction"):
        if k in rand:
            rand[k] = tuple(rand[k])
    cfg.randomization = replace(RandomizationConfig(), **rand)
    cfg.terminations.episode_s = float(config.get("episode_s", cfg.terminations.episode_s))
    cfg.commands.chain = bool(config.get("chain", True))
    if any(s.object.kind != "none" for s in skills or []):
        with_object(cfg, config.get("reward_mode", "additive"),
                    config.get("hoi_variant", "released"))
    elif config.get("reward_mode", "additive") == "hoi":
        raise ValueError("reward_mode 'hoi' needs skills with an object")
    apply_reward_overrides(cfg.rewards, config.get("rewards") or {})
    if "success_tol" in config:
        cfg.outcomes["success"].params["tol"] = float(config["success_tol"])
    return cfg


def ppo_config(config: dict[str, Any]) -> PPOConfig:
    ppo = {k: v for k, v in (config.get("ppo") or {}).items() if k in PPO_FIELDS}
    return PPOConfig(**ppo)


def run_training(skills: list[Skill], motions: list[Motion], config: dict[str, Any],
                 workdir: Path,
                 on_iteration: Callable[[int, dict[str, float]], bool],
                 on_checkpoint: Callable[[Path, int, dict[str, float]], None],
                 resume_from: Path | None = None) -> dict[str, Any]:
    """Train to ``config["iterations"]``; checkpoint every ``checkpoint_interval`` and at the
    end (also when ``on_iteration`` asks to stop, so no finished iteration is lost)."""
    robot = get_robot(config["robot"])
    trainer = Trainer(robot, skills, motions, env_config(config, skills), ppo_config(config))
    try:
        start = trainer.resume(resume_from) if resume_from is not None else 0
        total = int(config["iterations"])
        interval = int(config.get("checkpoint_interval", 50))
        last: dict[str, float] = {}
        saved = start

        def save(it: int) -> None:
            nonlocal saved
            path = trainer.save(Path(workdir) / f"checkpoint_{it:06d}.pt")
            on_checkpoint(path, it, last)
            saved = it

        stopped = False
        while trainer.iteration < total:
            last = trainer.iterate()
            it = trainer.iteration
            keep_going = on_iteration(it, last)
            if it % interval == 0 or it == total:
                save(it)
            if keep_going is False:
                stopped = True
                break
        if saved != trainer.iteration and not stopped:
            save(trainer.iteration)
        return {"iterations": trainer.iteration, "resumed_from": start, "stopped": stopped,
                "final_metrics": last}
    finally:
        trainer.close()
