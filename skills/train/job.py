"""From a ``train`` job config (app/jobkinds/train.py, already validated) to a training run.

Shared by the worker handler and ``studio train``: builds the EnvConfig/PPOConfig, the
Trainer, resumes from a checkpoint or starts from another run's (``init_checkpoint_id``)
when given, calls back after every iteration, writes
TensorBoard event files and keeps to the wall-clock budget ``max_minutes``.
"""

from __future__ import annotations

import time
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
from skills.train.distributed import agree
from skills.train.probe import Probe
from skills.train.runner import Trainer

PPO_FIELDS = {f.name for f in fields(PPOConfig)}
TB_DIR = "tensorboard"  # the TensorBoard event files of a run, under its workdir
STOP_REASONS = {1: "cancelled", 2: "max_minutes"}
DEFAULT_EVAL_EPISODES = 16  # the probe's targets per skill (train config ``eval_episodes``)


def env_config(config: dict[str, Any], skills: list[Skill] | None = None) -> EnvConfig:
    """The env of a train config; a library with an object gets the object's terms
    (``with_object``: observations, success rules, the ``reward_mode``) before the config's
    reward overrides apply to whichever terms that declares."""
    cfg = EnvConfig(num_envs=int(config.get("num_envs", 64)), seed=int(config.get("seed", 0)),
                    root=config.get("root", "floating"),
                    action_mode=config.get("action_mode", "default"),
                    action_scale=float(config.get("action_scale", 1.0)),
                    residual_action_scale=float(config.get("residual_action_scale", 0.1)),
                    velocity_feedforward=bool(config.get("velocity_feedforward", True)),
                    torque_feedforward=bool(config.get("torque_feedforward", False)),
                    target_feedforward=bool(config.get("target_feedforward", False)),
                    target_feedforward_ramp_s=float(config.get("target_feedforward_ramp_s",
                                                               0.6)),
                    target_feedforward_drift=bool(config.get("target_feedforward_drift",
                                                             True)),
                    nthread=int(config.get("nthread", 0)),
                    compile=bool(config.get("compile", False)),
                    solver_iterations=int(config.get("solver_iterations", 0)),
                    solver_ls_iterations=int(config.get("solver_ls_iterations", 0)),
                    device=config.get("device", "cpu"),
                    backend=config.get("backend", "mujoco"),
                    warp_device="cuda" if config.get("device") == "cuda" else "cpu")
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


def eval_schedule(config: dict[str, Any]) -> tuple[int, int]:
    """(every how many iterations, episodes per skill) of the deterministic probe
    (skills.train.probe): ``eval_interval`` defaults to the checkpoint interval, 0 of either
    disables it."""
    every = config.get("eval_interval")
    every = int(config.get("checkpoint_interval", 50)) if every is None else int(every)
    return max(0, every), max(0, int(config.get("eval_episodes", DEFAULT_EVAL_EPISODES)))


def ppo_config(config: dict[str, Any]) -> PPOConfig:
    ppo = {k: v for k, v in (config.get("ppo") or {}).items() if k in PPO_FIELDS}
    return PPOConfig(**ppo)


def _writer(logdir: Path):  # type: ignore[no-untyped-def]
    """rsl-rl's TensorBoard writer (torch.utils.tensorboard); None where it is not installed."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is an optional dependency of torch
        return None
    return SummaryWriter(log_dir=str(logdir), flush_secs=30)


def run_training(skills: list[Skill], motions: list[Motion], config: dict[str, Any],
                 workdir: Path,
                 on_iteration: Callable[[int, dict[str, float]], bool],
                 on_checkpoint: Callable[[Path, int, dict[str, float]], None],
                 resume_from: Path | None = None, init_from: Path | None = None,
                 on_init: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Train to ``config["iterations"]``; checkpoint every ``checkpoint_interval`` and at the
    end, also when the wall-clock budget ``max_minutes`` (counted from this call) runs out.
    Every ``eval_interval`` iterations and at the last one, rank 0 adds the deterministic
    evaluation ``eval/*`` of ``eval_episodes`` targets per skill (skills.train.probe) to the
    iteration's metrics before ``on_iteration`` hears them.
    Every iteration's metrics also go to TensorBoard event files in ``workdir/TB_DIR``
    (flushed before each checkpoint is handed to ``on_checkpoint``). ``stop_reason`` of the
    result: ``iterations``, ``max_minutes`` or ``cancelled`` (``on_iteration`` said stop).

    ``init_from`` (the checkpoint of ``config["init_checkpoint_id"]``, ignored when resuming
    this run's own): start from its weights, grown for added skills (Trainer.init_from); a
    checkpoint that cannot be continued raises skills.train.grow.InitError before anything
    is written. ``on_init`` hears what was done; the result records it too.

    In a rank process of a distributed run (skills.train.distributed) only rank 0 calls the
    callbacks and writes checkpoints and event files; rank 0's stop decision holds for all."""
    started = time.monotonic()
    budget_s = float(config["max_minutes"]) * 60.0 if config.get("max_minutes") else None
    robot = get_robot(config["robot"])
    trainer = Trainer(robot, skills, motions, env_config(config, skills), ppo_config(config))
    try:
        start = 0
        if resume_from is not None:
            start = trainer.resume(resume_from)
        elif init_from is not None:
            cid = config.get("init_checkpoint_id")
            trainer.init_from(init_from, f"checkpoint {cid}" if cid is not None else None,
                              cid)
            if on_init is not None and trainer.rank == 0:
                on_init(dict(trainer.init_info or {}))
    except BaseException:
        trainer.close()
        raise
    main = trainer.rank == 0  # a distributed run: only rank 0 reports and writes files
    writer = _writer(Path(workdir) / TB_DIR) if main else None
    probe: Probe | None = None
    try:
        total = int(config["iterations"])
        interval = int(config.get("checkpoint_interval", 50))
        eval_every, episodes = eval_schedule(config)
        if main and eval_every and episodes:
            probe = Probe(robot, skills, motions, trainer.env_cfg, episodes)
        last: dict[str, float] = {}
        saved = start

        def save(it: int) -> None:
            nonlocal saved
            saved = it
            if not main:
                return
            path = trainer.save(Path(workdir) / f"checkpoint_{it:06d}.pt")
            if writer is not None:
                writer.flush()
            on_checkpoint(path, it, last)

        reason = "iterations"
        while trainer.iteration < total:
            last = trainer.iterate()
            it = trainer.iteration
            out_of_time = budget_s is not None and time.monotonic() - started >= budget_s
            if probe is not None and (it % eval_every == 0 or it == total or out_of_time):
                last.update(trainer.probe(probe))  # before anyone hears of the iteration
            if writer is not None:
                for key, value in last.items():
                    writer.add_scalar(key, value, it)
            keep_going = on_iteration(it, last) if main else True
            if it % interval == 0 or it == total:
                save(it)
            stop = 0  # rank 0 decides for all ranks (skills.train.distributed.agree)
            if keep_going is False:
                stop = 1
            elif out_of_time:  # decided before the probe, so the last iteration had one
                stop = 2
            stop = agree(stop) if trainer.distributed else stop
            if stop:
                reason = STOP_REASONS[stop]
                break
        if saved != trainer.iteration and reason != "cancelled":
            save(trainer.iteration)
        return {"iterations": trainer.iteration, "resumed_from": start,
                "stopped": reason == "cancelled", "stop_reason": reason,
                "elapsed_s": round(time.monotonic() - started, 3), "final_metrics": last,
                **(trainer.init_info or {})}
    finally:
        if writer is not None:
            writer.close()
        if probe is not None:
            probe.close()
        trainer.close()
