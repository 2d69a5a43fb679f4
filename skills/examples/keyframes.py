"""Keyframed motions: joint-angle keys, smooth interpolation, feet planted by MuJoCo kinematics.

The bundled examples are authored as a few poses in time. Joint angles are interpolated with a
clamped cubic spline (zero velocity at the first and last key), clipped to the joint ranges,
and the root is translated so that the stance foot stays where it was put: the root position is
solved from the foot sites that MuJoCo computes, never from hand-written forward kinematics.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import PchipInterpolator

from skills.kinematics import motion_from_qpos, qpos_trajectory, robot_model, site_positions
from skills.motion import Motion, MotionError
from skills.robots.base import Robot

LIMIT_MARGIN = 0.02  # rad kept clear of each joint's range


@dataclass
class Key:
    """A pose at ``time_s``: joint angles that differ from the clip's base pose."""

    time_s: float
    joints: dict[str, float] = field(default_factory=dict)
    stance: str = "both"  # the planted foot until the next key: left | right | both


def joint_track(robot: Robot, base: dict[str, float], keys: Sequence[Key],
                fps: float) -> np.ndarray:
    """[T, J] joint angles through the keys, sampled at ``fps`` from the first to the last key."""
    times = np.array([k.time_s for k in keys], dtype=np.float64)
    if len(times) < 2 or np.any(np.diff(times) <= 0):
        raise MotionError("keyframe times must be increasing (at least two keys)")
    names = robot.joint_names
    used = sorted({j for k in keys for j in k.joints} | set(base))
    unknown = [j for j in used if j not in names]
    if unknown:
        raise MotionError(f"robot {robot.name} has no joints {unknown}")
    default = {n: float(v) for n, v in zip(names, robot.default_joint_pos, strict=True)}
    values = np.array([[k.joints.get(n, base.get(n, default[n])) for n in names] for k in keys])
    spline = PchipInterpolator(times, values, axis=0)
    t = times[0] + np.arange(int(round((times[-1] - times[0]) * fps)) + 1) / fps
    q = spline(t)
    model = robot_model(robot)
    rng = np.array([model.jnt_range[model.joint(n).id] for n in names])
    limited = np.array([bool(model.jnt_limited[model.joint(n).id]) for n in names])
    lo = np.where(limited, rng[:, 0] + LIMIT_MARGIN, -np.inf)
    hi = np.where(limited, rng[:, 1] - LIMIT_MARGIN, np.inf)
    return np.clip(q, lo, hi)


def stance_track(keys: Sequence[Key], fps: float) -> list[str]:
    """The planted foot of every frame (the stance of the last key at or before it)."""
    t0 = keys[0].time_s
    n = int(round((keys[-1].time_s - t0) * fps)) + 1
    out = []
    for i in range(n):
        t = t0 + i / fps
        current = keys[0].stance
        for k in keys:
            if k.time_s <= t + 1e-9:
                current = k.stance
        out.append(current)
    return out


def plant_root(robot: Robot, joint_pos: np.ndarray, stance: Sequence[str],
               start_xy: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """[T, 3] root positions (upright root) keeping the stance foot fixed and its sole at z = 0.

    With both feet planted the midpoint of the two foot sites is held; a foot changes to stance
    where it is, so switching stance never makes the planted foot slide.
    """
    T = joint_pos.shape[0]
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (T, 1))
    qpos = qpos_trajectory(robot, np.zeros((T, 3)), quat, joint_pos)
    feet = site_positions(robot, qpos, list(robot.foot_sites[:2]))  # [T, 2, 3] root at origin
    root = np.zeros((T, 3))
    anchor_world: np.ndarray | None = None
    current = None
    for t in range(T):
        local = _stance_point(feet[t], stance[t])
        if stance[t] != current:
            if anchor_world is None:
                anchor_world = np.array([start_xy[0], start_xy[1], 0.0]) + local * [1, 1, 0]
            else:  # the new stance point, where it is now
                anchor_world = root[t - 1] + local
                anchor_world[2] = 0.0
            current = stance[t]
        root[t] = anchor_world - local
    return root


def _stance_point(feet: np.ndarray, stance: str) -> np.ndarray:
    if stance == "left":
        return feet[0]
    if stance == "right":
        return feet[1]
    if stance == "both":
        return feet.mean(axis=0)
    raise MotionError(f"stance must be left, right or both, got {stance!r}")


FootRule = Callable[[list[str], np.ndarray, list[str]], np.ndarray]


def keyed_motion(robot: Robot, base: dict[str, float], keys: Sequence[Key], fps: float,
                 meta: dict, feet: FootRule | None = None) -> Motion:
    """The Motion through the keys (MuJoCo computes every body quantity).

    ``feet(joint_names, q, stance)`` may adjust the planted feet's joints (e.g. keep them flat).
    """
    q = joint_track(robot, base, keys, fps)
    stance = stance_track(keys, fps)
    if feet is not None:
        q = feet(list(robot.joint_names), q, stance)
    root_pos = plant_root(robot, q, stance)
    root_quat = np.tile([1.0, 0.0, 0.0, 0.0], (q.shape[0], 1))
    return motion_from_qpos(robot, fps, root_pos, root_quat, q, meta=meta)
