"""Checkpoints: plain tensors and JSON-like values only, so ``torch.load(weights_only=True)``
opens them. A checkpoint holds the actor (with its observation normaliser), the critic and the
optimiser state (for resuming), the environment and PPO configs, the skills it was trained on
and the observation layout; ``load_policy`` rebuilds a deterministic actor from it alone.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict

FORMAT = "tasknpoint-policy/1"


class CheckpointError(ValueError):
    """The file is not a readable studio checkpoint."""


def _plain(value: Any) -> Any:
    """Tuples -> lists, recursively (the checkpoint stays a tree of safe builtin types)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def build_checkpoint(*, iteration: int, actor: dict, critic: dict, optimizer: dict,
                     env_config: dict, ppo_config: dict, robot: str, skills: list[dict],
                     obs_layout: dict, num_actions: int, obs_dims: dict[str, int],
                     deployment: dict | None = None, init: dict | None = None) -> dict:
    """``deployment``: the robot profile as trained (skills.train.export.deployment_data);
    checkpoints written before it existed lack it and export with a note. ``init``: the
    checkpoint the run started from and how its inputs were grown (skills.train.grow), so a
    resumed run still reports it."""
    out = {
        "format": FORMAT,
        "iteration": int(iteration),
        "actor_state_dict": actor,
        "critic_state_dict": critic,
        "optimizer_state_dict": optimizer,
        "env_config": _plain(env_config),
        "ppo_config": _plain(ppo_config),
        "robot": robot,
        "skills": _plain(skills),
        "obs_layout": _plain(obs_layout),
        "num_actions": int(num_actions),
        "obs_dims": dict(obs_dims),
    }
    if deployment is not None:
        out["deployment"] = _plain(deployment)
    if init is not None:
        out["init"] = _plain(init)
    return out


def load_checkpoint(path: str | Path) -> dict:
    """Open a checkpoint safely (no pickled code) and check its format."""
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # unpickling errors, zip errors, missing file
        raise CheckpointError(f"not a readable checkpoint: {exc}") from exc
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"not a studio checkpoint (format {FORMAT!r} expected)")
    return ckpt


def actor_model(ckpt: dict) -> torch.nn.Module:
    """The actor as rsl-rl-lib's MLPModel, weights and normaliser loaded, in eval mode."""
    from rsl_rl.models import MLPModel

    from skills.train.config import PPOConfig, runner_cfg

    ppo = PPOConfig(**ckpt["ppo_config"])
    cfg = runner_cfg(ppo, seed=0)["actor"]
    dims = ckpt["obs_dims"]
    obs = TensorDict({"actor": torch.zeros(1, dims["actor"])}, batch_size=[1])
    model = MLPModel(obs, {"actor": ["actor"]}, "actor", ckpt["num_actions"],
                     hidden_dims=cfg["hidden_dims"], activation=cfg["activation"],
                     obs_normalization=cfg["obs_normalization"],
                     distribution_cfg=cfg["distribution_cfg"])
    model.load_state_dict(ckpt["actor_state_dict"])
    model.eval()
    return model


def load_policy(path: str | Path):
    """(policy, env config): ``policy(actor_obs [N, D]) -> actions [N, J]``, deterministic."""
    from skills.env.config import EnvConfig

    ckpt = load_checkpoint(path)
    module = actor_model(ckpt).as_jit()
    module.eval()

    def policy(obs: torch.Tensor) -> torch.Tensor:
        with torch.inference_mode():
            return module(obs)

    policy.meta = {k: ckpt[k] for k in ("iteration", "robot", "skills", "obs_layout")}
    return policy, EnvConfig.from_dict(ckpt["env_config"])


def export_onnx(checkpoint: str | Path, out_path: str | Path) -> Path:
    """Export the deterministic actor to ONNX with deployment metadata (skills.train.export)."""
    from skills.train.export import export_onnx as export

    return export(checkpoint, out_path)
