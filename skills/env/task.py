"""The goal-conditioned imitation task, written once in torch against ``MujocoBackend``.

One policy for a whole skill library: each env follows one skill's reference motion (started at
a failure-biased random frame, RSI), and is rewarded for imitating it and, only while the
reference phase is inside the skill's interaction window, for bringing the interaction link to
a target sampled from the skill's goal region at the (jittered) contact time. When a motion
ends the reference holds its last frame briefly, then a new skill and goal are drawn and the
reference is re-anchored to the robot's current position and heading (chained motions).

The class satisfies rsl-rl-lib's ``VecEnv`` (observation groups ``actor`` and ``critic``).
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from skills.env import kernels
from skills.env.backend import MujocoBackend, build_model
from skills.env.compiled import Kernels, Tables, register_state_layout
from skills.env.config import EnvConfig
from skills.env.kernels import EventConsts, StepConsts
from skills.env.math import (
    quat_apply_inverse,
    quat_to_mat,
)
from skills.env.schema import SensorLayout, block_spec
from skills.env.target_lead import lead_table
from skills.env.terms import bind
from skills.motion import Motion, MotionError
from skills.robots.base import Robot, RobotError
from skills.robots.scene import FLOOR_GEOM, OBJECT_BODY, OBJECT_GEOM, build_scene_spec
from skills.skill import OBJECT_LINK, Skill, SkillObject

# Every entry point runs in inference mode, so that all env tensors are inference tensors
# (no autograd bookkeeping per op, and one compiled variant of each kernel whatever the caller's
# grad mode). Code that writes env buffers in place does so inside ``torch.inference_mode()``.


def _inference(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Run ``fn`` in inference mode; entering it costs ~10 us a call, so not when the caller
    already is in it (the trainer steps the env inside inference mode)."""

    @functools.wraps(fn)
    def call(*args: Any, **kwargs: Any) -> Any:
        if torch.is_inference_mode_enabled():
            return fn(*args, **kwargs)
        with torch.inference_mode():
            return fn(*args, **kwargs)

    return call


@dataclass
class Reference:
    """All skills' reference motions resampled to the policy rate and stacked along time."""

    offset: torch.Tensor  # [K] first row of each skill
    length: torch.Tensor  # [K] rows of each skill
    joint_pos: torch.Tensor  # [T, J]
    joint_vel: torch.Tensor
    root_pos: torch.Tensor  # [T, 3]
    root_quat: torch.Tensor  # [T, 4]
    root_lin_vel: torch.Tensor
    root_ang_vel: torch.Tensor
    body_pos: torch.Tensor  # [T, B, 3]
    body_quat: torch.Tensor  # [T, B, 4]
    body_rot: torch.Tensor  # [T, B, 3, 3]
    body_lin_vel: torch.Tensor
    body_ang_vel: torch.Tensor


def row_frames(motion: Motion, step_dt: float) -> np.ndarray:
    """The motion's (fractional) frame at each policy step of its reference rows."""
    n = int(np.floor(motion.duration_s / step_dt + 1e-9)) + 1
    return np.minimum(np.arange(n) * step_dt * motion.fps, motion.num_frames - 1)


def _interp(arr: np.ndarray, f: np.ndarray) -> np.ndarray:
    i0 = np.floor(f).astype(int)
    i1 = np.minimum(i0 + 1, arr.shape[0] - 1)
    w = (f - i0).reshape(-1, *([1] * (arr.ndim - 1)))
    return arr[i0] * (1 - w) + arr[i1] * w


def _interp_quat(q: np.ndarray, f: np.ndarray) -> np.ndarray:
    i0 = np.floor(f).astype(int)
    i1 = np.minimum(i0 + 1, q.shape[0] - 1)
    a, b = q[i0], q[i1]
    sign = np.sign(np.sum(a * b, axis=-1, keepdims=True))
    sign[sign == 0] = 1
    w = (f - i0).reshape(-1, *([1] * (q.ndim - 1)))
    out = a * (1 - w) + b * sign * w
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


PARK = np.array([50.0, 0.0, 0.0])  # where a skill without the object keeps it, at rest


def library_object(skills: list[Skill]) -> SkillObject | None:
    """The one object of a library's scene (None: free-space skills only). Skills with an
    object must share its kind and size; the others park it out of reach."""
    found = [s for s in skills if s.object.kind != "none"]
    if not found:
        return None
    first = found[0]
    shape = (first.object.kind, first.object.radius, first.object.size)
    for s in found[1:]:
        if (s.object.kind, s.object.radius, s.object.size) != shape:
            raise ValueError(f"skills {first.name!r} and {s.name!r} have different objects "
                             f"({first.object.to_dict()} vs {s.object.to_dict()}): a library "
                             "trained together simulates one object")
    return first.object


@dataclass
class ObjectReference:
    """Every skill's reference object at the policy rate, stacked like ``Reference``."""

    pos: np.ndarray  # [T, 3]
    quat: np.ndarray  # [T, 4] wxyz
    lin_vel: np.ndarray  # [T, 3] world
    ang_vel: np.ndarray  # [T, 3] world
    contact: np.ndarray  # [T] the hands touch it (the demo's flag, or the window)


def resample_object(skills: list[Skill], motions: list[Motion], step_dt: float,
                    half_height: float) -> ObjectReference:
    """The object channel of each motion resampled like the body (``resample_reference``);
    a placed object (``SkillObject.position``) held still; a skill without the object keeps it
    parked. The contact flag is the motion's first contact channel, else "inside the
    interaction window"."""
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("pos", "quat", "lin_vel", "ang_vel",
                                                          "contact")}
    for skill, motion in zip(skills, motions, strict=True):
        f = row_frames(motion, step_dt)
        n = len(f)
        zero = np.zeros((n, 3))
        quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        obj = skill.object
        if obj.kind != "none" and motion.has_object:
            pos = _interp(motion.object_pos, f)
            if motion.object_quat is not None:
                quat = _interp_quat(motion.object_quat, f)
            lin = zero if motion.object_lin_vel is None else _interp(motion.object_lin_vel, f)
            ang = zero if motion.object_ang_vel is None else _interp(motion.object_ang_vel, f)
        else:
            place = PARK + [0, 0, half_height] if obj.kind == "none" else obj.position
            pos, lin, ang = np.tile(place, (n, 1)), zero, zero
        if obj.kind != "none" and motion.contact is not None and motion.contact.shape[1]:
            contact = _interp(motion.contact[:, 0], f) > 0.5
        else:
            lo, hi = skill.interaction.window
            contact = (f >= lo) & (f <= hi) & (obj.kind != "none")
        for k, v in zip(parts, (pos, quat, lin, ang, contact.astype(np.float64)), strict=True):
            parts[k].append(v)
    return ObjectReference(**{k: np.concatenate(v) for k, v in parts.items()})


def resample_reference(motions: list[Motion], bodies: list[str], step_dt: float,
                       device: str) -> Reference:
    """Linear (positions) / normalised-lerp (quaternions) resampling to the policy rate."""
    parts: dict[str, list[np.ndarray]] = {k: [] for k in (
        "joint_pos", "joint_vel", "root_pos", "root_quat", "root_lin_vel", "root_ang_vel",
        "body_pos", "body_quat", "body_lin_vel", "body_ang_vel")}
    offsets, lengths, start = [], [], 0
    for motion in motions:
        idx = [motion.body_index(b) for b in bodies]
        f = row_frames(motion, step_dt)
        n = len(f)
        parts["joint_pos"].append(_interp(motion.joint_pos, f))
        parts["joint_vel"].append(_interp(motion.joint_vel, f))
        parts["root_pos"].append(_interp(motion.root_pos, f))
        parts["root_quat"].append(_interp_quat(motion.root_quat, f))
        parts["root_lin_vel"].append(_interp(motion.root_lin_vel, f))
        parts["root_ang_vel"].append(_interp(motion.root_ang_vel, f))
        parts["body_pos"].append(_interp(motion.body_pos_w[:, idx], f))
        parts["body_quat"].append(_interp_quat(motion.body_quat_w[:, idx], f))
        parts["body_lin_vel"].append(_interp(motion.body_lin_vel_w[:, idx], f))
        parts["body_ang_vel"].append(_interp(motion.body_ang_vel_w[:, idx], f))
        offsets.append(start)
        lengths.append(n)
        start += n

    def cat(k: str) -> torch.Tensor:
        return torch.as_tensor(np.concatenate(parts[k]), dtype=torch.float32, device=device)

    arrays = {k: cat(k) for k in parts}
    return Reference(offset=torch.tensor(offsets, device=device),
                     length=torch.tensor(lengths, device=device),
                     body_rot=quat_to_mat(arrays["body_quat"]), **arrays)


def torque_offsets(robot: Robot, motions: list[Motion], step_dt: float, sim_dt: float,
                   fixed: bool = True) -> np.ndarray:
    """[rows, J] per reference row (``resample_reference``'s rows): the torque each joint
    needs to move as the reference does, capped at the servo's effort limit, over its servo's
    stiffness (rad). The fixed root is a mocap body: placed each substep, it exerts no inertial
    force (``skills.plausibility.reference_torques``). On a floating base the root moves as
    recorded and the soles the reference has on the floor carry it
    (``skills.plausibility.stance_torques``): the stance legs' share of the weight is in their
    offsets, which soft servos (the G1's) need to hold the body up at all."""
    from skills.plausibility import reference_torques, stance_torques

    kp = np.asarray(robot.kp, np.float64)
    effort = np.asarray(robot.effort_limit, np.float64)
    rows = []
    for motion in motions:
        tau = (reference_torques(robot, motion, sim_dt, root_still=True) if fixed
               else stance_torques(robot, motion, sim_dt)[0])
        rows.append(_interp(np.clip(tau, -effort, effort) / kp, row_frames(motion, step_dt)))
    return np.concatenate(rows)


class TaskEnv(VecEnv):
    """The vectorised TaskNPoint environment (one robot, a library of skills)."""

    @_inference
    def __init__(self, robot: Robot, skills: list[Skill], motions: list[Motion],
                 cfg: EnvConfig | None = None):
        self.cfg = cfg = cfg or EnvConfig()
        if not skills:
            raise ValueError("a training environment needs at least one skill")
        if len(skills) != len(motions):
            raise ValueError("one motion per skill is required")
        if cfg.torque_feedforward and cfg.action_mode != "residual":
            raise ValueError("torque_feedforward needs action_mode 'residual' (the torque is "
                             "added to the reference pose's targets)")
        if cfg.target_feedforward and cfg.action_mode != "residual":
            raise ValueError("target_feedforward needs action_mode 'residual' (the offset is "
                             "added to the reference pose's targets)")
        if not (0.0 < cfg.target_feedforward_ramp_s <= 5.0):
            raise ValueError(f"target_feedforward_ramp_s must be in (0, 5] s, got "
                             f"{cfg.target_feedforward_ramp_s!r}")
        for skill, motion in zip(skills, motions, strict=True):
            if skill.robot != robot.name or motion.robot != robot.name:
                raise RobotError(f"skill {skill.name!r} is for robot {skill.robot!r} "
                                 f"(motion: {motion.robot!r}), not {robot.name!r}")
            if skill.nominal is None:
                raise ValueError(f"skill {skill.name!r} has no nominal interaction")
            if list(motion.joint_names) != list(robot.joint_names):
                raise MotionError(f"motion of skill {skill.name!r} has other joints than "
                                  f"robot {robot.name!r}")
        self.robot, self.skills, self.motions = robot, skills, motions
        self.device = torch.device(cfg.device)
        dev = self.device
        self.num_envs = n = int(cfg.num_envs)
        self.num_skills = len(skills)
        self.num_actions = robot.num_joints
        self.step_dt = cfg.step_dt
        self.max_episode_length = int(round(cfg.terminations.episode_s / self.step_dt))
        self.fixed = cfg.root == "fixed"
        self.rng = np.random.default_rng(cfg.seed)
        self.gen = torch.Generator(device=dev).manual_seed(cfg.seed)

        bodies = list(robot.body_names)
        if robot.anchor_body not in bodies:
            bodies.append(robot.anchor_body)
        self.bodies = bodies
        self.anchor = bodies.index(robot.anchor_body)
        # the sites of the skills' links (the object link is the object's body; a library of
        # object links only still senses one site, so that the site fields exist)
        links = sorted({s.interaction.link for s in skills} - {OBJECT_LINK}) or \
            [next(iter(robot.interaction_links))]
        self.sites = [robot.interaction_links[lk] for lk in links]
        self.skill_site = torch.tensor([links.index(s.interaction.link)
                                        if s.interaction.link in links else 0 for s in skills],
                                       device=dev)
        self.link_is_object = torch.tensor([s.interaction.link == OBJECT_LINK for s in skills],
                                           device=dev)

        # reference (resampled to the policy rate) and per-skill window/target data
        self.ref = resample_reference(motions, bodies, self.step_dt, cfg.device)
        # the same rows concatenated, so that one gather (and one matmul) serves several arrays
        self._ref_vec = torch.cat((self.ref.body_pos, self.ref.body_lin_vel,
                                   self.ref.body_ang_vel), dim=1)  # [T, 3B, 3]
        self._ref_joint = torch.cat((self.ref.joint_pos, self.ref.joint_vel), dim=-1)  # [T, 2J]
        self._skill_onehot = torch.eye(len(skills), device=dev)
        fps = [m.fps for m in motions]
        self.win_lo0 = torch.tensor([s.interaction.window[0] / f for s, f in zip(skills, fps,
                                                                                 strict=True)],
                                    device=dev)
        self.win_hi0 = torch.tensor([s.interaction.window[1] / f for s, f in zip(skills, fps,
                                                                                 strict=True)],
                                    device=dev)
        self.t_contact0 = torch.tensor([s.nominal.time_s for s in skills], device=dev)
        self.nominal_pos = torch.tensor(np.array([s.nominal.position for s in skills]),
                                        dtype=torch.float32, device=dev)
        self.nominal_axis = torch.tensor(np.array([s.nominal.axis for s in skills]),
                                         dtype=torch.float32, device=dev)
        self.reward_scale = torch.tensor([s.reward_scale for s in skills], device=dev)

        # physics: K randomised model variants shared by the N envs
        self.object = library_object(skills)
        if self.object is None and cfg.scene_object is not None:
            self.object = SkillObject.from_dict(cfg.scene_object)
        spec = build_scene_spec(robot, None if self.object is None else self.object.to_dict(),
                                timestep=cfg.sim_dt)
        # the objects of each sensor block (skills.env.schema.BLOCKS)
        objects = {"body": bodies, "site": self.sites,
                   "self_contacts": [(robot.root_body, robot.root_body)]}
        if self.object is not None:
            objects.update(object=[OBJECT_BODY], contacts=self._contact_pairs(spec))
            self.obj_ref = resample_object(skills, motions, self.step_dt,
                                           self.object.half_height)
        base_model, layout = build_model(robot, spec, objects, root_fixed=self.fixed,
                                         sim_dt=cfg.sim_dt,
                                         solver_iterations=cfg.solver_iterations,
                                         solver_ls_iterations=cfg.solver_ls_iterations)
        # chained motions are re-anchored on the anchor (floating) or the driven root (fixed)
        self.align_body = (bodies.index(robot.root_body)
                           if self.fixed and robot.root_body in bodies else self.anchor)
        models = self._variants(base_model)
        variant = self.rng.integers(0, len(models), size=n)
        self.backend = self._make_backend(models, variant, layout)
        b = self.backend
        self._ee_body = self._end_effector_bodies(base_model)
        self._link_ee = self._link_end_effectors(base_model, skills)

        J = robot.num_joints
        self.default_joint_pos = torch.as_tensor(robot.default_joint_pos, dtype=torch.float32,
                                                 device=dev)
        self.action_scale = cfg.action_scale * torch.as_tensor(robot.action_scale,
                                                               dtype=torch.float32, device=dev)
        if cfg.action_mode == "residual":
            self.action_scale = torch.full_like(self.action_scale,
                                                cfg.action_scale * cfg.residual_action_scale)
        ff = np.asarray(robot.kd, np.float64) / np.asarray(robot.kp, np.float64)
        if cfg.action_mode != "residual" or not cfg.velocity_feedforward:
            ff = np.zeros_like(ff)
        # what residual targets add to the reference pose per reference row: the velocity
        # lead (ff: s, per joint), and with ``torque_feedforward`` the reference's
        # inverse-dynamics torque / kp
        self.ref_lead = self.ref.joint_vel * torch.as_tensor(ff, dtype=torch.float32,
                                                             device=dev)
        if cfg.torque_feedforward:
            self.ref_lead = self.ref_lead + torch.as_tensor(
                torque_offsets(robot, motions, self.step_dt, cfg.sim_dt, self.fixed),
                dtype=torch.float32, device=dev)
        # with ``target_feedforward``: per skill, the joint offsets of a lattice of target
        # offsets (skills.env.target_lead); a one-point placeholder without it
        if cfg.target_feedforward:
            lead = lead_table(robot, skills, motions)
            grid, lo, lstep = lead.offsets, lead.lo, lead.step
        else:
            grid = np.zeros((len(skills), 2, 2, 2, J))
            lo, lstep = np.zeros((len(skills), 3)), np.ones((len(skills), 3))
        f32 = {"dtype": torch.float32, "device": dev}
        self.lead_grid = torch.as_tensor(grid, **f32)
        self.lead_lo, self.lead_step = torch.as_tensor(lo, **f32), torch.as_tensor(lstep, **f32)
        joint_range = torch.as_tensor(b.joint_range, dtype=torch.float32, device=dev)
        self.joint_mid = joint_range.mean(-1)  # the middle and half width of each range
        self.joint_half = 0.5 * (joint_range[:, 1] - joint_range[:, 0])
        self.joint_limited = torch.as_tensor(b.joint_limited, device=dev)

        # the declared terms, bound (skills.env.terms); terminations of this root mode only
        self.reward_terms = tuple(bind(k, t) for k, t in cfg.rewards.items())
        self.termination_terms = tuple(bind(k, t) for k, t in cfg.terminations.terms.items()
                                       if cfg.root in t.roots)
        self.observation_terms = tuple((g, tuple(bind(k, t) for k, t in group.items()))
                                       for g, group in cfg.observations.items())
        self.outcome_terms = tuple(bind(k, t) for k, t in cfg.outcomes.items())
        self.reward_names = [t.name for t in self.reward_terms]
        self.termination_names = [t.name for t in self.termination_terms]
        if not self.reward_terms:
            raise ValueError("a training environment needs at least one reward term")
        if "actor" not in cfg.observations or "critic" not in cfg.observations:
            raise ValueError("the observations need an 'actor' and a 'critic' group")

        # per-env state: the task's fields and the sensor blocks' (kernels.state_fields),
        # read as attributes (``env.step_idx``); packed when compiled (skills.env.compiled)
        R = len(self.reward_terms)
        fields = kernels.state_fields(layout, J, R)
        self._state_key = register_state_layout(fields)
        st0 = kernels.initial_state(fields, n, dev)
        f32 = dict(dtype=torch.float32, device=dev)
        # (ended mask, every env's packed outcome record) of the steps where motions ended
        self.completed: list[tuple[torch.Tensor, torch.Tensor]] = []
        # adaptive RSI: failure-rate estimate per start bin, per skill
        bin_steps = max(1, int(round(cfg.commands.bin_s / self.step_dt)))
        self.bin_steps = bin_steps
        nb = [(int(length) + bin_steps - 1) // bin_steps for length in self.ref.length]
        self.bin_offset = torch.tensor(np.concatenate([[0], np.cumsum(nb)[:-1]]), device=dev)
        self.num_bins = torch.tensor(nb, device=dev)
        st0["bin_fail"] = torch.zeros(int(sum(nb)), **f32)
        st0["term_means"] = torch.zeros(R, **f32)
        st0["termination_hits"] = torch.zeros(len(self.termination_terms), **f32)
        self._bin_skill = torch.repeat_interleave(torch.arange(len(nb), device=dev),
                                                  self.num_bins)
        self._bin_last = torch.zeros(int(sum(nb)), dtype=torch.bool, device=dev)
        self._bin_last[self.bin_offset + self.num_bins - 1] = True
        self.reward_weights = torch.tensor([t.weight * self.step_dt for t in self.reward_terms],
                                           **f32)
        self._extras_log: dict[str, float] = {}
        self._joint_cols = np.concatenate((b._qpos0 + b.joint_qadr, b._qvel0 + b.joint_dadr))
        self._consts = StepConsts(
            num_joints=J, anchor=self.anchor, fixed=self.fixed,
            residual=cfg.action_mode == "residual",
            push=not self.fixed and cfg.randomization.push_vel > 0,
            chain=cfg.commands.chain, step_dt=self.step_dt, decimation=cfg.decimation,
            target_lead=cfg.action_mode == "residual" and cfg.target_feedforward,
            target_lead_ramp=float(cfg.target_feedforward_ramp_s),
            target_lead_drift=bool(cfg.target_feedforward_drift) and not self.fixed,
            lead_body=bodies.index(robot.root_body) if robot.root_body in bodies
            else self.anchor,
            max_episode_length=self.max_episode_length,
            ttc_clip=cfg.commands.time_to_contact_clip,
            chain_pause=int(round(cfg.commands.chain_pause_s / self.step_dt)),
            blocks=block_spec(layout), object=self.object is not None,
            rewards=self.reward_terms,
            terminations=self.termination_terms, observations=self.observation_terms,
            outcomes=self.outcome_terms)
        self._k = Kernels(cfg.compile)
        rc = cfg.randomization
        self._event_consts = EventConsts(
            num_skills=self.num_skills, bin_steps=bin_steps,
            adaptive=cfg.commands.adaptive_sampling,
            adaptive_uniform=float(cfg.commands.adaptive_uniform),
            adaptive_alpha=float(cfg.commands.adaptive_alpha),
            encoder_bias=float(rc.encoder_bias), push_lo=float(rc.push_interval_s[0]),
            push_hi=float(rc.push_interval_s[1]), push_vel=float(rc.push_vel),
            episode_s=float(cfg.terminations.episode_s),
            align_body=self.align_body)
        self._goal_block = max(self.GOAL_BLOCK, 2 * n)
        self._goal_bank = torch.zeros(self.num_skills, self._goal_block, 10, **f32)
        st0["goal_cursor"] = torch.full((self.num_skills,), self._goal_block,
                                        dtype=torch.long, device=dev)
        self._st = st0  # packed (Kernels.state) once the tables are built
        self._no_force = torch.full((n,), -1, dtype=torch.long, device=dev)
        self._ensure_goals()
        self._reference_states()
        # the backend's sensor block and snapshot state as float64 tensors sharing its arrays
        # (written in place by every physics step and reset): nothing to convert per step
        lay = b.layout
        self._sens = torch.from_numpy(b.sensors[:, lay.start:lay.start + lay.size])
        self._state = torch.from_numpy(b.obs_state)
        self._cpu = self.device.type == "cpu"
        self._raw = (self._sens, self._state)
        self._action_scale_np = self.action_scale.cpu().double().numpy()
        self._tables = Tables.of(self._table_dict())
        self._goal_bank = self._tables.views["goal_bank"]  # refills write into the tables
        self._st = self._k.state(st0, self._state_key)
        self._ctl: dict[str, torch.Tensor] = {}  # kernels.controls of the next step
        self._u_views: tuple[torch.Tensor, ...] = ()
        self._u_next = 0
        self._push_due = False

        self._read_state()
        try:
            self._check_terms()
        except ValueError:  # a bad term declaration: nothing is left running
            self.backend.close()
            raise
        self.reset_all()

    # --- construction helpers ------------------------------------------------------------------

    def _contact_pairs(self, spec: mujoco.MjSpec) -> list[tuple[tuple[int, str], ...]]:
        """The "contacts" block's pairs (``schema.CONTACT_PAIRS``): the hands' and the whole
        robot's subtrees and the floor against the object, the robot and each foot against
        the floor. A hand or foot is the body that carries its site."""
        o = mujoco.mjtObj
        robot = self.robot

        def site_body(site: str) -> str:
            s = spec.site(site)
            if s is None:
                raise RobotError(f"robot {robot.name!r}: site {site!r} not in its model")
            return s.parent.name

        hands = [site_body(robot.interaction_links[h]) for h in ("left_hand", "right_hand")]
        feet = [site_body(f) for f in robot.foot_sites]
        if len(feet) != 2:
            raise RobotError(f"robot {robot.name!r}: an object scene needs two foot sites, "
                             f"has {robot.foot_sites}")
        sub = o.mjOBJ_XBODY  # a body's subtree
        geom = o.mjOBJ_GEOM
        obj, floor = (geom, OBJECT_GEOM), (geom, FLOOR_GEOM)
        root = (sub, robot.root_body)
        pairs = [((sub, hands[0]), obj), ((sub, hands[1]), obj), (root, obj), (obj, floor),
                 (root, floor), ((sub, feet[0]), floor), ((sub, feet[1]), floor)]
        if self.cfg.link_contacts:  # then each sensed site's body subtree, ``self.sites`` order
            pairs += [((sub, site_body(site)), obj) for site in self.sites]
        return pairs

    def _make_backend(self, models: list[mujoco.MjModel], variant: np.ndarray,
                      layout: SensorLayout) -> MujocoBackend:
        """The physics backend the config names (``EnvConfig.backend``)."""
        cfg = self.cfg
        if cfg.backend == "mujoco":
            return MujocoBackend(models, variant, layout, self.robot, cfg.decimation,
                                 nthread=cfg.nthread)
        if cfg.backend == "mjwarp":
            from skills.env.warp_backend import WarpBackend  # warp only when asked for

            return WarpBackend(models, variant, layout, self.robot, cfg.decimation,
                               device=cfg.warp_device)
        raise ValueError(f"unknown physics backend {cfg.backend!r} (known: 'mujoco', "
                         "'mjwarp')")

    def _variants(self, base: mujoco.MjModel) -> list[mujoco.MjModel]:
        """Model copies with randomised anchor centre of mass and foot friction."""
        rc = self.cfg.randomization
        k = max(1, min(int(rc.model_variants), self.num_envs))
        if rc.com_offset <= 0 and rc.foot_friction[0] == rc.foot_friction[1] == 1.0:
            return [base]
        anchor_id = mujoco.mj_name2id(base, mujoco.mjtObj.mjOBJ_BODY, self.robot.anchor_body)
        foot_bodies = {int(base.site_bodyid[mujoco.mj_name2id(base, mujoco.mjtObj.mjOBJ_SITE, s)])
                       for s in self.robot.foot_sites}
        foot_geoms = [g for g in range(base.ngeom) if int(base.geom_bodyid[g]) in foot_bodies
                      and base.geom_contype[g] | base.geom_conaffinity[g]]
        out = []
        for _ in range(k):
            m = copy.copy(base)
            m.body_ipos[anchor_id] += self.rng.uniform(-rc.com_offset, rc.com_offset, 3)
            scale = self.rng.uniform(*rc.foot_friction)
            for g in foot_geoms:
                m.geom_friction[g, 0] = base.geom_friction[g, 0] * scale
            out.append(m)
        return out

    def _reference_states(self) -> None:
        """Every reference row as a reset state: the physics state, its sensor row (one
        mj_forward each, here once, instead of one per reset) and the pinned root pose."""
        ref, b = self.ref, self.backend

        def f64(x: torch.Tensor) -> np.ndarray:
            return x.detach().cpu().double().numpy()

        pose = vel = None
        if self.object is not None:
            o = self.obj_ref
            pose = np.concatenate((o.pos, o.quat), axis=1)
            vel = np.concatenate((o.lin_vel, quat_apply_inverse(
                torch.as_tensor(o.quat, dtype=torch.float64),
                torch.as_tensor(o.ang_vel, dtype=torch.float64)).numpy()), axis=1)
        states, mocap = b.make_states(
            f64(ref.joint_pos), f64(ref.joint_vel), f64(ref.root_pos), f64(ref.root_quat),
            f64(ref.root_lin_vel), f64(quat_apply_inverse(ref.root_quat, ref.root_ang_vel)),
            pose, vel)
        # one table (state | sensors | root pose), so a reset gathers its rows in one index
        self._ref_table = np.concatenate((states, b.sensors_of(states, mocap), mocap), axis=1)
        a, c = states.shape[1], self._ref_table.shape[1] - 7
        self._ref_cols = (slice(0, a), slice(a, c), slice(c, None))
        self._ref_states, self._ref_sensors, self._ref_mocap = (
            self._ref_table[:, k] for k in self._ref_cols)

    def _table_dict(self) -> dict[str, torch.Tensor]:
        """The constant tensors of the step's kernels (reference, bins, goals, skills,
        reward settings)."""
        lay, dev, ref = self.backend.layout, self.device, self.ref
        return {
            "bin_offset": self.bin_offset, "num_bins": self.num_bins,
            "bin_skill": self._bin_skill, "bin_last": self._bin_last,
            "ref_offset": ref.offset, "ref_length": ref.length,
            "ref_sens": torch.from_numpy(
                self._ref_sensors[:, lay.start:lay.start + lay.size]).to(dev),
            "ref_joints": torch.from_numpy(self._ref_states[:, self._joint_cols]).to(dev),
            "joint_cols": torch.from_numpy(self._joint_cols).to(device=dev, dtype=torch.long),
            "ref_body_pos": ref.body_pos, "ref_body_rot": ref.body_rot,
            "ref_root_pos": ref.root_pos, "ref_root_quat": ref.root_quat,
            "ref_vec": self._ref_vec, "ref_joint": self._ref_joint,
            "goal_bank": self._goal_bank, "nominal_pos": self.nominal_pos,
            "t_contact0": self.t_contact0, "win_lo0": self.win_lo0, "win_hi0": self.win_hi0,
            "skill_site": self.skill_site, "link_is_object": self.link_is_object,
            "onehot": self._skill_onehot,
            "default_joint_pos": self.default_joint_pos, "ref_lead": self.ref_lead,
            "lead_grid": self.lead_grid, "lead_lo": self.lead_lo, "lead_step": self.lead_step,
            "reward_scale": self.reward_scale,
            "joint_mid": self.joint_mid, "joint_half": self.joint_half,
            "joint_limited": self.joint_limited,
            "reward_weights": self.reward_weights, "ee_body": self._ee_body,
            "link_ee": self._link_ee,
            "no_force": self._no_force, **self._object_tables()}

    def _object_tables(self) -> dict[str, torch.Tensor]:
        """The reference object (skills.env.objects): position and velocities stacked
        [T, 3, 3], rotations, the contact flag, and each skill's apex height and end
        position (the success rules' references)."""
        if self.object is None:
            return {}
        o, ref = self.obj_ref, self.ref
        vec = self._t(np.stack((o.pos, o.lin_vel, o.ang_vel), axis=1))
        last = ref.offset + ref.length - 1
        apex = torch.stack([vec[int(a):int(a + n), 0, 2].max()
                            for a, n in zip(ref.offset, ref.length, strict=True)])
        return {"ref_obj_vec": vec, "ref_obj_rot": quat_to_mat(self._t(o.quat)),
                "ref_contact": self._t(o.contact), "obj_apex": apex, "obj_end": vec[last, 0]}

    def _end_effector_bodies(self, model: mujoco.MjModel) -> torch.Tensor:
        """Tracked bodies that carry a foot site or an interaction site (termination check)."""
        names = [*self.robot.foot_sites, *self.robot.interaction_links.values()]
        idx = set()
        for s in names:
            sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, s)
            if sid < 0:
                continue
            body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.site_bodyid[sid]))
            if body in self.bodies:
                idx.add(self.bodies.index(body))
        return torch.tensor(sorted(idx), dtype=torch.long, device=self.device)

    def _link_end_effectors(self, model: mujoco.MjModel, skills: list[Skill]) -> torch.Tensor:
        """[K, E] 1 where end-effector body e carries skill k's interaction link (none for an
        object link): the termination's height follows that one to the target. (Its chain
        too, the hand holding the racket, was tried: the hand does not rise as the racket
        does, and more GSR episodes ended.)"""
        out = torch.zeros(len(skills), len(self._ee_body), dtype=torch.float32,
                          device=self.device)
        ee_ids = [model.body(self.bodies[e]).id for e in self._ee_body.tolist()]
        for k, skill in enumerate(skills):
            site = self.robot.interaction_links.get(skill.interaction.link)
            sid = -1 if site is None else mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE,
                                                             site)
            if sid >= 0 and int(model.site_bodyid[sid]) in ee_ids:
                out[k, ee_ids.index(int(model.site_bodyid[sid]))] = 1.0
        return out

    # --- state -------------------------------------------------------------------------------

    def __getattr__(self, name: str) -> torch.Tensor:
        """The state by name (``env.step_idx``): a view in which in-place writes land (packed
        or not), or a global field (``bin_fail``, ``goal_cursor``, ``term_means``,
        ``termination_hits``)."""
        st = self.__dict__.get("_st")
        if st is not None and name in st:
            return st[name]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def __setattr__(self, name: str, value: object) -> None:
        if name[0] != "_" and name in self.__dict__.get("_st", ()):
            # e.g. rsl-rl randomising episode_length_buf: written into the state in place
            with torch.inference_mode():
                getattr(self, name).copy_(torch.as_tensor(value))
        else:
            super().__setattr__(name, value)

    def _t(self, a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(a).to(device=self.device, dtype=torch.float32)

    def _raw_state(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The backend's sensor block and snapshot state (float64 views of its arrays)."""
        if self._cpu:
            return self._raw
        return self._sens.to(self.device), self._state.to(self.device)

    @_inference
    def _read_state(self) -> None:
        """The state read from the physics (kernels.read_state), written into the state."""
        sens, state = self._raw_state()
        values = kernels.read_state(sens, state[:, self._tables.views["joint_cols"]],
                                    self._consts.blocks, self.num_actions)
        for name, value in values.items():
            self._st[name].copy_(value)

    def _check_terms(self) -> None:
        """Evaluate every declared term once (kernels.check_terms), so that a bad declaration
        fails now; keep each outcome's name, width in the record and kind, and the
        observation layout."""
        sens, state = self._raw_state()
        widths, self._obs_layout = kernels.check_terms(
            sens, state[:, self._tables.views["joint_cols"]], dict(self._st),
            self._tables.views, self._consts)
        self._outcome_layout = [(t.name, w, t.kind)
                                for t, w in zip(self.outcome_terms, widths, strict=True)]

    def _ref_rows(self, step: torch.Tensor | None = None) -> torch.Tensor:
        step = self.step_idx if step is None else step
        return kernels.ref_rows(step, self.skill, self.ref.offset, self.ref.length)

    def _ref_world(self, rows: torch.Tensor) -> dict[str, torch.Tensor]:
        """The reference at the given rows, moved by each env's alignment (re-anchoring)."""
        pos, rot, lin, ang = kernels.reference_world(self._ref_vec[rows],
                                                     self.ref.body_rot[rows], self.align_rot,
                                                     self.align_pos, len(self.bodies))
        return {"body_pos": pos, "body_rot": rot, "body_lin_vel": lin, "body_ang_vel": ang}

    # --- goals -------------------------------------------------------------------------------

    GOAL_BLOCK = 1024

    def _ensure_goals(self) -> None:
        """Refill the goal blocks with fewer than N draws left (new i.i.d. draws, in blocks of
        at least ``GOAL_BLOCK``: the sampler costs ~1 ms a call, whatever its size); the
        resets (kernels.events) take the next draws of their skill's block, in env order."""
        cursor = self.goal_cursor
        low = cursor > self._goal_block - self.num_envs
        if not bool(low.any()):
            return
        for k in torch.nonzero(low).squeeze(-1).tolist():
            g = self.skills[k].sample_goals(self._goal_block, self.rng)
            block = np.concatenate((g.position, g.direction, g.axis,
                                    np.asarray(g.time_offset).reshape(-1, 1)), axis=1)
            self._goal_bank[k] = self._t(block)
            cursor[k] = 0

    def _set_goal_tensors(self, env_ids: torch.Tensor, pos: torch.Tensor, dirs: torch.Tensor,
                          axes: torch.Tensor, dt: torch.Tensor) -> None:
        k = self.skill[env_ids]
        goal = torch.cat((pos, dirs, axes, dt[:, None]), dim=-1)
        fresh = kernels.goal_frame(goal, k, self.align_rot[env_ids], self.align_pos[env_ids],
                                   self.nominal_pos, self.t_contact0, self.win_lo0,
                                   self.win_hi0)
        for name, value in fresh.items():
            getattr(self, name)[env_ids] = value

    @_inference
    def set_goals(self, env_ids: torch.Tensor, skill_index: int | torch.Tensor,
                  target_pos: torch.Tensor, target_dir: torch.Tensor,
                  time_offset: torch.Tensor | None = None, target_axis: torch.Tensor | None = None,
                  start_step: int = 0) -> None:
        """Evaluation/rollouts: restart the given envs on a skill from ``start_step`` with explicit
        targets (motion coordinates, like ``Skill.nominal``). The goal is kept for that motion
        (no chaining into random skills); read the outcome from ``completed``/``outcome()``.
        """
        env_ids = torch.as_tensor(env_ids, dtype=torch.long, device=self.device)
        self.skill[env_ids] = torch.as_tensor(skill_index, device=self.device).long()
        self._reset_envs(env_ids, start_steps=torch.full_like(env_ids, int(start_step)),
                         sample=False)
        k = self.skill[env_ids]
        if target_axis is None:
            target_axis = self.nominal_axis[k]
        if time_offset is None:
            time_offset = torch.zeros(len(env_ids), device=self.device)
        self._set_goal_tensors(env_ids, torch.as_tensor(target_pos, dtype=torch.float32,
                                                        device=self.device),
                               torch.as_tensor(target_dir, dtype=torch.float32, device=self.device),
                               torch.as_tensor(target_axis, dtype=torch.float32,
                                               device=self.device),
                               torch.as_tensor(time_offset, dtype=torch.float32,
                                               device=self.device))
        self.explicit_goal[env_ids] = True
        self._read_state()
        self.prev_link_pos[env_ids] = self.link_state()[0][env_ids]
        self.obs = self._observations()

    @_inference
    def update_goals(self, env_ids: torch.Tensor, target_pos: torch.Tensor,
                     target_dir: torch.Tensor, time_offset: torch.Tensor,
                     target_axis: torch.Tensor | None = None) -> None:
        """Move the targets of running episodes without restarting them (a planner following
        an incoming ball: motion coordinates, like ``set_goals``)."""
        env_ids = torch.as_tensor(env_ids, dtype=torch.long, device=self.device)
        if target_axis is None:
            target_axis = self.nominal_axis[self.skill[env_ids]]
        f32 = {"dtype": torch.float32, "device": self.device}
        self._set_goal_tensors(env_ids, torch.as_tensor(target_pos, **f32),
                               torch.as_tensor(target_dir, **f32),
                               torch.as_tensor(target_axis, **f32),
                               torch.as_tensor(time_offset, **f32))
        self.obs = self._observations()

    def set_object_state(self, env_ids: np.ndarray, pos: np.ndarray, lin_vel: np.ndarray,
                         ) -> None:
        """Put the scene's object of some envs at ``pos`` [M, 3] moving at ``lin_vel`` [M, 3]
        (world), upright and without spin: a ball handed over from a flight simulated before
        the episode."""
        ids = np.asarray(env_ids, dtype=np.int64)
        pose = np.zeros((len(ids), 7))
        pose[:, :3], pose[:, 3] = pos, 1.0
        vel = np.zeros((len(ids), 6))
        vel[:, :3] = lin_vel
        self.backend.set_object(ids, pose, vel)

    def link_contact_columns(self) -> np.ndarray:
        """The sensor columns [S] (``backend`` sensor rows) counting each sensed site's body
        subtree against the object (``EnvConfig.link_contacts``), in ``self.sites`` order."""
        lay = self.backend.layout
        block = next((b for b in lay.blocks if b.block.name == "contacts"), None)
        if block is None or not self.cfg.link_contacts:
            raise RuntimeError("this env senses no link contacts (EnvConfig.link_contacts)")
        first = lay.start + block.start + block.count - len(self.sites)
        return first + np.arange(len(self.sites))

    # --- resets ------------------------------------------------------------------------------

    def _sample_start_steps(self, skills: torch.Tensor) -> torch.Tensor:
        """Reference-state initialisation: start steps biased towards bins that failed."""
        u = torch.rand(2, len(skills), generator=self.gen, device=self.device)
        return kernels.start_steps(skills.to(self.device), u[0], u[1], self.bin_fail,
                                   self._bin_skill, self._bin_last, self.bin_offset,
                                   self.num_bins, self.ref.length, self._event_consts)

    def _reset_envs(self, env_ids: torch.Tensor, start_steps: torch.Tensor | None = None,
                    sample: bool = True) -> None:
        """RSI: put the envs in the reference state of a (new) skill at a start frame (their
        current skill and the given start steps with ``sample`` False)."""
        reset = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        reset[env_ids] = True
        force_skill, force_step = self._no_force, self._no_force
        if not sample:
            force_skill = torch.where(reset, self.skill, self._no_force)
        if start_steps is not None:
            force_step = self._no_force.clone()
            force_step[env_ids] = start_steps.to(self.device)
        self._run_events(reset, torch.zeros_like(reset), torch.zeros_like(reset), force_skill,
                         force_step)

    def _run_events(self, reset: torch.Tensor, due: torch.Tensor, fail: torch.Tensor,
                    force_skill: torch.Tensor | None = None,
                    force_step: torch.Tensor | None = None) -> None:
        """Resets and new chained motions outside a step (kernels.events): reset_all,
        set_goals."""
        sens, state = self._raw_state()
        k, u = self._k, self._uniforms()
        force_skill = self._no_force if force_skill is None else force_skill
        force_step = self._no_force if force_step is None else force_step
        out = k.events(sens, state, self._st, reset, due, fail, force_skill, force_step, u,
                       self._tables, self._consts, self._event_consts)
        push_due = bool(out["push_due"]) if self._consts.push else False
        self._take(out, reset, bool(reset.any()), bool(out["goals_low"]), push_due)

    UNIFORM_BLOCK = 64  # calls' worth of uniforms drawn at once (one rand per 64 steps)

    def _uniforms(self) -> torch.Tensor:
        """The uniforms of one call of kernels.events / kernels.step ([N, 8 + J]: skill, start
        bin and step, push interval, encoder bias per joint, push velocity, next interval)."""
        i = self._u_next
        if i >= len(self._u_views):
            self._u_views = torch.rand(self.UNIFORM_BLOCK, self.num_envs, 8 + self.num_actions,
                                       generator=self.gen, device=self.device).unbind(0)
            i = 0
        self._u_next = i + 1
        return self._u_views[i]

    def _take(self, out: dict[str, torch.Tensor], reset: torch.Tensor, any_reset: bool,
              goals_low: bool, push_due: bool) -> None:
        """Keep a kernel's new state, observations and next controls; write the reset envs'
        physics state (their precomputed reference rows, no MuJoCo call); refill goals."""
        self._st = out["st"]
        self._ctl = out
        self._push_due = push_due
        if goals_low:  # keep N draws for the next call
            self._ensure_goals()
        if any_reset:  # in numpy (zero-copy views on the CPU): fewer, cheaper calls
            ids = np.flatnonzero(reset.cpu().numpy())
            rows = self._ref_table[out["rows"].cpu().numpy()[ids]]
            self.backend.set_rows(ids, *(rows[:, k] for k in self._ref_cols))
        self.obs = self._obs_dict(out["obs"])

    def _obs_dict(self, groups: dict[str, torch.Tensor]) -> TensorDict:
        return TensorDict(groups, batch_size=[self.num_envs], device=self.device)

    def pop_completed(self) -> dict[str, torch.Tensor] | None:
        """The outcomes of all motions finished since the last call, concatenated: env,
        skill and every declared outcome by name (``EnvConfig.outcomes``; by default
        target_error, the window's closest approach, also as min_dist; dist_at_contact_time,
        fallen, success, target, decided)."""
        if not self.completed:
            return None
        ids = torch.cat([torch.nonzero(mask).squeeze(-1) for mask, _ in self.completed])
        rec = torch.cat([record[mask] for mask, record in self.completed])
        self.completed.clear()
        out = {"env": ids, "skill": rec[:, 0].long()}
        col = 1
        for name, width, kind in self._outcome_layout:
            v = rec[:, col] if width == 1 else rec[:, col:col + width]
            out[name] = v > 0.5 if kind == "bool" else v
            col += width
        if "target_error" in out:
            out.setdefault("min_dist", out["target_error"])
        return out

    def reset_all(self) -> None:
        self._reset_envs(torch.arange(self.num_envs, device=self.device))

    # --- VecEnv ------------------------------------------------------------------------------

    def get_observations(self) -> TensorDict:
        return self.obs

    @_inference
    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """One op turns the action into PD targets (around ``controls``' base), then the
        physics, then one fused task call (kernels.step); Python only acts on its ``flags``."""
        ctl = self._ctl
        if self._cpu:  # in numpy: two small array ops instead of four torch calls
            a = actions.detach()
            act = np.clip((a if a.dtype == torch.float32 else a.float()).numpy(), -100.0, 100.0)
            # base + scale * action rounded once to float32, as torch.addcmul's fused
            # multiply-add (the float64 product is exact): the same targets to the last bit
            targets = (ctl["base"].numpy() + self._action_scale_np * act.astype(np.float64)
                       ).astype(np.float32)
            action = torch.from_numpy(act)  # a new array: the state keeps it as the action
        else:
            action = actions.to(self.device, torch.float32).clamp(-100.0, 100.0)
            targets = torch.addcmul(ctl["base"], self.action_scale, action).cpu().numpy()
        if self._push_due:  # kernels.controls runs the push timers
            self.backend.add_root_velocity(None, ctl["push_dv"].cpu().numpy())
        self.backend.step(targets, ctl["root_pose"].cpu().numpy() if self.fixed else None)
        sens, state = self._raw_state()
        out = self._k.step(sens, state, self._st, action, self._uniforms(), self._tables,
                           self._consts, self._event_consts)
        any_reset, ended_any, goals_low, push_due = out["flags"].tolist()
        if ended_any:  # selected when popped (pop_completed)
            self.completed.append((out["ended"], out["record"]))
        dones = out["dones"]
        self._take(out, dones, any_reset, goals_low, push_due)
        if any_reset:
            for name, value in zip(self.reward_names, out["log"].tolist(), strict=True):
                self._extras_log[f"Episode_Reward/{name}"] = value
        extras = {"time_outs": out["time_outs"], "log": self._extras_log}
        self._extras_log = {}
        return self.obs, out["reward"], dones, extras

    @property
    def step_path(self) -> str:
        """How the fused task call runs: "aot", "jit" or "eager" (``Kernels.step_path``)."""
        return self._k.step_path

    @property
    def term_values(self) -> dict[str, torch.Tensor]:
        """This step's unweighted reward terms by name ([N] each)."""
        return dict(zip(self.reward_names, self.terms.unbind(0), strict=True))

    # --- rewards, terminations, outcomes -----------------------------------------------------

    def in_window(self) -> torch.Tensor:
        """Envs whose reference phase is inside their interaction window now."""
        t = self.step_idx.float() * self.step_dt
        return kernels.in_window(t, self.win_lo, self.win_hi, self.pause)

    def link_state(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Each env's interaction link: position, velocity, orientation axis (world)."""
        return kernels.skill_link(self._st, self.skill, self._tables.views,
                                  self.object is not None)

    # --- observations ------------------------------------------------------------------------

    @_inference
    def _observations(self) -> TensorDict:
        return self._obs_dict(kernels.observe(dict(self._st), self._tables.views,
                                              self._consts))

    def observation_layout(self) -> dict[str, list[tuple[str, int]]]:
        """Names and sizes of the observation blocks of each group, in order (derived from
        ``EnvConfig.observations``; stored in checkpoints)."""
        return {g: list(blocks) for g, blocks in self._obs_layout.items()}

    def close(self) -> None:
        self.backend.close()

