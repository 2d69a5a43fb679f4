"""Keyframed motions: joint-angle keys, smooth interpolation, feet planted by MuJoCo kinematics.

The bundled examples are authored as a few poses in time. Joint angles are interpolated with a
clamped cubic spline (zero velocity at the first and last key), clipped to the joint ranges,
and the root is translated so that the stance foot stays where it was put: the root position is
solved from the foot sites that MuJoCo computes, never from hand-written forward kinematics.
A key may also pitch the pelvis forwards (``root_pitch``): a deep squat or a stoop needs it to
keep the centre of mass over the feet, since the ankles cannot bend far enough alone.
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
    root_pitch: float = 0.0  # rad, the pelvis pitched forwards (about y)


def key_times(keys: Sequence[Key]) -> np.ndarray:
    """The key times, refused unless increasing."""
    times = np.array([k.time_s for k in keys], dtype=np.float64)
    if len(times) < 2 or np.any(np.diff(times) <= 0):
        raise MotionError("keyframe times must be increasing (at least two keys)")
    return times


def frame_times(keys: Sequence[Key], fps: float) -> np.ndarray:
    """Every frame's time, at ``fps`` from the first key to the last."""
    times = key_times(keys)
    return times[0] + np.arange(int(round((times[-1] - times[0]) * fps)) + 1) / fps


def joint_track(robot: Robot, base: dict[str, float], keys: Sequence[Key],
                fps: float, at: np.ndarray | None = None) -> np.ndarray:
    """[T, J] joint angles through the keys, sampled at ``fps`` from the first to the last key
    (or at the times ``at``)."""
    times = key_times(keys)
    names = robot.joint_names
    used = sorted({j for k in keys for j in k.joints} | set(base))
    unknown = [j for j in used if j not in names]
    if unknown:
        raise MotionError(f"robot {robot.name} has no joints {unknown}")
    default = {n: float(v) for n, v in zip(names, robot.default_joint_pos, strict=True)}
    values = np.array([[k.joints.get(n, base.get(n, default[n])) for n in names] for k in keys])
    spline = PchipInterpolator(times, values, axis=0)
    q = spline(frame_times(keys, fps) if at is None else np.asarray(at, dtype=np.float64))
    model = robot_model(robot)
    rng = np.array([model.jnt_range[model.joint(n).id] for n in names])
    limited = np.array([bool(model.jnt_limited[model.joint(n).id]) for n in names])
    lo = np.where(limited, rng[:, 0] + LIMIT_MARGIN, -np.inf)
    hi = np.where(limited, rng[:, 1] - LIMIT_MARGIN, np.inf)
    return np.clip(q, lo, hi)


def root_pitch_track(keys: Sequence[Key], fps: float, at: np.ndarray | None = None) -> np.ndarray:
    """[T] pelvis pitch through the keys (the same spline as the joints)."""
    spline = PchipInterpolator(key_times(keys), [k.root_pitch for k in keys])
    return spline(frame_times(keys, fps) if at is None else np.asarray(at, dtype=np.float64))


def pitch_quat(pitch: np.ndarray) -> np.ndarray:
    """[T, 4] wxyz quaternions of a rotation by ``pitch`` about the world y axis."""
    half = 0.5 * np.asarray(pitch, dtype=np.float64)
    zero = np.zeros_like(half)
    return np.stack([np.cos(half), zero, np.sin(half), zero], axis=1)


def flat_feet(names: list[str], q: np.ndarray, stance: list[str],
              pitch: np.ndarray | None = None) -> np.ndarray:
    """Keep each planted foot level: ankle pitch = -(hip + knee + pelvis pitch), ankle roll =
    -hip roll.

    Exact with no hip yaw up to the pitch/roll commutator (~ pitch x roll, under 3 mm at the
    heel for the bundled clips).
    """
    q = q.copy()
    col = {n: i for i, n in enumerate(names)}
    lean = np.zeros(q.shape[0]) if pitch is None else np.asarray(pitch, dtype=np.float64)
    for side in ("left", "right"):
        planted = np.array([s in (side, "both") for s in stance])
        hip, knee = q[:, col[f"{side}_hip_pitch"]], q[:, col[f"{side}_knee"]]
        q[planted, col[f"{side}_ankle_pitch"]] = -(hip + knee + lean)[planted]
        q[planted, col[f"{side}_ankle_roll"]] = -q[planted, col[f"{side}_hip_roll"]]
    return q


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
               start_xy: tuple[float, float] = (0.0, 0.0),
               root_quat: np.ndarray | None = None) -> np.ndarray:
    """[T, 3] root positions keeping the stance foot fixed and its sole at z = 0.

    With both feet planted the midpoint of the two foot sites is held; a foot changes to stance
    where it is, so switching stance never makes the planted foot slide. The root orientation
    is ``root_quat`` (upright when not given).
    """
    T = joint_pos.shape[0]
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (T, 1)) if root_quat is None else root_quat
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


FootRule = Callable[[list[str], np.ndarray, list[str], np.ndarray], np.ndarray]


def keyed_pose(robot: Robot, base: dict[str, float], keys: Sequence[Key], fps: float,
               feet: FootRule | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(joint_pos [T, J], root_pos [T, 3], root_quat [T, 4]) through the keys.

    ``feet(joint_names, q, stance, pelvis_pitch)`` may adjust the planted feet's joints (e.g.
    keep them flat).
    """
    q = joint_track(robot, base, keys, fps)
    stance = stance_track(keys, fps)
    pitch = root_pitch_track(keys, fps)
    if feet is not None:
        q = feet(list(robot.joint_names), q, stance, pitch)
    root_quat = pitch_quat(pitch)
    return q, plant_root(robot, q, stance, root_quat=root_quat), root_quat


def keyed_motion(robot: Robot, base: dict[str, float], keys: Sequence[Key], fps: float,
                 meta: dict, feet: FootRule | None = None) -> Motion:
    """The Motion through the keys (MuJoCo computes every body quantity)."""
    q, root_pos, root_quat = keyed_pose(robot, base, keys, fps, feet)
    return motion_from_qpos(robot, fps, root_pos, root_quat, q, meta=meta)
