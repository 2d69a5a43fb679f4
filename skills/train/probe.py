"""The deterministic evaluation probe of a training run: ``skills.evaluate``'s own episodes
with the trainer's live actor, so the curve a coach watches means what evaluation means.

Training's ``success_rate`` is over stochastic actions, randomised physics, RSI starts and
pushes; an Evaluate job is deterministic (mean action, randomisation off, episodes starting
``lead_s`` before each skill's window, goal-region targets). The probe runs the latter
during training: a small env built once per run (the training EnvConfig as the checkpoint
stores it, randomisation off, no compile, C MuJoCo on the CPU as ``policy_env`` evaluates),
a fixed seed so successive probes see the same targets, and the actor exactly as
``skills.train.checkpoint.load_policy`` rebuilds it (normaliser + MLP + deterministic output,
``MLPModel.as_jit``), so a probe at a checkpoint's iteration gives that checkpoint's
evaluation figures.

Cost, measured on the bundled forehand (one skill, 16 episodes, 2 cores shared with other
work): 0.3-0.4 s per probe with one physics thread, 0.8-1.0 s with the default thread pool
(the env build on first use adds under 0.1 s); an iteration of the "CPU 15 min" and "full"
presets takes 1-2 s, so at their checkpoint interval of 100 the probe is under 1% of the
interval. Only the "quick CPU preview" (interval 1, 0.1 s iterations) pays visibly: ~0.4 s
per iteration.
"""

from __future__ import annotations

import time
from typing import Any

import torch

from skills.env.config import EnvConfig
from skills.evaluate import EvalConfig, Policy, evaluate
from skills.motion import Motion
from skills.robots.base import Robot
from skills.skill import Skill

PROBE_SEED = 0  # the targets and env seed of every probe (Evaluate's default seed)
PROBE_ENVS = 32  # the probe env has min(episodes, this) envs
MAX_EVAL_EPISODES = 256  # per skill; what the train config accepts


def probe_env_config(env_cfg: EnvConfig, episodes: int) -> EnvConfig:
    """The training config as a checkpoint stores it (a copy), set up as ``policy_env``
    evaluates: randomisation off, C MuJoCo, eager, on the CPU, the probe's seed."""
    cfg = EnvConfig.from_dict(env_cfg.to_dict())
    cfg.num_envs = max(1, min(int(episodes), PROBE_ENVS))
    cfg.seed = PROBE_SEED
    cfg.compile = False
    cfg.device = "cpu"
    cfg.backend, cfg.warp_device = "mujoco", "cpu"  # type: ignore[assignment]
    cfg.randomization.disable()
    return cfg


def deterministic_policy(actor: torch.nn.Module) -> Policy:
    """A snapshot of rsl-rl-lib's actor (``MLPModel``) as ``load_policy`` builds one from a
    checkpoint: normaliser, MLP and deterministic output copied (``as_jit``), on the CPU, in
    eval mode; ``policy(actor_obs [N, D]) -> actions [N, J]``."""
    module = actor.as_jit().to("cpu")  # type: ignore[operator]
    module.eval()

    def policy(obs: torch.Tensor) -> torch.Tensor:
        with torch.inference_mode():
            return module(obs)

    return policy


class Probe:
    """``evaluate`` (goal region only) of ``episodes`` targets per skill on an env of its own,
    built on first use and kept for the run."""

    def __init__(self, robot: Robot, skills: list[Skill], motions: list[Motion],
                 env_cfg: EnvConfig, episodes: int, tolerance_m: float | None = None,
                 lead_s: float = 1.0):
        if not 1 <= int(episodes) <= MAX_EVAL_EPISODES:
            raise ValueError(f"eval_episodes must be in 1..{MAX_EVAL_EPISODES}")
        self.robot, self.skills, self.motions = robot, list(skills), list(motions)
        self.env_cfg = probe_env_config(env_cfg, episodes)
        tol = tolerance_m
        if tol is None:  # the training outcome's tolerance (train config ``success_tol``)
            tol = float(env_cfg.outcomes["success"].params.get("tol", 0.1))
        self.eval_cfg = EvalConfig(episodes=int(episodes), tolerance_m=float(tol),
                                   lead_s=lead_s, num_envs=self.env_cfg.num_envs,
                                   seed=PROBE_SEED)
        self.env: Any = None

    def run(self, actor: torch.nn.Module) -> dict[str, float]:
        """The ``eval/*`` metrics of ``actor`` now: success_rate, fall_rate, target_error_m
        (when any episode reached its contact time), object_success_rate (skills with an
        object rule), and the probe's own seconds."""
        from skills.env.task import TaskEnv

        t0 = time.perf_counter()
        if self.env is None:
            self.env = TaskEnv(self.robot, self.skills, self.motions, self.env_cfg)
        rep = evaluate(self.env, deterministic_policy(actor), self.skills, self.eval_cfg,
                       wide=False)
        out = {"eval/success_rate": float(rep["sr"]), "eval/fall_rate": float(rep["fall_rate"])}
        if rep.get("target_error_mean_m") is not None:
            out["eval/target_error_m"] = float(rep["target_error_mean_m"])
        if rep.get("object_success_rate") is not None:
            out["eval/object_success_rate"] = float(rep["object_success_rate"])
        out["eval/seconds"] = time.perf_counter() - t0
        return out

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None
