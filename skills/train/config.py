"""Training configuration: PPO settings and the runner config handed to rsl-rl-lib."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

# rsl-rl's adaptive schedule never goes below 1e-5; a learning rate at or under this (with a
# rounding margin) sat at that floor, where a run barely learns (too small a desired_kl)
LR_FLOOR = 1.01e-5


@dataclass
class PPOConfig:
    """rsl-rl-lib PPO settings (mjlab/BeyondMimic defaults, smaller nets for CPU work)."""

    num_steps_per_env: int = 24
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    learning_rate: float = 1e-3
    schedule: str = "adaptive"
    gamma: float = 0.99
    lam: float = 0.95
    entropy_coef: float = 0.005
    # the bonus annealed linearly to ``entropy_coef_final`` over the first
    # ``entropy_anneal_iterations`` (None or 0: constant): wide noise early teaches a floating
    # base to hold its stance, no bonus late lets the noise shrink so the aim sharpens
    entropy_coef_final: float | None = None
    entropy_anneal_iterations: int = 0
    desired_kl: float = 0.01
    max_grad_norm: float = 1.0
    value_loss_coef: float = 1.0
    clip_param: float = 0.2
    init_noise_std: float = 1.0
    actor_hidden_dims: list[int] = field(default_factory=lambda: [512, 256, 128])
    critic_hidden_dims: list[int] = field(default_factory=lambda: [512, 256, 128])
    activation: str = "elu"


def entropy_at(ppo: PPOConfig, iteration: int) -> float:
    """The entropy bonus of update ``iteration`` (0-based) under the linear anneal."""
    if ppo.entropy_coef_final is None or ppo.entropy_anneal_iterations <= 0:
        return ppo.entropy_coef
    f = min(1.0, max(0.0, iteration / ppo.entropy_anneal_iterations))
    return ppo.entropy_coef + f * (ppo.entropy_coef_final - ppo.entropy_coef)


def runner_cfg(ppo: PPOConfig, seed: int) -> dict[str, Any]:
    """The dict layout ``rsl_rl.runners.OnPolicyRunner`` expects (version 5)."""
    return {
        "seed": seed,
        "num_steps_per_env": ppo.num_steps_per_env,
        "save_interval": 10**9,  # checkpoints are written by skills.train.runner
        "obs_groups": {"actor": ["actor"], "critic": ["critic"]},
        "multi_gpu": None,
        "check_for_nan": True,
        "actor": {
            "class_name": "MLPModel",
            "hidden_dims": list(ppo.actor_hidden_dims),
            "activation": ppo.activation,
            "obs_normalization": True,
            "distribution_cfg": {"class_name": "GaussianDistribution",
                                 "init_std": ppo.init_noise_std, "std_type": "scalar"},
        },
        "critic": {
            "class_name": "MLPModel",
            "hidden_dims": list(ppo.critic_hidden_dims),
            "activation": ppo.activation,
            "obs_normalization": True,
        },
        "algorithm": {
            "class_name": "PPO",
            "num_learning_epochs": ppo.num_learning_epochs,
            "num_mini_batches": ppo.num_mini_batches,
            "learning_rate": ppo.learning_rate,
            "schedule": ppo.schedule,
            "gamma": ppo.gamma,
            "lam": ppo.lam,
            "entropy_coef": ppo.entropy_coef,
            "desired_kl": ppo.desired_kl,
            "max_grad_norm": ppo.max_grad_norm,
            "value_loss_coef": ppo.value_loss_coef,
            "use_clipped_value_loss": True,
            "clip_param": ppo.clip_param,
        },
    }


def ppo_to_dict(ppo: PPOConfig) -> dict[str, Any]:
    return asdict(ppo)
