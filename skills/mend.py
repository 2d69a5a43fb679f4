"""Mending a motion by hand: trim, smooth a frame range, re-solve a range with foot contacts
marked by the coach, retime a range (slow it down or speed it up), and the report recomputed
after each edit.

A retargeted motion is rarely perfect: the clip starts with the person walking into view, a
few frames jitter, or the contact detector missed a planted foot so the robot's foot skates.
Each operation returns a new Motion (motions are immutable once stored); frames it does not
edit keep their values bit for bit. Where a motion came from (its keypoint track, the first
track frame it starts at after trims, the contacts marked by hand) lives in its meta, so that
edits chain: ``track_first_frame``, ``contact_overrides`` (track frames) and ``edits``.

Pure domain code: it imports neither ``app`` nor ``storage``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mink
import mujoco
import numpy as np
from scipy.interpolate import CubicSpline
from scipy.signal import savgol_coeffs, savgol_filter
from scipy.spatial.transform import Rotation, RotationSpline

from skills.contacts import AIRBORNE, AUTO, PLANTED, runs
from skills.grounding import sole_heights
from skills.keypoints import KeypointError, KeypointTrack
from skills.kinematics import (
    default_qpos,
    joint_qpos_indices,
    motion_from_qpos,
    qpos_trajectory,
    robot_model,
)
from skills.motion import OPTIONAL_ARRAYS, REQUIRED_ARRAYS, Motion, MotionError
from skills.plain import plain
from skills.retarget import RetargetConfig, solve, trajectory_report
from skills.robots.base import Robot

FEET = {"left": (0,), "right": (1,), "both": (0, 1)}
STATES = {"planted": PLANTED, "airborne": AIRBORNE, "auto": AUTO}
VELOCITIES = ("joint_vel", "root_lin_vel", "root_ang_vel", "body_lin_vel_w", "body_ang_vel_w")
BLEND_S = 0.1  # a re-solved range fades in and out over this long at its inner edges
MAX_WINDOW_S = 2.0
MIN_RETIME, MAX_RETIME = 0.25, 4.0  # a range may last a quarter to four times as long


class MendError(ValueError):
    """An edit that cannot be applied; ``field`` names the request field at fault."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


@dataclass
class Mended:
    """The edited motion and the report before and after the edit."""

    motion: Motion
    edit: dict[str, Any]
    before: dict[str, Any]
    after: dict[str, Any]


def track_first_frame(motion: Motion) -> int:
    """The keypoint-track frame the motion's frame 0 was solved from (trims move it)."""
    return int(motion.meta.get("track_first_frame", 0))


def track_frames(motion: Motion) -> np.ndarray:
    """[T] the (fractional) keypoint-track frame each motion frame shows: after a retime it is
    no longer the first plus the frame number (``meta["track_frames"]``)."""
    frames = motion.meta.get("track_frames")
    if frames is not None and len(frames) == motion.num_frames:
        return np.asarray(frames, dtype=np.float64)
    return track_first_frame(motion) + np.arange(motion.num_frames, dtype=np.float64)


def check_range(motion: Motion, first: int, last: int, prefix: str = "") -> None:
    """MendError naming ``first``/``last`` unless 0 <= first <= last < frames."""
    T = motion.num_frames
    if not 0 <= first < T:
        raise MendError(f"{prefix}first", f"{prefix}first must be a frame from 0 to {T - 1}, "
                                          f"got {first}")
    if not first <= last < T:
        raise MendError(f"{prefix}last", f"{prefix}last must be a frame from {prefix}first "
                                         f"({first}) to {T - 1}, got {last}")


def _arrays(motion: Motion) -> dict[str, np.ndarray | None]:
    return {n: getattr(motion, n) for n in (*REQUIRED_ARRAYS, *OPTIONAL_ARRAYS)}


def trim(motion: Motion, first: int, last: int) -> Motion:
    """The frames ``first..last`` exactly (object and contact channels and meta kept)."""
    check_range(motion, first, last)
    if last - first + 1 < 2:
        raise MendError("last", "a trimmed motion needs at least 2 frames")
    fields = {n: None if a is None else np.array(a[first:last + 1])
              for n, a in _arrays(motion).items()}
    meta = {**motion.meta, "track_first_frame": track_first_frame(motion) + first}
    if "track_frames" in meta:
        meta["track_frames"] = [float(f) for f in track_frames(motion)[first:last + 1]]
    return Motion(fps=motion.fps, robot=motion.robot, joint_names=list(motion.joint_names),
                  body_names=list(motion.body_names), meta=meta, **fields)


def _ramp(T: int, first: int, last: int, n: int) -> np.ndarray:
    """[last-first+1] weights: 1 inside the range, a raised cosine over ``n`` frames at each
    edge that has a neighbour outside the range (none at the motion's own ends)."""
    i = np.arange(first, last + 1)
    x = np.ones(len(i))
    if first > 0:
        x = np.minimum(x, (i - first + 1) / (n + 1))
    if last < T - 1:
        x = np.minimum(x, (last - i + 1) / (n + 1))
    return 0.5 - 0.5 * np.cos(np.pi * np.clip(x, 0.0, 1.0))


def _slerp_to(a: Rotation, b: Rotation, w: np.ndarray) -> Rotation:
    """Per frame a -> b by ``w`` along the shortest arc."""
    return a * Rotation.from_rotvec((a.inv() * b).as_rotvec() * w[:, None])


def _rot(quat_wxyz: np.ndarray) -> Rotation:
    return Rotation.from_quat(np.asarray(quat_wxyz, np.float64)[:, [1, 2, 3, 0]])


def _wxyz(rot: Rotation) -> np.ndarray:
    return rot.as_quat()[:, [3, 0, 1, 2]]


def _splice(motion: Motion, robot: Robot, first: int, last: int, root_pos: np.ndarray,
            root_quat: np.ndarray, joint_pos: np.ndarray, meta: dict[str, Any]) -> Motion:
    """The motion with new root/joint values on ``first..last``: body quantities from MuJoCo's
    kinematics there, velocities on the range and its two neighbours re-differenced, every
    other value of every other frame copied unchanged."""
    old = _arrays(motion)
    rebuilt = motion_from_qpos(robot, motion.fps, root_pos, root_quat, joint_pos,
                               object_pos=motion.object_pos, object_quat=motion.object_quat,
                               object_lin_vel=motion.object_lin_vel,
                               object_ang_vel=motion.object_ang_vel, contact=motion.contact,
                               meta=meta)
    T = motion.num_frames
    fields: dict[str, np.ndarray | None] = {}
    for name, arr in old.items():
        if arr is None:
            fields[name] = None
            continue
        new = np.array(arr)
        a, b = (max(0, first - 1), min(T - 1, last + 1)) if name in VELOCITIES else (first, last)
        new[a:b + 1] = getattr(rebuilt, name)[a:b + 1]
        fields[name] = new
    out = Motion(fps=motion.fps, robot=motion.robot, joint_names=list(motion.joint_names),
                 body_names=list(motion.body_names), meta=meta, **fields)
    out.validate()
    return out


def _joint_limits(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    model = robot_model(robot)
    ids = [model.joint(n).id for n in robot.joint_names]
    limited = model.jnt_limited[ids].astype(bool)
    lo = np.where(limited, model.jnt_range[ids, 0], -np.inf)
    hi = np.where(limited, model.jnt_range[ids, 1], np.inf)
    return lo, hi


def window_frames(fps: float, window_s: float) -> int:
    """An odd Savitzky-Golay window of about ``window_s`` (at least 5 frames)."""
    return max(5, int(round(window_s * fps)) | 1)


def smooth(motion: Motion, robot: Robot, first: int, last: int, window: int) -> Motion:
    """Joint angles and the root trajectory on ``first..last`` smoothed by a Savitzky-Golay
    filter of ``window`` frames (quadratic), faded in at the range's inner edges so that it
    joins the untouched frames continuously. The root orientation is smoothed in the tangent
    space of each frame's own rotation (a weighted mean of the neighbours' rotation vectors
    relative to it), never by averaging quaternion components."""
    check_range(motion, first, last)
    T = motion.num_frames
    if window < 5 or window % 2 == 0:
        raise MendError("window_s", f"the smoothing window must be an odd number of at least "
                                    f"5 frames, got {window}")
    if window > T:
        raise MendError("window_s", f"the smoothing window ({window} frames) is longer than "
                                    f"the motion ({T} frames)")
    w = _ramp(T, first, last, window // 2)
    sl = slice(first, last + 1)
    joints = np.array(motion.joint_pos, np.float64)
    root = np.array(motion.root_pos, np.float64)
    sj = savgol_filter(joints, window, 2, axis=0, mode="interp")[sl]
    sr = savgol_filter(root, window, 2, axis=0, mode="interp")[sl]
    lo, hi = _joint_limits(robot)
    joints[sl] = np.clip(joints[sl] + w[:, None] * (sj - joints[sl]), lo, hi)
    root[sl] = root[sl] + w[:, None] * (sr - root[sl])
    rot = _rot(motion.root_quat)
    centre = rot[first:last + 1]
    coeffs = savgol_coeffs(window, 2)  # symmetric: weights of frames t-h..t+h, sum 1
    h = window // 2
    tangent = np.zeros((last - first + 1, 3))
    frames = np.arange(first, last + 1)
    for k, c in zip(range(-h, h + 1), coeffs, strict=True):
        nb = rot[np.clip(frames + k, 0, T - 1)]
        tangent += c * (centre.inv() * nb).as_rotvec()
    smoothed = centre * Rotation.from_rotvec(tangent)
    quat = np.array(motion.root_quat, np.float64)
    quat[sl] = _wxyz(_slerp_to(centre, smoothed, w))
    root, quat, joints = replant(motion, robot, first, last, root, quat, joints)
    return _splice(motion, robot, first, last, root, quat, joints, dict(motion.meta))


PLANTED_HEIGHT_M = 0.015  # a sole this close to the floor, ...
PLANTED_MIN_FRAMES = 4  # ... this many frames in a row, stands on it
REPLANT_ITERATIONS = 8


def planted_runs(motion: Motion, robot: Robot) -> dict[str, list[tuple[int, int]]]:
    """Per foot site, the runs of frames on which its sole stands on the floor."""
    down = sole_heights(robot, np.asarray(motion.root_pos, np.float64),
                        np.asarray(motion.root_quat, np.float64),
                        np.asarray(motion.joint_pos, np.float64)) < PLANTED_HEIGHT_M
    return {s: [(a, b) for a, b in runs(down[:, i]) if b - a + 1 >= PLANTED_MIN_FRAMES]
            for i, s in enumerate(robot.foot_sites)}


def replant(motion: Motion, robot: Robot, first: int, last: int, root: np.ndarray,
            quat: np.ndarray, joints: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smoothing moves the feet: joint angles and root averaged over a window slide a planted
    foot. Each foot that stands on the floor in ``motion`` is put back, on ``first..last``,
    at its mean position over that stand (the robot's legs re-solved by IK, the smoothed pose
    the posture target), so a smoothed range keeps its planted feet planted."""
    stands = planted_runs(motion, robot)
    if not any(stands.values()):
        return root, quat, joints
    model = robot_model(robot)
    data = mujoco.MjData(model)
    jq = joint_qpos_indices(model, robot.joint_names)
    q_old = qpos_trajectory(robot, np.asarray(motion.root_pos, np.float64),
                            np.asarray(motion.root_quat, np.float64),
                            np.asarray(motion.joint_pos, np.float64))
    held: dict[str, np.ndarray] = {}  # site -> [T, 3] where it stands (NaN: not standing)
    for site, rs in stands.items():
        sid = model.site(site).id
        pos = np.full((motion.num_frames, 3), np.nan)
        for a, b in rs:
            pts = []
            for t in range(a, b + 1):
                data.qpos[:] = q_old[t]
                mujoco.mj_kinematics(model, data)
                pts.append(data.site_xpos[sid].copy())
            pos[a:b + 1] = np.mean(pts, axis=0)
        held[site] = pos
    q_new = qpos_trajectory(robot, root, quat, joints)
    config = mink.Configuration(model)
    feet = {s: mink.FrameTask(s, "site", position_cost=100.0, orientation_cost=0.0)
            for s in held}
    # the root keeps its smoothed path: the legs, not the pelvis, reach back to the feet
    pelvis = mink.FrameTask(robot.root_body, "body", position_cost=50.0, orientation_cost=50.0)
    posture = mink.PostureTask(model, cost=1.0)
    limits = [mink.ConfigurationLimit(model)]
    dt = 1.0 / float(motion.fps)
    for t in range(first, last + 1):
        standing = [s for s in held if np.all(np.isfinite(held[s][t]))]
        if not standing:
            continue
        config.update(q_new[t])
        pelvis.set_target(config.get_transform_frame_to_world(robot.root_body, "body"))
        posture.set_target(q_new[t])
        tasks = [pelvis, posture]
        for s in standing:
            feet[s].set_target(mink.SE3.from_rotation_and_translation(
                config.get_transform_frame_to_world(s, "site").rotation(), held[s][t]))
            tasks.append(feet[s])
        for _ in range(REPLANT_ITERATIONS):
            vel = mink.solve_ik(config, tasks, dt, "daqp", damping=1e-3, limits=limits)
            config.integrate_inplace(vel, dt)
        q_new[t] = config.q
    return q_new[:, :3], q_new[:, 3:7], q_new[:, jq]


PLANT_ITERATIONS = 12
PLANT_BLEND_S = 0.2  # a planted range fades in and out over this long (the pelvis may move)
PLANT_PELVIS_COST = (5.0, 20.0)  # position, orientation: the feet's are 100, 20


def _yaw_of(R: np.ndarray, rest: np.ndarray) -> float:
    """The heading of a foot site of orientation ``R`` whose flat orientation is ``rest``."""
    fwd = R @ rest.T @ np.array([1.0, 0.0, 0.0])
    return float(np.arctan2(fwd[1], fwd[0]))


def _flat(yaw: float, rest: np.ndarray) -> np.ndarray:
    c, s_ = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]]) @ rest


def _site_poses(model: mujoco.MjModel, q: np.ndarray, sites: list[str]) -> np.ndarray:
    """[T, S, 4, 4] each site's world pose per qpos row."""
    data = mujoco.MjData(model)
    out = np.zeros((len(q), len(sites), 4, 4))
    ids = [model.site(s).id for s in sites]
    for t, qt in enumerate(q):
        data.qpos[:] = qt
        mujoco.mj_kinematics(model, data)
        for i, sid in enumerate(ids):
            out[t, i, :3, :3] = data.site_xmat[sid].reshape(3, 3)
            out[t, i, :3, 3] = data.site_xpos[sid]
    return out


def _fade(lo: int, hi: int, first: int, last: int, pad: int) -> np.ndarray:
    """[hi-lo+1] weights of frames lo..hi: 1 on first..last, a raised cosine down to 0 over
    ``pad`` frames either side."""
    i = np.arange(lo, hi + 1)
    x = np.clip(np.minimum((i - (first - pad - 1)) / (pad + 1), (last + pad + 1 - i) / (pad + 1)),
                0.0, 1.0)
    w = 0.5 - 0.5 * np.cos(np.pi * x)
    w[(i >= first) & (i <= last)] = 1.0
    return w


def plant(motion: Motion, robot: Robot, first: int, last: int, foot: str) -> Motion:
    """``foot`` (left, right, both) put flat on the floor on ``first..last`` and held there:
    where its site stands on average over the range, with its mean heading, the sole at
    the floor's height; the legs re-solved by IK around the motion's pose (the other foot
    keeps its pose, the pelvis its path where the legs reach), faded in and out over
    ``PLANT_BLEND_S`` either side. Mark planted for a motion without a keypoint track (a
    recording, a keyframed clip): a foot that hovers a centimetre above the floor for
    seconds leaves a floating-base policy to balance on the other leg."""
    from skills.retarget import floor_model, lowest_point, soles_by_site

    check_range(motion, first, last)
    if foot not in FEET:
        raise MendError("foot", f"foot must be left, right or both, got {foot!r}")
    sites = [robot.foot_sites[i] for i in FEET[foot] if i < len(robot.foot_sites)]
    if not sites:
        raise MendError("foot", f"robot {robot.name!r} has no {foot} foot")
    model = floor_model(robot)
    soles = soles_by_site(model, robot)
    if any(not soles[s] for s in sites):
        raise MendError("foot", f"robot {robot.name!r} has no sole geometry on its {foot} foot")
    T, fps = motion.num_frames, float(motion.fps)
    jq = joint_qpos_indices(model, robot.joint_names)
    q_old = qpos_trajectory(robot, np.asarray(motion.root_pos, np.float64),
                            np.asarray(motion.root_quat, np.float64),
                            np.asarray(motion.joint_pos, np.float64))
    # standing flat at the default pose: each site's orientation, its height over its sole
    data = mujoco.MjData(model)
    data.qpos[:] = default_qpos(model, robot)
    mujoco.mj_kinematics(model, data)
    rest = {s: data.site_xmat[model.site(s).id].reshape(3, 3).copy() for s in robot.foot_sites}
    height = {s: float(data.site_xpos[model.site(s).id][2]) - lowest_point(model, data, soles[s])
              for s in sites}
    pose = _site_poses(model, q_old, list(robot.foot_sites))
    pad = max(1, int(round(PLANT_BLEND_S * fps)))
    lo, hi = max(0, first - pad), min(T - 1, last + pad)
    w = _fade(lo, hi, first, last, pad)
    held: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for s in sites:
        k = robot.foot_sites.index(s)
        yaws = [_yaw_of(pose[t, k, :3, :3], rest[s]) for t in range(first, last + 1)]
        yaw = float(np.arctan2(np.mean(np.sin(yaws)), np.mean(np.cos(yaws))))
        pos = pose[first:last + 1, k, :3, 3].mean(axis=0)
        pos[2] = height[s]
        held[s] = (pos, _flat(yaw, rest[s]))
    config = mink.Configuration(model)
    tasks_of = {s: mink.FrameTask(s, "site", position_cost=100.0, orientation_cost=20.0)
                for s in robot.foot_sites}
    # the pelvis gives way where a straight leg cannot reach the floor (a foot that hovers
    # because the root is a centimetre high); the feet, held, outweigh it
    pelvis = mink.FrameTask(robot.root_body, "body", position_cost=PLANT_PELVIS_COST[0],
                            orientation_cost=PLANT_PELVIS_COST[1])
    posture = mink.PostureTask(model, cost=1.0)
    limits = [mink.ConfigurationLimit(model)]
    q_new = q_old.copy()
    for j, t in enumerate(range(lo, hi + 1)):
        config.update(q_old[t])
        pelvis.set_target(config.get_transform_frame_to_world(robot.root_body, "body"))
        posture.set_target(q_old[t])
        tasks = [pelvis, posture]
        for k, s in enumerate(robot.foot_sites):
            R, p = pose[t, k, :3, :3], pose[t, k, :3, 3]
            if s in held:
                a = Rotation.from_matrix(R)
                b = Rotation.from_matrix(held[s][1])
                R = (a * Rotation.from_rotvec((a.inv() * b).as_rotvec() * w[j])).as_matrix()
                p = (1.0 - w[j]) * p + w[j] * held[s][0]
            tasks_of[s].set_target(mink.SE3.from_rotation_and_translation(
                mink.SO3.from_matrix(R), p))
            tasks.append(tasks_of[s])
        for _ in range(PLANT_ITERATIONS):
            vel = mink.solve_ik(config, tasks, 1.0 / fps, "daqp", damping=1e-3, limits=limits)
            config.integrate_inplace(vel, 1.0 / fps)
        q_new[t] = config.q
    return _splice(motion, robot, lo, hi, q_new[:, :3], q_new[:, 3:7], q_new[:, jq],
                   dict(motion.meta))


def override_mask(num_frames: int, marks: list[dict[str, Any]]) -> np.ndarray:
    """[num_frames, 2] contact override (skills.contacts) from marks {first, last, foot,
    state} in track frames; later marks win."""
    out = np.full((num_frames, 2), AUTO, dtype=np.int8)
    for m in marks:
        a, b = max(0, int(m["first"])), min(num_frames - 1, int(m["last"]))
        for i in FEET[m["foot"]]:
            out[a:b + 1, i] = STATES[m["state"]]
    return out


def _check_track(motion: Motion, track: KeypointTrack) -> None:
    if motion.meta.get("retimed"):
        raise MendError("op", "the motion was retimed: its frames no longer match the keypoint "
                              "track's, so it cannot be re-solved (re-solve before retiming)")
    if abs(float(track.fps) - float(motion.fps)) > 1e-6:
        raise MendError("op", f"the keypoint track runs at {track.fps:g} fps and the motion at "
                              f"{motion.fps:g} fps: the motion was resampled and cannot be "
                              "re-solved")
    end = track_first_frame(motion) + motion.num_frames
    if end > track.num_frames:
        raise MendError("op", f"the motion reaches track frame {end - 1} but the keypoint "
                              f"track has {track.num_frames} frames")


def resolve(motion: Motion, robot: Robot, track: KeypointTrack, first: int, last: int,
            contacts: list[dict[str, Any]] | None = None,
            config: RetargetConfig | None = None) -> Motion:
    """Frames ``first..last`` solved again from the keypoint track, with the feet marked by
    hand (``contacts``: {first, last, foot: left|right|both, state: planted|airborne|auto} in
    motion frames, inside the range) replacing the detector there, on top of the marks of
    earlier edits. The range fades in and out over ``BLEND_S`` at inner edges. Without a
    ``config``, the track is solved as it was (``meta["balance"]``: with the balance pass)."""
    check_range(motion, first, last)
    _check_track(motion, track)
    if config is None:
        config = RetargetConfig(balance=bool(motion.meta.get("balance", False)))
    marks = list(motion.meta.get("contact_overrides") or [])
    off = track_first_frame(motion)
    for i, c in enumerate(contacts or []):
        prefix = f"contacts[{i}]."
        check_range(motion, int(c["first"]), int(c["last"]), prefix)
        if c["first"] < first or c["last"] > last:
            raise MendError(f"{prefix}first", f"{prefix}first..last ({c['first']}-{c['last']})"
                                              f" must lie in the re-solved range {first}-{last}")
        if c["foot"] not in FEET or c["state"] not in STATES:
            raise MendError(f"{prefix}foot", f"{prefix}foot must be one of {sorted(FEET)} and "
                                             f"state one of {sorted(STATES)}")
        marks.append({"first": int(c["first"]) + off, "last": int(c["last"]) + off,
                      "foot": c["foot"], "state": c["state"]})
    try:
        solved = solve(track, robot, config,
                       contact_overrides=override_mask(track.num_frames, marks))
    except KeypointError as exc:
        raise MendError("op", f"the keypoint track cannot be re-solved: {exc}") from exc
    q = solved.qpos[off:off + motion.num_frames]
    jq = joint_qpos_indices(robot_model(robot), robot.joint_names)
    T = motion.num_frames
    w = _ramp(T, first, last, max(1, min(int(round(BLEND_S * motion.fps)),
                                         (last - first) // 2)))
    sl = slice(first, last + 1)
    joints = np.array(motion.joint_pos, np.float64)
    root = np.array(motion.root_pos, np.float64)
    joints[sl] += w[:, None] * (q[sl][:, jq] - joints[sl])
    root[sl] += w[:, None] * (q[sl, :3] - root[sl])
    quat = np.array(motion.root_quat, np.float64)
    quat[sl] = _wxyz(_slerp_to(_rot(quat[sl]), _rot(q[sl, 3:7]), w))
    meta = {**motion.meta, "contact_overrides": marks}
    return _splice(motion, robot, first, last, root, quat, joints, meta)


def time_warp(num_frames: int, fps: float, first: int, last: int, factor: float
              ) -> np.ndarray:
    """[T'] the source time (in frames, fractional) of each frame of the motion whose frames
    ``first..last`` last ``factor`` times as long. The rate changes smoothly: a raised cosine
    over ``BLEND_S`` at each inner edge of the range, so that no velocity jumps where it
    starts or ends. The time added is rounded to whole frames, so the frames after the range
    fall on source frames (and are copied unchanged)."""
    T = num_frames
    n = max(1, int(round(BLEND_S * fps)))
    w = _ramp(T - 1, first, last - 1, n)  # per source interval first..last-1
    extra = int(round((factor - 1.0) * float(w.sum())))
    stretch = np.ones(T - 1)
    if w.sum() > 0:
        stretch[first:last] += extra * w / w.sum()
    if stretch.min() <= 0.05:
        raise MendError("factor", f"speeding frames {first}-{last} up by {1 / factor:.2g}x "
                                  "leaves no time for them: choose a longer range or a "
                                  "factor closer to 1")
    tau = np.concatenate([[0.0], np.cumsum(stretch)])  # the new time of each source frame
    src = np.interp(np.arange(int(round(tau[-1])) + 1), tau, np.arange(T, dtype=np.float64))
    return np.minimum(src, T - 1)


def retime(motion: Motion, robot: Robot, first: int, last: int, factor: float) -> Motion:
    """Frames ``first..last`` played ``factor`` times as slowly (``factor`` < 1: faster), e.g.
    a throw whose release needs more torque than the robot's motors have. The new frames are
    sampled from cubic splines of the root position and joint angles and a rotation spline
    of the root orientation (scipy), the object's track likewise, its velocities scaled by
    the new rate; the robot's velocities and body quantities come from MuJoCo's kinematics
    as for any motion. Frames before and after the range keep every value bit for bit, except
    the velocities of their two neighbours of the range. The keypoint track no longer matches
    the frames, so a retimed motion cannot be re-solved (``meta["retimed"]``)."""
    check_range(motion, first, last)
    if not np.isfinite(factor) or not MIN_RETIME <= factor <= MAX_RETIME:
        raise MendError("factor", f"factor must be from {MIN_RETIME} to {MAX_RETIME} (the "
                                  f"range lasts that many times as long), got {factor}")
    if last - first < 2:
        raise MendError("last", "a retimed range needs at least 3 frames")
    T = motion.num_frames
    s = time_warp(T, motion.fps, first, last, factor)
    on_source = np.abs(s - np.round(s)) < 1e-9
    kept = on_source & ((s < first) | (s > last))  # copied frames
    src = np.round(s).astype(int)
    times = np.arange(T, dtype=np.float64)
    rate = np.gradient(s)  # source frames per new frame
    root = CubicSpline(times, np.asarray(motion.root_pos, np.float64))(s)
    lo, hi = _joint_limits(robot)
    joints = np.clip(CubicSpline(times, np.asarray(motion.joint_pos, np.float64))(s), lo, hi)
    quat = _wxyz(RotationSpline(times, _rot(motion.root_quat))(s))
    obj: dict[str, np.ndarray | None] = {n: None for n in OPTIONAL_ARRAYS}
    if motion.object_pos is not None:
        obj["object_pos"] = CubicSpline(times, np.asarray(motion.object_pos, np.float64))(s)
    if motion.object_quat is not None:
        obj["object_quat"] = _wxyz(RotationSpline(times, _rot(motion.object_quat))(s))
    for name in ("object_lin_vel", "object_ang_vel"):
        arr = getattr(motion, name)
        if arr is not None:  # v(s(t)) ds/dt: the same path at the new pace
            a = np.asarray(arr, np.float64)
            obj[name] = np.stack([np.interp(s, times, a[:, k]) for k in range(a.shape[1])],
                                 axis=1) * rate[:, None]
    if motion.contact is not None:
        obj["contact"] = np.asarray(motion.contact)[src]
    root[kept] = np.asarray(motion.root_pos, np.float64)[src[kept]]
    joints[kept] = np.asarray(motion.joint_pos, np.float64)[src[kept]]
    quat[kept] = np.asarray(motion.root_quat, np.float64)[src[kept]]
    meta = {**motion.meta, "retimed": True,  # the video still plays along (the viewer)
            "track_frames": [round(float(f), 3) for f in np.interp(s, times, track_frames(motion))]}
    rebuilt = motion_from_qpos(robot, motion.fps, root, quat, joints, meta=meta, **obj)
    old = _arrays(motion)
    near = np.zeros(len(s), dtype=bool)  # kept frames next to a retimed one
    near[1:] |= kept[1:] & ~kept[:-1]
    near[:-1] |= kept[:-1] & ~kept[1:]
    fields: dict[str, np.ndarray | None] = {}
    for name, arr in old.items():
        if arr is None:
            fields[name] = None
            continue
        new = np.array(getattr(rebuilt, name))
        copy = kept & ~near if name in VELOCITIES else kept
        new[copy] = np.asarray(arr)[src[copy]]
        fields[name] = new.astype(np.asarray(arr).dtype)
    out = Motion(fps=motion.fps, robot=motion.robot, joint_names=list(motion.joint_names),
                 body_names=list(motion.body_names), meta=meta, **fields)
    out.validate()
    return out


def retimed_frame(motion: Motion, first: int, last: int, factor: float, frame: int) -> int:
    """The frame of the retimed motion that shows source ``frame`` (the nearest one): where
    a skill's interaction frame or window lands after ``retime``."""
    s = time_warp(motion.num_frames, motion.fps, first, last, factor)
    return int(np.argmin(np.abs(s - frame)))


def report(robot: Robot, motion: Motion, track: KeypointTrack | None = None,
           plausibility: bool = True) -> dict[str, Any]:
    """The retargeting figures the robot motion shows (with the keypoint error and the
    planted-foot figures when its track is given) and, unless told not to, the plausibility
    check."""
    qpos = qpos_trajectory(robot, np.asarray(motion.root_pos, np.float64),
                           np.asarray(motion.root_quat, np.float64),
                           np.asarray(motion.joint_pos, np.float64))
    ov = None
    if track is not None:
        ov = override_mask(track.num_frames, list(motion.meta.get("contact_overrides") or []))
    try:
        out = trajectory_report(robot, qpos, track, first_frame=track_first_frame(motion),
                                contact_overrides=ov)
    except KeypointError:  # a track without usable hips: what the robot motion alone shows
        out = trajectory_report(robot, qpos)
    if plausibility:
        from skills.plausibility import summary

        out["plausibility"] = summary(robot, motion)
    return out


def usable_track(motion: Motion, track: KeypointTrack | None) -> KeypointTrack | None:
    """``track`` if the motion's frames can be measured against it, else None."""
    if track is None:
        return None
    try:
        _check_track(motion, track)
    except MendError:
        return None
    return track


def apply(motion: Motion, robot: Robot, edit: dict[str, Any],
          track: KeypointTrack | None = None, before: dict[str, Any] | None = None) -> Mended:
    """One edit ({op: trim|smooth|resolve|retime|plant, first, last, ...}) and the reports
    around it.
    The new motion's meta keeps the old one's and appends the edit to ``edits``. ``before``:
    the source's report if already known (``report_before``: a motion never changes)."""
    if motion.robot != robot.name:
        raise MotionError(f"the motion is for robot {motion.robot!r}, not {robot.name!r}")
    op, first, last = edit.get("op"), int(edit["first"]), int(edit["last"])
    if op == "trim":
        new = trim(motion, first, last)
    elif op == "smooth":
        window_s = float(edit.get("window_s", 0.2))
        if not 0 < window_s <= MAX_WINDOW_S:
            raise MendError("window_s", f"window_s must be above 0 and at most {MAX_WINDOW_S}"
                                        f" seconds, got {window_s}")
        new = smooth(motion, robot, first, last, window_frames(motion.fps, window_s))
    elif op == "resolve":
        if track is None:
            raise MendError("op", "the motion has no keypoint track (it was not reconstructed "
                                  "from a video): it cannot be re-solved (op plant puts a "
                                  "foot on the floor without one)")
        new = resolve(motion, robot, track, first, last, edit.get("contacts") or [])
    elif op == "retime":
        if edit.get("factor") is None:
            raise MendError("factor", "retime needs a factor (how many times as long the "
                                      "range lasts)")
        new = retime(motion, robot, first, last, float(edit["factor"]))
    elif op == "plant":
        if edit.get("foot") is None:
            raise MendError("foot", "plant needs a foot (left, right or both)")
        new = plant(motion, robot, first, last, str(edit["foot"]))
    else:
        raise MendError("op", f"op must be trim, smooth, resolve, retime or plant, got {op!r}")
    if before is None:
        before = report_before(motion, robot, track)
    after = plain(report(robot, new, usable_track(new, track)))
    figures = {k: v for k, v in after.items() if k != "plausibility"}
    edit = plain(dict(edit))
    new.meta = plain({**new.meta, "edits": [*(motion.meta.get("edits") or []), edit],
                      "plausibility": after["plausibility"], "report": figures})
    return Mended(motion=new, edit=edit, before=plain(before), after=after)


def report_before(motion: Motion, robot: Robot, track: KeypointTrack | None) -> dict[str, Any]:
    """The report of a motion about to be edited (its stored plausibility check reused)."""
    out = report(robot, motion, usable_track(motion, track),
                 plausibility="plausibility" not in motion.meta)
    if "plausibility" in motion.meta:
        out["plausibility"] = motion.meta["plausibility"]
    return plain(out)

