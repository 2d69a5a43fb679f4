"""Motions from joint trajectories, computed with MuJoCo's own kinematics.

Body poses come from mj_kinematics; velocities from generalized velocities obtained with
mj_differentiatePos (central differences on the configuration manifold), propagated by
mj_comVel and read with mj_objectVelocity. No hand-written forward kinematics.
"""

from __future__ import annotations

import hashlib
import threading
from typing import Any

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from skills.motion import Motion, MotionError
from skills.robots.base import Robot

_models: dict[str, mujoco.MjModel] = {}
_models_lock = threading.Lock()


def robot_model(robot: Robot) -> mujoco.MjModel:
    """The compiled robot model (cached per MJCF text)."""
    key = hashlib.sha1(robot.mjcf_xml.encode()).hexdigest()
    with _models_lock:
        model = _models.get(key)
        if model is None:
            model = mujoco.MjModel.from_xml_string(robot.mjcf_xml)
            _models[key] = model
        return model


def joint_qpos_indices(model: mujoco.MjModel, names: list[str]) -> np.ndarray:
    return np.array([model.jnt_qposadr[model.joint(n).id] for n in names], dtype=int)


def joint_dof_indices(model: mujoco.MjModel, names: list[str]) -> np.ndarray:
    return np.array([model.jnt_dofadr[model.joint(n).id] for n in names], dtype=int)


def default_qpos(model: mujoco.MjModel, robot: Robot) -> np.ndarray:
    """[nq] the robot standing in its default pose (upright, at its default root height)."""
    q = model.qpos0.copy()
    q[2] = robot.default_root_height
    q[joint_qpos_indices(model, robot.joint_names)] = robot.default_joint_pos
    return q


def qpos_trajectory(robot: Robot, root_pos: np.ndarray, root_quat: np.ndarray,
                    joint_pos: np.ndarray) -> np.ndarray:
    """[T, nq] qpos of the robot model (free joint first, then the named joints)."""
    model = robot_model(robot)
    T = root_pos.shape[0]
    if root_pos.shape != (T, 3) or root_quat.shape != (T, 4):
        raise MotionError(f"root_pos/root_quat must be [T,3]/[T,4], got {root_pos.shape}/"
                          f"{root_quat.shape}")
    if joint_pos.shape != (T, robot.num_joints):
        raise MotionError(f"joint_pos has shape {joint_pos.shape}, expected "
                          f"({T}, {robot.num_joints}) for robot {robot.name}")
    for name, arr in (("root_pos", root_pos), ("root_quat", root_quat), ("joint_pos", joint_pos)):
        if not np.all(np.isfinite(arr)):
            bad = int(np.argwhere(~np.isfinite(arr.reshape(T, -1)))[0, 0])
            raise MotionError(f"{name} has non-finite values (first at frame {bad})")
    norm = np.linalg.norm(root_quat, axis=1, keepdims=True)
    if np.any(norm < 1e-6):
        raise MotionError("root_quat has zero-length quaternions")
    quat = root_quat / norm
    # keep the quaternion sign continuous so differences take the short way round
    for t in range(1, T):
        if np.dot(quat[t], quat[t - 1]) < 0:
            quat[t] = -quat[t]
    qpos = np.tile(model.qpos0, (T, 1))
    qadr = model.jnt_qposadr[model.jnt_bodyid == model.body(robot.root_body).id][0]
    qpos[:, qadr:qadr + 3] = root_pos
    qpos[:, qadr + 3:qadr + 7] = quat
    qpos[:, joint_qpos_indices(model, robot.joint_names)] = joint_pos
    return qpos


def qvel_trajectory(model: mujoco.MjModel, qpos: np.ndarray, fps: float) -> np.ndarray:
    """[T, nv] generalized velocities by central differences (one-sided at the ends)."""
    T = qpos.shape[0]
    qvel = np.zeros((T, model.nv))
    if T < 2:
        return qvel
    dt = 1.0 / fps
    for t in range(T):
        a, b = max(t - 1, 0), min(t + 1, T - 1)
        mujoco.mj_differentiatePos(model, qvel[t], (b - a) * dt, qpos[a], qpos[b])
    return qvel


def _site_or_body(model: mujoco.MjModel, name: str) -> tuple[int, int]:
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)
    if sid >= 0:
        return mujoco.mjtObj.mjOBJ_SITE, sid
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
    if bid >= 0:
        return mujoco.mjtObj.mjOBJ_XBODY, bid
    raise MotionError(f"the model has no site or body {name!r}")


def quat_angular_velocity(quat: np.ndarray, fps: float) -> np.ndarray:
    """World-frame angular velocity of a [T,4] wxyz quaternion track, central differences."""
    rot = Rotation.from_quat(quat[:, [1, 2, 3, 0]])
    T = len(quat)
    out = np.zeros((T, 3))
    for t in range(T):
        a, b = max(t - 1, 0), min(t + 1, T - 1)
        if a != b:
            out[t] = (rot[b] * rot[a].inv()).as_rotvec() * fps / (b - a)
    return out


def motion_from_qpos(robot: Robot, fps: float, root_pos: np.ndarray, root_quat: np.ndarray,
                     joint_pos: np.ndarray, *, object_pos: np.ndarray | None = None,
                     object_quat: np.ndarray | None = None,
                     object_lin_vel: np.ndarray | None = None,
                     object_ang_vel: np.ndarray | None = None,
                     contact: np.ndarray | None = None,
                     meta: dict[str, Any] | None = None) -> Motion:
    """A complete Motion from root and joint trajectories; root_quat is w, x, y, z."""
    if not np.isfinite(fps) or fps <= 0:
        raise MotionError(f"fps must be a positive number, got {fps}")
    root_pos = np.asarray(root_pos, dtype=np.float64)
    root_quat = np.asarray(root_quat, dtype=np.float64)
    joint_pos = np.asarray(joint_pos, dtype=np.float64)
    T = root_pos.shape[0]
    if T < 2:
        raise MotionError(f"a motion needs at least 2 frames, got {T}")
    model = robot_model(robot)
    qpos = qpos_trajectory(robot, root_pos, root_quat, joint_pos)
    qvel = qvel_trajectory(model, qpos, fps)
    data = mujoco.MjData(model)
    bids = [model.body(b).id for b in robot.body_names]
    root_id = model.body(robot.root_body).id
    B = len(bids)
    body_pos = np.zeros((T, B, 3))
    body_quat = np.zeros((T, B, 4))
    body_lin = np.zeros((T, B, 3))
    body_ang = np.zeros((T, B, 3))
    root_lin = np.zeros((T, 3))
    root_ang = np.zeros((T, 3))
    vel6 = np.zeros(6)
    for t in range(T):
        data.qpos[:] = qpos[t]
        data.qvel[:] = qvel[t]
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_comVel(model, data)
        body_pos[t] = data.xpos[bids]
        body_quat[t] = data.xquat[bids]
        for i, b in enumerate(bids):
            mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_XBODY, b, vel6, 0)
            body_ang[t, i] = vel6[:3]
            body_lin[t, i] = vel6[3:]
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_XBODY, root_id, vel6, 0)
        root_ang[t] = vel6[:3]
        root_lin[t] = vel6[3:]
    qadr = joint_qpos_indices(model, robot.joint_names)
    dadr = joint_dof_indices(model, robot.joint_names)
    radr = int(model.jnt_qposadr[model.jnt_bodyid == root_id][0])
    extra: dict[str, Any] = {}
    if object_pos is not None:
        object_pos = np.asarray(object_pos, dtype=np.float64)
        if object_pos.shape != (T, 3):
            raise MotionError(f"object_pos has shape {object_pos.shape}, expected ({T}, 3)")
        if object_quat is None:
            object_quat = np.tile([1.0, 0, 0, 0], (T, 1))
        object_quat = np.asarray(object_quat, dtype=np.float64)
        if object_quat.shape != (T, 4):
            raise MotionError(f"object_quat has shape {object_quat.shape}, expected ({T}, 4)")
        object_quat = object_quat / np.linalg.norm(object_quat, axis=1, keepdims=True)
        if object_lin_vel is None:
            object_lin_vel = np.gradient(object_pos, 1.0 / fps, axis=0)
        if object_ang_vel is None:
            object_ang_vel = quat_angular_velocity(object_quat, fps)
        extra.update(object_pos=object_pos, object_quat=object_quat,
                     object_lin_vel=np.asarray(object_lin_vel),
                     object_ang_vel=np.asarray(object_ang_vel))
    if contact is not None:
        contact = np.asarray(contact, dtype=np.float64)
        if contact.ndim == 1:
            contact = contact[:, None]
        extra["contact"] = contact
    f32 = np.float32
    motion = Motion(
        fps=float(fps), robot=robot.name, joint_names=list(robot.joint_names),
        body_names=list(robot.body_names),
        joint_pos=qpos[:, qadr].astype(f32), joint_vel=qvel[:, dadr].astype(f32),
        root_pos=qpos[:, radr:radr + 3].astype(f32),
        root_quat=qpos[:, radr + 3:radr + 7].astype(f32), root_lin_vel=root_lin.astype(f32),
        root_ang_vel=root_ang.astype(f32), body_pos_w=body_pos.astype(f32),
        body_quat_w=body_quat.astype(f32), body_lin_vel_w=body_lin.astype(f32),
        body_ang_vel_w=body_ang.astype(f32),
        **{k: np.asarray(v, dtype=f32) for k, v in extra.items()},
        meta=dict(meta or {}),
    )
    motion.validate(robot.joint_names)
    return motion


def link_trajectory(robot: Robot, motion: Motion,
                    link: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pos [T,3], rotmat [T,3,3], lin_vel [T,3]) of an interaction link's site, world frame."""
    if link in robot.interaction_links:
        target = robot.interaction_links[link]
    else:
        raise MotionError(f"robot {robot.name} has no interaction link {link!r} (has: "
                          f"{', '.join(robot.interaction_links)})")
    if motion.joint_names != robot.joint_names:
        raise MotionError(f"motion joints do not match robot {robot.name}")
    model = robot_model(robot)
    objtype, oid = _site_or_body(model, target)
    qpos = qpos_trajectory(robot, motion.root_pos.astype(np.float64),
                           motion.root_quat.astype(np.float64),
                           motion.joint_pos.astype(np.float64))
    qvel = qvel_trajectory(model, qpos, motion.fps)
    data = mujoco.MjData(model)
    T = motion.num_frames
    pos, rot, vel = np.zeros((T, 3)), np.zeros((T, 3, 3)), np.zeros((T, 3))
    vel6 = np.zeros(6)
    for t in range(T):
        data.qpos[:] = qpos[t]
        data.qvel[:] = qvel[t]
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_comVel(model, data)
        if objtype == mujoco.mjtObj.mjOBJ_SITE:
            pos[t], rot[t] = data.site_xpos[oid], data.site_xmat[oid].reshape(3, 3)
        else:
            pos[t], rot[t] = data.xpos[oid], data.xmat[oid].reshape(3, 3)
        mujoco.mj_objectVelocity(model, data, objtype, oid, vel6, 0)
        vel[t] = vel6[3:]
    return pos, rot, vel


def site_positions(robot: Robot, qpos: np.ndarray, names: list[str]) -> np.ndarray:
    """[T, N, 3] world positions of sites or bodies for a [T, nq] qpos trajectory."""
    model = robot_model(robot)
    data = mujoco.MjData(model)
    refs = [_site_or_body(model, n) for n in names]
    out = np.zeros((qpos.shape[0], len(names), 3))
    for t in range(qpos.shape[0]):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        for i, (typ, oid) in enumerate(refs):
            out[t, i] = data.site_xpos[oid] if typ == mujoco.mjtObj.mjOBJ_SITE else data.xpos[oid]
    return out


def _slerp(times: np.ndarray, quat: np.ndarray, new_times: np.ndarray) -> np.ndarray:
    """Slerp a [T, ..., 4] wxyz track to new times."""
    shape = quat.shape
    flat = quat.reshape(shape[0], -1, 4)
    out = np.zeros((len(new_times), flat.shape[1], 4))
    for k in range(flat.shape[1]):
        rot = Rotation.from_quat(flat[:, k][:, [1, 2, 3, 0]])
        q = Slerp(times, rot)(new_times).as_quat()[:, [3, 0, 1, 2]]
        out[:, k] = q
    return out.reshape((len(new_times), *shape[1:]))


def resample(motion: Motion, fps: float) -> Motion:
    """The motion at another frame rate over the same duration.

    Linear interpolation for positions, velocities and joints, slerp for rotations, nearest
    frame for contact flags.
    """
    if not np.isfinite(fps) or fps <= 0:
        raise MotionError(f"fps must be a positive number, got {fps}")
    T = motion.num_frames
    times = np.arange(T) / motion.fps
    duration = motion.duration_s
    n = int(np.floor(duration * fps + 1e-6)) + 1
    new_times = np.minimum(np.arange(n) / fps, duration)
    if n < 2:
        raise MotionError(f"resampling {duration:.3f} s at {fps} fps leaves fewer than 2 frames")

    def lin(arr: np.ndarray) -> np.ndarray:
        flat = arr.reshape(T, -1).astype(np.float64)
        cols = [np.interp(new_times, times, flat[:, c]) for c in range(flat.shape[1])]
        return np.stack(cols, axis=1).reshape((n, *arr.shape[1:])).astype(np.float32)

    def rot(arr: np.ndarray) -> np.ndarray:
        return _slerp(times, arr.astype(np.float64), new_times).astype(np.float32)

    fields: dict[str, Any] = {}
    for name in ("joint_pos", "joint_vel", "root_pos", "root_lin_vel", "root_ang_vel",
                 "body_pos_w", "body_lin_vel_w", "body_ang_vel_w", "object_pos",
                 "object_lin_vel", "object_ang_vel"):
        arr = getattr(motion, name)
        fields[name] = None if arr is None else lin(arr)
    for name in ("root_quat", "body_quat_w", "object_quat"):
        arr = getattr(motion, name)
        fields[name] = None if arr is None else rot(arr)
    if motion.contact is not None:
        idx = np.clip(np.rint(new_times * motion.fps).astype(int), 0, T - 1)
        fields["contact"] = motion.contact[idx]
    out = Motion(fps=float(fps), robot=motion.robot, joint_names=list(motion.joint_names),
                 body_names=list(motion.body_names),
                 meta={**motion.meta, "resampled_from_fps": motion.fps}, **fields)
    out.validate()
    return out
