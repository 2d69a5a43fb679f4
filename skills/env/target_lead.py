"""The target lead's table: per skill, the joint offset that puts the interaction link on a
target, for target offsets on a grid over the skill's widened goal region.

A residual policy aims by offsetting its PD targets from the reference; soft servos (the G1's
arms) need offsets of several units of action to reach a goal region's targets, a
target-dependent correction PPO finds slowly. ``EnvConfig.target_feedforward`` adds it to the
targets: solved here once per skill with mink (the link's position task, a posture task toward
the reference pose at the nominal contact frame, the root held, the joint limits), on a
``GRID`` ^3 lattice over the bounding box of the region ``WIDEN`` times as wide (the GSR
region), and interpolated trilinearly per env and step (``kernels.target_lead``). Offsets
outside the box take the nearest face's value. A link that is the object gets no lead.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import mink
import mujoco
import numpy as np

from skills.kinematics import (
    joint_dof_indices,
    joint_qpos_indices,
    qpos_trajectory,
    robot_model,
)
from skills.motion import Motion
from skills.robots.base import Robot
from skills.skill import OBJECT_LINK, Skill

GRID = 9  # points per axis
WIDEN = 2.0  # the lattice covers the goal region this many times as wide (GSR's)
POSTURE_COST = 1e-2  # per rad, against the link task's 1 per m
IK_STEPS = 15  # mink steps per lattice point, from the linear map's pose


@dataclass
class LeadTable:
    """[K, G, G, G, J] joint offsets at target offsets ``lo + step * (i, j, k)`` (motion
    coordinates, relative to the nominal contact), per skill: ``lo`` and ``step`` [K, 3]."""

    offsets: np.ndarray
    lo: np.ndarray
    step: np.ndarray


def region_box(skill: Skill, widen: float = WIDEN) -> tuple[np.ndarray, np.ndarray]:
    """The bounding box (low, high corners, offsets from the nominal contact) of the goal
    region ``widen`` times as wide: mean +- k sqrt(diag Sigma), k the chi-square radius."""
    region = skill.goal.widened(widen)
    half = np.sqrt(region.chi2_radius2 * np.diag(region.cov))
    return region.offset_mean - half, region.offset_mean + half


def limit_range(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """[nq] low and high qpos bounds: the limited joints' ranges, unbounded elsewhere."""
    lo, hi = np.full(model.nq, -np.inf), np.full(model.nq, np.inf)
    for j in range(model.njnt):
        if model.jnt_limited[j] and model.jnt_type[j] in (mujoco.mjtJoint.mjJNT_HINGE,
                                                          mujoco.mjtJoint.mjJNT_SLIDE):
            a = model.jnt_qposadr[j]
            lo[a], hi[a] = model.jnt_range[j]
    return lo, hi


def linear_gain(model: mujoco.MjModel, q: np.ndarray, site: str, dofs: np.ndarray
                ) -> np.ndarray:
    """[J, 3] the damped least-squares joint offset per metre of link offset at pose ``q``
    (the root held): (Jl^T Jl + c^2 I)^-1 Jl^T, Jl the site's position Jacobian over the
    joints (MuJoCo's mj_jacSite), c the posture cost. Each lattice solve starts there, so
    every point comes from the reference pose by the same rule (a warm start from a neighbour
    would carry the redundant joints' drift along the lattice)."""
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    jac = np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jac, None, model.site(site).id)
    jl = jac[:, dofs]
    return np.linalg.solve(jl.T @ jl + POSTURE_COST ** 2 * np.eye(len(dofs)), jl.T)


def skill_table(robot: Robot, skill: Skill, motion: Motion, grid: int = GRID
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One skill's lattice of joint offsets [G, G, G, J], its low corner and its step."""
    lo, hi = region_box(skill)
    step = (hi - lo) / (grid - 1)
    out = np.zeros((grid, grid, grid, robot.num_joints))
    if skill.interaction.link == OBJECT_LINK:
        return out, lo, step
    model = robot_model(robot)
    jq = joint_qpos_indices(model, robot.joint_names)
    dofs = joint_dof_indices(model, robot.joint_names)
    f = int(np.clip(skill.nominal.frame, 0, motion.num_frames - 1))
    q_ref = qpos_trajectory(robot, motion.root_pos[f:f + 1].astype(float),
                            motion.root_quat[f:f + 1].astype(float),
                            motion.joint_pos[f:f + 1].astype(float))[0]
    site = robot.interaction_links[skill.interaction.link]
    gain = linear_gain(model, q_ref, site, dofs)
    config = mink.Configuration(model)
    config.update(q_ref)
    pelvis = mink.FrameTask(robot.root_body, "body", position_cost=100.0, orientation_cost=100.0)
    pelvis.set_target(config.get_transform_frame_to_world(robot.root_body, "body"))
    posture = mink.PostureTask(model, cost=POSTURE_COST)
    posture.set_target(q_ref)
    link = mink.FrameTask(site, "site", position_cost=1.0, orientation_cost=0.0)
    rot = config.get_transform_frame_to_world(site, "site").rotation()
    limits = [mink.ConfigurationLimit(model)]
    dt = 1.0 / float(motion.fps)
    nominal = np.asarray(skill.nominal.position, np.float64)
    q_lo, q_hi = limit_range(model)
    for i, j, k in np.ndindex(grid, grid, grid):
        offset = lo + step * np.array([i, j, k])
        q0 = q_ref.copy()
        q0[jq] += gain @ offset
        config.update(np.clip(q0, q_lo, q_hi))
        link.set_target(mink.SE3.from_rotation_and_translation(rot, nominal + offset))
        for _ in range(IK_STEPS):
            vel = mink.solve_ik(config, [link, pelvis, posture], dt, "daqp", damping=1e-3,
                                limits=limits)
            config.integrate_inplace(vel, dt)
        out[i, j, k] = config.q[jq] - q_ref[jq]
    return out, lo, step


def _key(robot: Robot, skill: Skill, motion: Motion, grid: int) -> str:
    """What a lattice depends on: the robot, the skill (its nominal contact and goal region)
    and the motion's frames."""
    h = hashlib.sha1(f"{robot.name}/{grid}/".encode())
    h.update(json.dumps(skill.to_dict(), sort_keys=True, default=str).encode())
    for a in (motion.root_pos, motion.root_quat, motion.joint_pos):
        h.update(np.ascontiguousarray(a, np.float64).tobytes())
    return h.hexdigest()


_CACHE: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
CACHE_SIZE = 32  # lattices kept per process: an evaluation or replay after training is instant


def cached_table(robot: Robot, skill: Skill, motion: Motion, grid: int = GRID
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``skill_table``, solved once per process for the same robot, skill and motion."""
    key = _key(robot, skill, motion, grid)
    if key not in _CACHE:
        if len(_CACHE) >= CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = skill_table(robot, skill, motion, grid)
    return _CACHE[key]


def lead_table(robot: Robot, skills: list[Skill], motions: list[Motion], grid: int = GRID
               ) -> LeadTable:
    """Every skill's lattice (``cached_table``), stacked in the library's order."""
    parts = [cached_table(robot, s, m, grid) for s, m in zip(skills, motions, strict=True)]
    return LeadTable(offsets=np.stack([p[0] for p in parts]),
                     lo=np.stack([p[1] for p in parts]), step=np.stack([p[2] for p in parts]))
