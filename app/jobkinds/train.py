"""The ``train`` job kind: goal-conditioned PPO on a library of skills of one robot.

The worker side is worker/handlers/train.py (skills.train.runner.Trainer). Every number is
bounded and finite; reward settings are named after the declared reward terms
(``<term>_weight``, ``<term>_<param>``: skills.env.config.reward_setting_names).
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator
from sqlalchemy.orm import Session

from app.errors import Unprocessable
from storage.models import Checkpoint, Motion, Skill
from storage.queue import Needs

KIND = "train"
MAX_SKILLS = 64

_num = dict(allow_inf_nan=False)


class PPOSettings(BaseModel):
    """rsl-rl-lib PPO settings (skills.train.config.PPOConfig)."""

    model_config = ConfigDict(extra="forbid")

    num_steps_per_env: int = Field(24, ge=2, le=512)
    num_learning_epochs: int = Field(5, ge=1, le=50)
    num_mini_batches: int = Field(4, ge=1, le=256)
    learning_rate: float = Field(1e-3, gt=0, le=1.0, **_num)
    schedule: Literal["adaptive", "fixed"] = "adaptive"
    gamma: float = Field(0.99, ge=0.0, le=1.0, **_num)
    lam: float = Field(0.95, ge=0.0, le=1.0, **_num)
    entropy_coef: float = Field(0.005, ge=0.0, le=1.0, **_num)
    entropy_coef_final: float | None = Field(
        None, ge=0.0, le=1.0, description="anneal entropy_coef linearly to this over the first "
        "entropy_anneal_iterations (none: constant)", **_num)
    entropy_anneal_iterations: int = Field(0, ge=0, le=100_000)
    desired_kl: float = Field(0.01, gt=0.0, le=1.0, **_num)
    max_grad_norm: float = Field(1.0, gt=0.0, le=100.0, **_num)
    value_loss_coef: float = Field(1.0, ge=0.0, le=100.0, **_num)
    clip_param: float = Field(0.2, gt=0.0, le=1.0, **_num)
    init_noise_std: float = Field(1.0, gt=0.0, le=10.0, **_num)
    actor_hidden_dims: list[int] = Field(default_factory=lambda: [512, 256, 128],
                                         min_length=1, max_length=6)
    critic_hidden_dims: list[int] = Field(default_factory=lambda: [512, 256, 128],
                                          min_length=1, max_length=6)

    @field_validator("actor_hidden_dims", "critic_hidden_dims")
    @classmethod
    def _dims(cls, v: list[int]) -> list[int]:
        if any(d < 1 or d > 4096 for d in v):
            raise ValueError("hidden layer sizes must be in 1..4096")
        return v


class Randomization(BaseModel):
    """Ranges of the domain randomisation (0 disables a term)."""

    model_config = ConfigDict(extra="forbid")

    push_interval_s: tuple[float, float] = Field((1.0, 3.0))
    push_vel: float = Field(0.5, ge=0.0, le=5.0, **_num)
    com_offset: float = Field(0.025, ge=0.0, le=0.2, **_num)
    encoder_bias: float = Field(0.01, ge=0.0, le=0.2, **_num)
    foot_friction: tuple[float, float] = Field((0.6, 1.2))
    model_variants: int = Field(16, ge=1, le=256)

    @field_validator("push_interval_s", "foot_friction")
    @classmethod
    def _range(cls, v: tuple[float, float]) -> tuple[float, float]:
        import math

        lo, hi = v
        if not (math.isfinite(lo) and math.isfinite(hi)) or lo <= 0 or hi < lo or hi > 100:
            raise ValueError("must be a range [low, high] with 0 < low <= high <= 100")
        return v


def _reward_names(mode: str = "additive") -> list[str]:
    from skills.env.config import default_rewards, hoi_rewards, reward_setting_names

    return reward_setting_names(hoi_rewards() if mode == "hoi" else default_rewards())


class Config(BaseModel):
    """What the coach chooses when training a policy for some skills."""

    model_config = ConfigDict(extra="forbid")

    robot: str | None = Field(None, min_length=1, max_length=100,
                              description="all skills are for it (default: the skills' robot)")
    num_envs: int = Field(64, ge=1, le=4096)
    iterations: int = Field(100, ge=1, le=100_000)
    seed: int = Field(0, ge=0, le=2**31 - 1)
    backend: Literal["mujoco", "mjwarp"] = Field(
        "mujoco", description="physics: C MuJoCo, or MuJoCo Warp on the GPU ('mjwarp' needs "
        "device 'cuda' and a worker that has mujoco_warp)")
    device: Literal["cpu", "cuda"] = Field("cpu", description="'cuda': only a worker that "
                                           "registered a GPU claims the job")
    min_gpu_memory_mib: int | None = Field(None, ge=1, le=10_000_000, description="with "
                                           "device 'cuda': the worker needs a GPU this large")
    gpus: int = Field(1, ge=1, le=64, description="train on this many GPUs of one worker, one "
                      "process each (rsl-rl-lib's multi-GPU PPO); more than 1 needs device "
                      "'cuda' and a worker with that many GPUs")
    root: Literal["floating", "fixed"] = "floating"
    action_mode: Literal["default", "residual"] = "default"
    action_scale: float = Field(1.0, gt=0.0, le=10.0, **_num)
    residual_action_scale: float = Field(0.1, gt=0.0, le=2.0, description="rad per unit "
                                         "action on every joint in residual mode", **_num)
    velocity_feedforward: bool = Field(True, description="residual mode: the PD target leads "
                                       "the reference pose by kd / kp times its joint "
                                       "velocity, so the servos follow a moving reference")
    torque_feedforward: bool = Field(False, description="residual mode: the PD target also "
                                     "carries the reference's inverse-dynamics torque / kp, so "
                                     "soft servos (the G1's arms) follow a fast reference; on "
                                     "a floating base the planted legs' torque includes the "
                                     "floor's push that holds the body up")
    target_feedforward: bool = Field(False, description="residual mode: the PD target also "
                                     "carries the joint offset that moves the interaction link "
                                     "onto its target (IK solutions on a lattice over the goal "
                                     "region twice as wide, interpolated), faded in before the "
                                     "target time, so soft servos aim from the first iteration")
    target_feedforward_ramp_s: float = Field(0.6, gt=0.0, le=5.0, description="s over which "
                                             "that offset fades in before the target time and "
                                             "out after the window", **_num)
    target_feedforward_drift: bool = Field(True, description="that offset less the root's "
                                           "drift from the reference, so a floating base that "
                                           "wandered aims from where it is")
    episode_s: float = Field(10.0, ge=0.5, le=120.0, **_num)
    chain: bool = True
    checkpoint_interval: int = Field(50, ge=1, le=100_000)
    eval_interval: int | None = Field(
        None, ge=0, le=100_000, description="every this many iterations (and at the last) a "
        "deterministic evaluation like an Evaluate job's is logged as eval/success_rate, "
        "eval/target_error_m, eval/fall_rate; default: the checkpoint interval; 0 disables")
    eval_episodes: int = Field(16, ge=0, le=256, description="goal-region targets per skill "
                               "of that evaluation (fixed seed, so successive ones compare); "
                               "0 disables it")
    max_minutes: float | None = Field(None, gt=0.0, le=10_080.0, description="wall-clock "
                                      "budget in minutes: training stops after it with a "
                                      "final checkpoint and succeeds", **_num)
    nthread: int = Field(0, ge=0, le=256, description="physics threads; 0 = one per core")
    solver_iterations: int = Field(0, ge=0, le=1000, description="constraint-solver "
                                   "iteration cap of the physics; 0 = the robot model's own")
    solver_ls_iterations: int = Field(0, ge=0, le=1000, description="line-search iteration "
                                      "cap; 0 = the robot model's own")
    compile: bool = Field(False, description="torch.compile the per-step task math (a one-off "
                          "compile of ~30 s; worth it for long runs)")
    success_tol: float = Field(0.1, gt=0.0, le=2.0, **_num)
    reward_mode: Literal["additive", "hoi"] = Field(
        "additive", description="skills with an object: 'additive' (imitation + window-gated "
        "target terms) or 'hoi' (SkillMimic's multiplicative interaction reward)")
    hoi_variant: Literal["released", "paper"] = Field(
        "released", description="the HOI reward's sensitivities: SkillMimic's released "
        "configuration or the paper's table")
    init_checkpoint_id: int | None = Field(
        None, ge=1, le=2**31 - 1, description="start from this checkpoint's weights (of any "
        "job, same robot); its skills must be among this job's, new skills grow its inputs")
    ppo: PPOSettings = Field(default_factory=PPOSettings)
    rewards: dict[str, float] = Field(
        default_factory=dict, description="overrides of the declared reward terms' weights and "
        "parameters (<term>_weight, <term>_<param>), e.g. {\"target_pos_weight\": 4.0}")
    randomization: Randomization = Field(default_factory=Randomization)

    @field_validator("min_gpu_memory_mib")
    @classmethod
    def _gpu_memory(cls, v: int | None, info: ValidationInfo) -> int | None:
        if v is not None and info.data.get("device") != "cuda":
            raise ValueError("min_gpu_memory_mib applies to device 'cuda' only")
        return v

    @model_validator(mode="after")
    def _backend(self) -> Config:
        if self.backend == "mjwarp" and self.device != "cuda":
            raise ValueError("backend 'mjwarp' needs device 'cuda' (warp's CPU device is for "
                             "correctness tests only)")
        return self

    @model_validator(mode="after")
    def _torque_feedforward(self) -> Config:
        if self.torque_feedforward and self.action_mode != "residual":
            raise ValueError("torque_feedforward needs action_mode 'residual' (the torque is "
                             "added to the reference pose's targets)")
        return self

    @model_validator(mode="after")
    def _target_feedforward(self) -> Config:
        if self.target_feedforward and self.action_mode != "residual":
            raise ValueError("target_feedforward needs action_mode 'residual' (the offset is "
                             "added to the reference pose's targets)")
        return self

    @field_validator("gpus")
    @classmethod
    def _gpus(cls, v: int, info: ValidationInfo) -> int:
        if v > 1 and info.data.get("device") != "cuda":
            raise ValueError("gpus > 1 needs device 'cuda' (one process per GPU)")
        return v

    @field_validator("rewards")
    @classmethod
    def _rewards(cls, v: dict[str, float], info: ValidationInfo) -> dict[str, float]:
        import math

        known = _reward_names(info.data.get("reward_mode", "additive"))
        unknown = sorted(set(v) - set(known))
        if unknown:
            raise ValueError(f"unknown reward settings {unknown} (known: {known})")
        for k, x in v.items():
            if not math.isfinite(x) or abs(x) > 1000:
                raise ValueError(f"reward setting {k} must be finite and at most 1000 in size")
            if (k.endswith(("_std", "_soft")) or k == "soft_joint_limit") and x <= 0:
                raise ValueError(f"reward setting {k} must be positive")
        return v


def needs(config: dict[str, Any]) -> Needs:
    """The usual needs (device, backend, GPU memory) and the GPU count ``gpus``."""
    from dataclasses import replace

    from app.jobkinds import config_needs

    return replace(config_needs(config), gpus=int(config.get("gpus", 1)))


def check(session: Session, skill_ids: list[int], config: dict[str, Any]) -> None:
    """Skills exist, are of the configured robot and have motions; the robot is available."""
    if not skill_ids:
        raise Unprocessable("a train job needs at least one skill (skill_ids)")
    if len(skill_ids) > MAX_SKILLS:
        raise Unprocessable(f"at most {MAX_SKILLS} skills per train job")
    if len(set(skill_ids)) != len(skill_ids):
        raise Unprocessable("skill_ids has duplicates")
    from skills.robots import list_robots

    if config.get("robot") is None:  # the skills say which robot; the stored config records it
        first = session.get(Skill, skill_ids[0])
        if first is None:
            raise Unprocessable(f"skill {skill_ids[0]} does not exist")
        config["robot"] = first.robot
    robots = {r["name"]: r for r in list_robots()}
    robot = robots.get(config["robot"])
    if robot is None:
        raise Unprocessable(f"unknown robot {config['robot']!r} (known: {', '.join(robots)})")
    if not robot["available"]:
        raise Unprocessable(f"robot {config['robot']!r} is not available: {robot['reason']}")
    objects = 0
    for sid in skill_ids:
        skill = session.get(Skill, sid)
        if skill is None:
            raise Unprocessable(f"skill {sid} does not exist")
        objects += (skill.object or {}).get("kind", "none") != "none"
        if skill.robot != config["robot"]:
            raise Unprocessable(f"skill {sid} ({skill.name!r}) is for robot {skill.robot!r}, "
                                f"not {config['robot']!r}")
        if not skill.nominal:
            raise Unprocessable(f"skill {sid} has no nominal interaction")
        if session.get(Motion, skill.motion_id) is None:
            raise Unprocessable(f"skill {sid}: motion {skill.motion_id} does not exist")
    if config.get("reward_mode") == "hoi" and not objects:
        raise Unprocessable("reward_mode: 'hoi' rewards the interaction with an object, and "
                            f"none of the skills {skill_ids} has one")
    init = config.get("init_checkpoint_id")
    if init is not None:
        _check_init(session.get(Checkpoint, init), init, skill_ids, config["robot"])


def _check_init(ckpt: Checkpoint | None, cid: int, skill_ids: list[int], robot: str) -> None:
    """What the checkpoint's row tells cheaply; the worker checks the file itself."""
    if ckpt is None:
        raise Unprocessable(f"init_checkpoint_id: checkpoint {cid} does not exist")
    meta = ckpt.meta or {}
    if meta.get("robot") not in (None, robot):
        raise Unprocessable(f"init_checkpoint_id: checkpoint {cid} was trained on robot "
                            f"{meta['robot']!r}; this job trains {robot!r}")
    missing = [s for s in meta.get("skill_ids") or [] if s not in skill_ids]
    if missing:
        raise Unprocessable(f"init_checkpoint_id: checkpoint {cid} was trained on skills "
                            f"{missing} that this job's skill_ids lack (a continued job keeps "
                            "every skill of its checkpoint)")
