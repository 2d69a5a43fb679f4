"""Configuration dataclasses of the training environment (mjlab style: plain, typed, defaulted).

Every number the task uses lives here so that a training job's config fully describes its
environment, and a checkpoint can carry it (``to_dict``/``from_dict``) for evaluation.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, is_dataclass
from typing import Any, Literal


@dataclass
class RewardConfig:
    """Weights and widths of the reward terms (issue 4 / BeyondMimic defaults)."""

    anchor_pos_weight: float = 0.5
    anchor_pos_std: float = 0.3
    anchor_ori_weight: float = 0.5
    anchor_ori_std: float = 0.4
    body_pos_weight: float = 1.0
    body_pos_std: float = 0.3
    body_ori_weight: float = 1.0
    body_ori_std: float = 0.4
    body_lin_vel_weight: float = 1.0
    body_lin_vel_std: float = 1.0
    body_ang_vel_weight: float = 1.0
    body_ang_vel_std: float = 3.14
    action_rate_weight: float = -0.1
    joint_limit_weight: float = -10.0
    self_collision_weight: float = -10.0
    # target terms, active only while the phase is inside the interaction window. Position
    # pays the window's closest approach once (rewards.closest_approach_gain), so its weights
    # are per motion, not per frame (per frame, 10/20 over a 5-frame window plateaued at
    # 9 cm on the fixed-root forehand); the imitation terms sum to 5 per frame.
    target_pos_weight: float = 30.0
    target_pos_std: float = 0.3  # coarse: gives a gradient from tens of cm away
    target_pos_fine_weight: float = 60.0
    target_pos_fine_std: float = 0.05  # fine: pays for the last centimetres
    target_dir_weight: float = 1.0
    target_dir_std: float = 0.5  # radians
    target_axis_weight: float = 1.0
    target_axis_std: float = 0.5  # radians
    soft_joint_limit: float = 0.95  # fraction of the joint range before the limit penalty starts


@dataclass
class TerminationConfig:
    """Early terminations (BeyondMimic): anchor height/orientation or end-effector far off."""

    anchor_height: float = 0.25
    anchor_ori: float = 0.8  # |projected gravity z| difference
    end_effector_height: float = 0.25
    episode_s: float = 10.0


@dataclass
class RandomizationConfig:
    """Domain randomisation ranges; a zero range disables that randomisation."""

    push_interval_s: tuple[float, float] = (1.0, 3.0)
    push_vel: float = 0.5  # m/s, uniform in [-v, v] on the base x/y velocity
    com_offset: float = 0.025  # m, uniform per axis on the anchor body's centre of mass
    encoder_bias: float = 0.01  # rad, uniform per joint, per episode
    foot_friction: tuple[float, float] = (0.6, 1.2)  # multiplies the foot geoms' friction
    model_variants: int = 16  # distinct randomised models shared by the envs


@dataclass
class CommandConfig:
    """Reference motion sampling: RSI with failure-biased bins, chained motions."""

    adaptive_sampling: bool = True
    bin_s: float = 0.2  # width of a start-frame bin
    adaptive_uniform: float = 0.1  # share of uniform sampling mixed into the failure prior
    adaptive_alpha: float = 0.01  # EMA rate of the per-bin failure estimate
    rsi_in_window_fraction: float = 0.0  # not used by default; extra starts just before windows
    chain: bool = True
    chain_pause_s: float = 0.3  # the reference holds its last frame this long, then re-anchors
    time_to_contact_clip: float = 2.0
    success_tol: float = 0.1  # m: the link within this of the target inside the window


@dataclass
class EnvConfig:
    """The whole environment."""

    num_envs: int = 64
    sim_dt: float = 0.005
    decimation: int = 4
    # constraint-solver caps of the training model; 0 keeps the robot model's own (MuJoCo's
    # 100 / 50). mjlab's tracking task uses 10 / 20; on the G1 at 16 envs that measured the same
    # physics rate here (3758 vs 3683 env-steps/s), so the default stays MuJoCo's
    solver_iterations: int = 0
    solver_ls_iterations: int = 0
    root: Literal["floating", "fixed"] = "floating"
    action_mode: Literal["default", "residual"] = "default"
    action_scale: float = 1.0  # multiplies the robot profile's per-joint action scale
    # residual mode: one scale (rad per unit action) for every joint. The profile's
    # 0.25 * effort / kp gives ~0.02 rad on stiff arm joints, too little to reshape a swing.
    residual_action_scale: float = 0.1
    nthread: int = 0  # physics threads; 0 = one per CPU core
    seed: int = 0
    device: str = "cpu"
    # compile the step's fused task function ahead of time (skills.env.kernels.AotStep): about
    # a minute once per env configuration (cached on disk), then a fraction of the per-step
    # task time; falls back to torch.compile, then to eager code, if that is not possible
    compile: bool = False
    rewards: RewardConfig = field(default_factory=RewardConfig)
    terminations: TerminationConfig = field(default_factory=TerminationConfig)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    commands: CommandConfig = field(default_factory=CommandConfig)

    @property
    def step_dt(self) -> float:
        return self.sim_dt * self.decimation

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EnvConfig:
        return _from_dict(cls, d)


def _from_dict(cls: type, d: dict[str, Any]) -> Any:
    """Build a (nested) config dataclass from a dict, refusing unknown keys."""
    names = {f.name: f for f in fields(cls)}
    unknown = set(d) - set(names)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} keys: {sorted(unknown)}")
    kwargs: dict[str, Any] = {}
    defaults = cls()
    for key, value in d.items():
        current = getattr(defaults, key)
        if is_dataclass(current) and isinstance(value, dict):
            kwargs[key] = _from_dict(type(current), value)
        elif isinstance(current, tuple) and isinstance(value, list | tuple):
            kwargs[key] = tuple(value)
        else:
            kwargs[key] = value
    return cls(**kwargs)
