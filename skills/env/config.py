"""Configuration dataclasses of the training environment (mjlab style: plain, typed, defaulted).

Every number the task uses lives here so that a training job's config fully describes its
environment, and a checkpoint can carry it (``to_dict``/``from_dict``) for evaluation. The
reward, termination, observation and outcome terms are declared here as tables
(``skills.env.terms``): adding a term is its function and one entry.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any, Literal

from skills.env import observations, outcomes, rewards, terminations
from skills.env.terms import (
    ObservationTermCfg,
    OutcomeTermCfg,
    RewardTermCfg,
    TermCfg,
    TerminationTermCfg,
    term_from_dict,
    term_to_dict,
)


def default_rewards() -> dict[str, RewardTermCfg]:
    """BeyondMimic's imitation terms and TaskNPoint's window-gated target terms.

    Position pays the window's closest approach once (rewards.closest_approach_gain), so its
    weights are per motion, not per frame (per frame, 10/20 over a 5-frame window plateaued at
    9 cm on the fixed-root forehand); the imitation terms sum to 5 per frame."""
    R = RewardTermCfg
    return {
        "anchor_pos": R(rewards.anchor_pos, {"std": 0.3}, weight=0.5),
        "anchor_ori": R(rewards.anchor_ori, {"std": 0.4}, weight=0.5),
        "body_pos": R(rewards.body_pos, {"std": 0.3}, weight=1.0),
        "body_ori": R(rewards.body_ori, {"std": 0.4}, weight=1.0),
        "body_lin_vel": R(rewards.body_lin_vel, {"std": 1.0}, weight=1.0),
        "body_ang_vel": R(rewards.body_ang_vel, {"std": 3.14}, weight=1.0),
        "action_rate": R(rewards.action_rate, weight=-0.1),
        # soft: the fraction of the joint range before the limit penalty starts
        "joint_limit": R(rewards.joint_limit, {"soft": 0.95}, weight=-10.0),
        "self_collision": R(rewards.self_collision, weight=-10.0),
        # coarse: a gradient from tens of cm away; fine: pays for the last centimetres
        "target_pos": R(rewards.target_pos, {"std": 0.3}, weight=30.0),
        "target_pos_fine": R(rewards.target_pos, {"std": 0.05}, weight=60.0),
        "target_dir": R(rewards.target_dir, {"std": 0.5}, weight=1.0),  # radians
        "target_axis": R(rewards.target_axis, {"std": 0.5}, weight=1.0),
    }


def default_terminations() -> dict[str, TerminationTermCfg]:
    """BeyondMimic's early terminations: an end effector, the anchor's height or its tilt
    far off the reference (the last two only with a floating base)."""
    T = TerminationTermCfg
    floating = ("floating",)
    return {
        # the link's height follows its target while it aims (GSR targets reach 0.5 m off)
        "end_effector_height": T(terminations.end_effector_height,
                                 {"threshold": 0.25, "follow_target": True}),
        "anchor_height": T(terminations.anchor_height, {"threshold": 0.25}, roots=floating),
        "anchor_ori": T(terminations.anchor_ori, {"threshold": 0.8}, roots=floating),
    }


def default_observations() -> dict[str, dict[str, ObservationTermCfg]]:
    """The actor's observations, and the critic's: the actor's plus privileged state."""
    O = ObservationTermCfg  # noqa: E741 - mjlab's spelling of the term class
    ob = observations
    actor = {
        "joint_pos_rel": O(ob.joint_pos_rel), "joint_vel": O(ob.joint_vel),
        "base_ang_vel": O(ob.base_ang_vel), "projected_gravity": O(ob.projected_gravity),
        "prev_action": O(ob.last_action), "ref_joint_pos_next": O(ob.ref_joint_pos_next),
        "ref_joint_vel_next": O(ob.ref_joint_vel_next),
        "ref_anchor_pos_rel": O(ob.ref_anchor_pos_rel),
        "ref_anchor_ori_6d": O(ob.ref_anchor_ori_6d), "skill_onehot": O(ob.skill_onehot),
        "target_pos_anchor": O(ob.target_pos_anchor),
        "target_dir_anchor": O(ob.target_dir_anchor),
        "target_axis_anchor": O(ob.target_axis_anchor), "target_offset": O(ob.target_offset),
        "time_to_contact": O(ob.time_to_contact), "in_window": O(ob.in_window),
    }
    critic = {**actor, "body_pos_anchor": O(ob.body_pos_anchor),
              "body_ori_6d": O(ob.body_ori_6d), "base_lin_vel": O(ob.base_lin_vel)}
    return {"actor": actor, "critic": copy.deepcopy(critic)}


def default_outcomes() -> dict[str, OutcomeTermCfg]:
    """What each motion's record holds; ``success`` is TaskNPoint's point-target rule."""
    C = OutcomeTermCfg
    return {
        "target_error": C(outcomes.target_error),
        "dist_at_contact_time": C(outcomes.dist_at_contact_time),
        "fallen": C(outcomes.fallen, kind="bool"),
        # m: the link within this of the target inside the window
        "success": C(outcomes.point_target, {"tol": 0.1}, kind="bool"),
        "target": C(outcomes.target),
        "decided": C(outcomes.decided, kind="bool"),
    }


# SkillMimic's HOI reward sensitivities: the released configuration (the default) and the
# paper's table 6 (object position 20 and a third contact edge; ours is body-floor, which the
# contact sensors measure, where the paper's table names a body-hands edge)
HOI_LAMBDAS: dict[str, dict[str, float]] = {
    "released": {"lambda_p": 20.0, "lambda_r": 20.0, "lambda_op": 1.0, "lambda_ig": 20.0,
                 "lambda_hands": 5.0, "lambda_body": 5.0, "lambda_floor": 0.0},
    "paper": {"lambda_p": 20.0, "lambda_r": 20.0, "lambda_op": 20.0, "lambda_ig": 20.0,
              "lambda_hands": 5.0, "lambda_body": 5.0, "lambda_floor": 5.0},
}
REWARD_MODES = ("additive", "hoi")


def hoi_rewards(variant: str = "released") -> dict[str, RewardTermCfg]:
    """SkillMimic's multiplicative HOI reward as the only term (``HOI_LAMBDAS``)."""
    if variant not in HOI_LAMBDAS:
        raise ValueError(f"unknown HOI variant {variant!r} (known: {sorted(HOI_LAMBDAS)})")
    return {"hoi": RewardTermCfg(rewards.hoi, dict(HOI_LAMBDAS[variant]), weight=5.0)}


def object_rewards() -> dict[str, RewardTermCfg]:
    """What an object adds to the additive mode: tracking the reference object, and its
    contact flag (weights beside the imitation terms' 5 per frame)."""
    R = RewardTermCfg
    return {"object_pos": R(rewards.object_pos, {"std": 0.3}, weight=3.0),
            "object_contact": R(rewards.object_contact, weight=1.0)}


def object_observations() -> dict[str, dict[str, ObservationTermCfg]]:
    """What an object adds to each group: its state and the hands' contacts; the critic also
    sees the reference object."""
    O = ObservationTermCfg  # noqa: E741
    ob = observations
    actor = {"object_state": O(ob.object_state), "hand_contacts": O(ob.hand_contacts)}
    return {"actor": actor,
            "critic": {**copy.deepcopy(actor), "ref_object_state": O(ob.ref_object_state)}}


def object_outcomes() -> dict[str, OutcomeTermCfg]:
    """The object success rules (SkillMimic, section 3.4) and object errors in each record."""
    C = OutcomeTermCfg
    return {
        "pickup": C(outcomes.pickup, {"height": 1.0}, kind="bool"),
        "layup": C(outcomes.layup, {"tol": 0.1, "root_height": 0.5}, kind="bool"),
        "dribble": C(outcomes.dribble),
        "placed": C(outcomes.placed, {"tol": 0.1}, kind="bool"),
        "object_error": C(outcomes.object_error),
        "object_max_height": C(outcomes.object_max_height),
    }


def with_object(cfg: EnvConfig, reward_mode: str = "additive",
                hoi_variant: str = "released") -> EnvConfig:
    """The config of a library with an object, changed in place: the object observations and
    outcomes declared, SkillMimic's HOI reward in ``hoi`` mode (otherwise the additive
    imitation and target terms and ``object_rewards``), and one motion per episode (the
    object is reset with the robot, so a chained motion would start with the object wherever
    the last one left it)."""
    if reward_mode not in REWARD_MODES:
        raise ValueError(f"unknown reward mode {reward_mode!r} (known: {list(REWARD_MODES)})")
    if reward_mode == "hoi":
        cfg.rewards = hoi_rewards(hoi_variant)
    else:
        cfg.rewards.update(object_rewards())
    for group, terms in object_observations().items():
        cfg.observations[group].update(terms)
    cfg.outcomes.update(object_outcomes())
    cfg.commands.chain = False
    return cfg


@dataclass
class TerminationConfig:
    """The episode length and the early terminations."""

    episode_s: float = 10.0
    terms: dict[str, TerminationTermCfg] = field(default_factory=default_terminations)


@dataclass
class RandomizationConfig:
    """Domain randomisation ranges; a zero range disables that randomisation."""

    push_interval_s: tuple[float, float] = (1.0, 3.0)
    push_vel: float = 0.5  # m/s, uniform in [-v, v] on the base x/y velocity
    com_offset: float = 0.025  # m, uniform per axis on the anchor body's centre of mass
    encoder_bias: float = 0.01  # rad, uniform per joint, per episode
    foot_friction: tuple[float, float] = (0.6, 1.2)  # multiplies the foot geoms' friction
    model_variants: int = 16  # distinct randomised models shared by the envs

    def disable(self) -> None:
        """No pushes, centre-of-mass offset or encoder bias, nominal foot friction: the
        deterministic physics evaluations replay."""
        self.push_vel = self.com_offset = self.encoder_bias = 0.0
        self.foot_friction = (1.0, 1.0)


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
    # residual mode: the PD target leads the reference pose by kd / kp times its joint
    # velocity, so the servo pulls with kp (q_ref - q) + kd (qd_ref - qd) and follows a moving
    # reference instead of damping it toward rest (a humanoid knee's kd / kp is 0.21 s: a
    # 2 rad/s squat lags 0.4 rad with the reference pose alone). Configs of earlier code lack
    # the field and load without it (``from_dict``).
    velocity_feedforward: bool = True
    # residual mode: the PD target also carries the torque the reference needs,
    # tau / kp, tau the reference's inverse dynamics (MuJoCo's mj_inverse on the training
    # model, capped at the effort limit). Soft servos cannot follow a fast motion on a lead
    # alone: the G1's 14 Nm/rad arm servos need 0.28 rad of residual at the 95th percentile to
    # follow its recorded throw, a correction the policy would first have to learn for every
    # frame. On a floating base the soles the reference has on the floor push back, and the
    # stance legs' tau carries that load (``skills.plausibility.stance_torques``).
    torque_feedforward: bool = False
    # residual mode: the PD target also carries the joint offset that moves the interaction
    # link from its nominal contact point onto the target (IK solutions on a lattice over the
    # GSR region at the nominal contact frame, the root held, interpolated:
    # ``skills.env.target_lead``), faded in over ``target_feedforward_ramp_s`` before the
    # target time, held through the window and faded out after it. The G1's soft arm servos
    # need up to 3 units of residual for its goal region's targets (0.65 rad), a
    # target-dependent correction that 1400 PPO iterations did not find (SR 0.48, 10.9 cm;
    # 0.25 with zero actions); this lead alone hits all of them (1.7 cm,
    # ``benchmarks/bench_reach.py``). The policy still sees its target, earns the target
    # rewards and corrects what the lead misses.
    target_feedforward: bool = False
    target_feedforward_ramp_s: float = 0.6
    # ... less the root's drift from the aligned reference (motion coordinates): the gain moves
    # the link relative to the root, so a floating base that wandered 10 cm before the window
    # (the kick's pelvis, ``benchmarks/bench_drift.py``) aims from where it is. A fixed root
    # does not drift (the term is skipped there).
    target_feedforward_drift: bool = True
    nthread: int = 0  # physics threads; 0 = one per CPU core
    # physics: C MuJoCo ("mujoco", skills.env.backend) or MuJoCo Warp ("mjwarp",
    # skills.env.warp_backend: all envs in one batched model, on warp's device ``warp_device``,
    # "cpu" for correctness checks or "cuda:0")
    backend: Literal["mujoco", "mjwarp"] = "mujoco"
    warp_device: str = "cpu"
    seed: int = 0
    device: str = "cpu"
    # compile the step's fused task function ahead of time (skills.env.kernels.AotStep): about
    # a minute once per env configuration (cached on disk), then a fraction of the per-step
    # task time; falls back to torch.compile, then to eager code, if that is not possible
    compile: bool = False
    # a free object in the scene of a library that has none (its skills park it): the
    # incoming ball of a throw evaluation (``skills.throws``), ``SkillObject`` layout
    scene_object: dict[str, Any] | None = None
    # sense each skill link's subtree against the object too (the "contacts" block gets one
    # pair per link after ``schema.CONTACT_PAIRS``): a throw's hit is the link's contact
    link_contacts: bool = False
    rewards: dict[str, RewardTermCfg] = field(default_factory=default_rewards)
    terminations: TerminationConfig = field(default_factory=TerminationConfig)
    observations: dict[str, dict[str, ObservationTermCfg]] = field(
        default_factory=default_observations)
    outcomes: dict[str, OutcomeTermCfg] = field(default_factory=default_outcomes)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    commands: CommandConfig = field(default_factory=CommandConfig)

    @property
    def step_dt(self) -> float:
        return self.sim_dt * self.decimation

    def to_dict(self) -> dict[str, Any]:
        """Plain data (term functions by ``module:name``), as checkpoints store it."""
        return _to_dict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EnvConfig:
        """The config of a dict from ``to_dict``, or from the code before the term tables
        (flat ``<term>_weight`` / ``<term>_std`` rewards, termination thresholds and
        ``commands.success_tol``: their values land in the default terms)."""
        d = dict(d)
        d.setdefault("velocity_feedforward", False)  # what the code before the field did
        rewards = d.pop("rewards", None)
        observations = d.pop("observations", None)
        outcomes = d.pop("outcomes", None)
        terms = dict(d.pop("terminations", None) or {})
        success_tol = (d.get("commands") or {}).get("success_tol")
        if success_tol is not None:
            d["commands"] = {k: v for k, v in d["commands"].items() if k != "success_tol"}
        cfg = _from_dict(cls, d)
        if rewards is not None:
            if rewards and all(isinstance(v, dict) for v in rewards.values()):
                cfg.rewards = {k: term_from_dict(RewardTermCfg, v) for k, v in rewards.items()}
            else:  # the flat form of the code before the term tables
                apply_reward_overrides(cfg.rewards, rewards)
        if observations is not None:
            cfg.observations = {g: {k: term_from_dict(ObservationTermCfg, v)
                                    for k, v in group.items()}
                                for g, group in observations.items()}
        if outcomes is not None:
            cfg.outcomes = {k: term_from_dict(OutcomeTermCfg, v) for k, v in outcomes.items()}
        if success_tol is not None:
            cfg.outcomes["success"].params["tol"] = float(success_tol)
        if "episode_s" in terms:
            cfg.terminations.episode_s = float(terms.pop("episode_s"))
        if "terms" in terms:
            cfg.terminations.terms = {k: term_from_dict(TerminationTermCfg, v)
                                      for k, v in terms.pop("terms").items()}
        # the earlier form: each default termination's threshold under the term's name (that
        # code measured every end effector against its reference height alone)
        for key, value in terms.items():
            if key not in cfg.terminations.terms:
                raise ValueError(f"unknown TerminationConfig keys: [{key!r}]")
            cfg.terminations.terms[key].params["threshold"] = float(value)
            if key == "end_effector_height":
                cfg.terminations.terms[key].params["follow_target"] = False
        return cfg


# reward setting names of the code before the term tables that are not <term>_<param>
_REWARD_ALIASES = {"soft_joint_limit": ("joint_limit", "soft")}


def reward_setting_names(rewards: dict[str, RewardTermCfg]) -> list[str]:
    """The flat override names the declared reward terms accept: ``<term>_weight`` and
    ``<term>_<param>`` for each parameter (e.g. ``target_pos_std``)."""
    names = []
    for name, cfg in rewards.items():
        names.append(f"{name}_weight")
        names.extend(f"{name}_{p}" for p in cfg.params)
    names.extend(a for a, (t, p) in _REWARD_ALIASES.items()
                 if t in rewards and p in rewards[t].params)
    return sorted(names)


def _reward_setting(rewards: dict[str, RewardTermCfg], key: str) -> tuple[str, str]:
    if key in _REWARD_ALIASES and _REWARD_ALIASES[key][0] in rewards:
        return _REWARD_ALIASES[key]
    # the longest declared term name that prefixes the key (target_pos_fine_std)
    for name in sorted(rewards, key=len, reverse=True):
        if key.startswith(name + "_"):
            param = key[len(name) + 1:]
            if param == "weight" or param in rewards[name].params:
                return name, param
    raise ValueError(f"unknown reward setting {key!r} (known: "
                     f"{reward_setting_names(rewards)})")


def apply_reward_overrides(rewards: dict[str, RewardTermCfg], values: dict[str, Any]) -> None:
    """Set flat reward settings (``{"target_pos_weight": 4.0}``) on the declared terms, in
    place; an unknown name is refused with the list of known ones."""
    for key, value in values.items():
        name, param = _reward_setting(rewards, key)
        if param == "weight":
            rewards[name].weight = float(value)
        else:
            rewards[name].params[param] = float(value)


def _to_dict(obj: Any) -> Any:
    if isinstance(obj, TermCfg):
        return term_to_dict(obj)
    if is_dataclass(obj):
        return {f.name: _to_dict(getattr(obj, f.name)) for f in fields(obj)}
    if isinstance(obj, dict):
        return {k: _to_dict(v) for k, v in obj.items()}
    if isinstance(obj, tuple):
        return tuple(_to_dict(v) for v in obj)
    return obj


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
