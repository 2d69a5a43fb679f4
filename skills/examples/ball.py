"""Keyframed ball clips: the body from joint keys, the ball from the hands and from ballistics.

A ball clip is a keyframed clip (``skills.examples.keyframes``) with both feet planted, plus a
ball of the skill object's radius and restitution. Its object channels are physical by
construction rather than authored:

- the hands close on the ball by shoulder roll, solved per frame with MuJoCo's
  ``mj_geomDistance`` so that each palm box is ``gap`` from the surface of a ball centred
  between the two hands (``Grip`` keys give the gap over time: 0 while holding);
- while held (``holds``) the ball's centre is the midpoint of the two hand sites and it turns
  with the hands;
- before the first hold it rests on the floor where the hands will close on it; between holds
  it flies from the release state under gravity and bounces with the restitution
  (v_z -> -e v_z at z = radius).

Keys are fitted (``fit_keys``) so that the hands meet the ball where physics puts it: the
grasp pose of a pickup is moved until the held centre is at z = radius, the catch pose of a
bounce until it is at the apex of the rebound. ``ball_motion`` checks that the hands meet the
ball (within 2 mm) where a hold starts.
"""

from __future__ import annotations

import hashlib
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import mujoco
import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.optimize import brentq, least_squares
from scipy.spatial.transform import Rotation

from skills.examples.keyframes import (
    LIMIT_MARGIN,
    Key,
    flat_feet,
    frame_times,
    joint_track,
    key_times,
    pitch_quat,
    plant_root,
    root_pitch_track,
)
from skills.kinematics import (
    motion_from_qpos,
    qpos_trajectory,
    quat_angular_velocity,
    robot_model,
)
from skills.motion import Motion, MotionError
from skills.robots.base import Robot
from skills.robots.scene import OBJECT_BODY, OBJECT_GEOM, OBJECT_JOINT, build_scene_model

GRAVITY = 9.81
BALL: dict[str, float | str] = {  # a size 5 ball, pumped: the skill object and the scene's ball
    "kind": "ball", "radius": 0.12, "mass": 0.6, "restitution": 0.8, "friction": 0.8}
SIDES = ("left", "right")
MEET_TOL = 2e-3  # m: the hands must meet a flying ball this closely where a hold starts
SETTLED = 1e-3  # m/s: a rebound slower than this ends the bouncing


@dataclass
class Grip:
    """How far each palm is from the ball's surface at ``time_s`` (m; 0 = holding it).

    ``gap=None`` keeps the keyed shoulder roll at that key (hands not near a ball).
    """

    time_s: float
    gap: float | None


@dataclass
class BallClip:
    """Joint keys (both feet planted), the grip over time and the intervals the ball is held."""

    base: dict[str, float]
    keys: list[Key]
    grip: list[Grip]
    holds: list[tuple[float, float]]  # (first, last) time in the hands, s
    ball: dict[str, float | str] = field(default_factory=lambda: dict(BALL))

    @property
    def radius(self) -> float:
        return float(self.ball["radius"])

    @property
    def restitution(self) -> float:
        return float(self.ball["restitution"])


_scene_models: dict[tuple[str, str], mujoco.MjModel] = {}
_scene_lock = threading.Lock()


def scene_model(robot: Robot, ball: dict) -> mujoco.MjModel:
    """The robot's scene with ``ball`` (``skills.robots.scene``), compiled once."""
    key = (hashlib.sha1(robot.mjcf_xml.encode()).hexdigest(), repr(sorted(ball.items())))
    with _scene_lock:
        if key not in _scene_models:
            _scene_models[key] = build_scene_model(robot, ball)
        return _scene_models[key]


class HandsAndBall:
    """The robot's scene with the clip's ball: where the hands are and how far from the ball.

    Each instance has its own MjData, so clips can be built from several threads.
    """

    def __init__(self, robot: Robot, ball: dict) -> None:
        self.robot = robot
        self.model = scene_model(robot, ball)
        self.data = mujoco.MjData(self.model)
        self.nq = robot_model(robot).nq
        m = self.model
        self.ball_geom = m.geom(OBJECT_GEOM).id
        self.ball_adr = int(m.jnt_qposadr[m.joint(OBJECT_JOINT).id])
        self.sites = [m.site(robot.interaction_links[f"{s}_hand"]).id for s in SIDES]
        bodies = [int(m.site_bodyid[s]) for s in self.sites]
        self.hand_geoms = [[g for g in range(m.ngeom) if int(m.geom_bodyid[g]) == b
                            and (m.geom_contype[g] or m.geom_conaffinity[g])] for b in bodies]
        self.robot_geoms = [g for g in range(m.ngeom)
                            if int(m.geom_bodyid[g]) != m.body(OBJECT_BODY).id
                            and int(m.geom_bodyid[g]) != 0]  # not the ball, not the floor

    def place(self, qpos: np.ndarray, ball_pos: np.ndarray | None = None) -> None:
        """Robot at ``qpos``; the ball at ``ball_pos`` or, if None, between the hands."""
        d = self.data
        d.qpos[:self.nq] = qpos
        d.qpos[self.ball_adr:self.ball_adr + 3] = [0.0, 0.0, -10.0]
        d.qpos[self.ball_adr + 3:self.ball_adr + 7] = [1.0, 0.0, 0.0, 0.0]
        mujoco.mj_kinematics(self.model, d)
        pos = self.midpoint() if ball_pos is None else ball_pos
        d.qpos[self.ball_adr:self.ball_adr + 3] = pos
        mujoco.mj_kinematics(self.model, d)

    def midpoint(self) -> np.ndarray:
        return 0.5 * (self.data.site_xpos[self.sites[0]] + self.data.site_xpos[self.sites[1]])

    def hand_quats(self) -> np.ndarray:
        """[2, 4] wxyz orientation of the left and right hand sites."""
        out = np.zeros((2, 4))
        for i, s in enumerate(self.sites):
            mujoco.mju_mat2Quat(out[i], self.data.site_xmat[s])
        return out

    def gaps(self) -> np.ndarray:
        """[2] signed distance (m) from each hand's geoms to the ball (negative: inside)."""
        return np.array([min(mujoco.mj_geomDistance(self.model, self.data, g, self.ball_geom,
                                                     1.0, None) for g in geoms)
                         for geoms in self.hand_geoms])

    def body_gap(self) -> float:
        """Signed distance from the ball to the nearest robot geom other than the hands."""
        hands = {g for geoms in self.hand_geoms for g in geoms}
        return min(mujoco.mj_geomDistance(self.model, self.data, g, self.ball_geom, 1.0, None)
                   for g in self.robot_geoms if g not in hands)


def grip_track(clip: BallClip, times: np.ndarray, rest_gap: dict[float, float]) -> np.ndarray:
    """[T] palm-ball gap through the grip keys (``rest_gap``: the gaps of ``gap=None`` keys)."""
    t = np.array([g.time_s for g in clip.grip])
    if len(t) < 2 or np.any(np.diff(t) <= 0):
        raise MotionError("grip times must be increasing (at least two)")
    span = key_times(clip.keys)
    if t[0] > span[0] + 1e-9 or t[-1] < span[-1] - 1e-9:
        raise MotionError("the grip keys must span the joint keys")
    gap = [rest_gap[g.time_s] if g.gap is None else g.gap for g in clip.grip]
    return PchipInterpolator(t, gap)(times)


def close_hands(robot: Robot, clip: BallClip, q: np.ndarray, gap: np.ndarray) -> np.ndarray:
    """Set the (mirrored) shoulder roll of every frame so each palm is ``gap`` from a ball
    centred between the hands: the hands close on, hold and let go of the ball.

    The keys are left-right symmetric, so the left hand's gap is the right's too; the root
    does not change a gap, so the robot stands at the origin for it.
    """
    scene = HandsAndBall(robot, clip.ball)
    model = robot_model(robot)
    names = list(robot.joint_names)
    left, right = names.index("left_shoulder_roll"), names.index("right_shoulder_roll")
    lo, hi = model.jnt_range[model.joint("left_shoulder_roll").id] + [LIMIT_MARGIN, -LIMIT_MARGIN]
    hi = min(hi, 1.5)  # beyond this the arms are out to the sides: no ball between them
    out = q.copy()
    unit = np.tile([1.0, 0.0, 0.0, 0.0], (1, 1))
    for t in range(q.shape[0]):
        row = out[t:t + 1].copy()

        def excess(roll: float, row: np.ndarray = row, t: int = t) -> float:
            row[0, left], row[0, right] = roll, -roll
            scene.place(qpos_trajectory(robot, np.zeros((1, 3)), unit, row)[0])
            return float(scene.gaps()[0] - gap[t])

        a, b = excess(lo), excess(hi)
        if a > 0 or b < 0:
            raise MotionError(f"frame {t}: the hands cannot be {gap[t]:.3f} m from the ball "
                              f"(gap {a + gap[t]:.3f} to {b + gap[t]:.3f} m over the roll range)")
        out[t, left] = brentq(excess, lo, hi, xtol=1e-9)
        out[t, right] = -out[t, left]
    return out


def _rest_gaps(robot: Robot, clip: BallClip) -> dict[float, float]:
    """The gap the keyed shoulder roll leaves at each ``gap=None`` grip key."""
    free = [g.time_s for g in clip.grip if g.gap is None]
    if not free:
        return {}
    scene = HandsAndBall(robot, clip.ball)
    q = joint_track(robot, clip.base, clip.keys, 1.0, at=np.array(free))
    upright = np.tile([1.0, 0.0, 0.0, 0.0], (len(free), 1))
    qpos = qpos_trajectory(robot, np.zeros((len(free), 3)), upright, q)
    out = {}
    for t, row in zip(free, qpos, strict=True):
        scene.place(row)
        out[t] = float(scene.gaps()[0])
    return out


def pose_track(robot: Robot, clip: BallClip, times: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(joint_pos, root_pos, root_quat) at ``times``; the first one anchors the feet, so it
    must be the first key's time for the poses to match the clip's."""
    if any(k.stance != "both" for k in clip.keys):
        raise MotionError("a ball clip keeps both feet planted (stance 'both')")
    q = joint_track(robot, clip.base, clip.keys, 1.0, at=times)
    q = close_hands(robot, clip, q, grip_track(clip, times, _rest_gaps(robot, clip)))
    pitch = root_pitch_track(clip.keys, 1.0, at=times)
    stance = ["both"] * len(times)
    q = flat_feet(list(robot.joint_names), q, stance, pitch)
    root_quat = pitch_quat(pitch)
    return q, plant_root(robot, q, stance, root_quat=root_quat), root_quat


def held_centre(robot: Robot, clip: BallClip, time_s: float) -> np.ndarray:
    """Where the ball's centre is when the hands hold it at ``time_s``."""
    times = np.array([clip.keys[0].time_s, time_s])
    q, root, quat = pose_track(robot, clip, times)
    scene = HandsAndBall(robot, clip.ball)
    scene.place(qpos_trajectory(robot, root, quat, q)[1])
    return scene.midpoint().copy()


def fit_keys(robot: Robot, clip: BallClip, key_ids: Sequence[int], joints: Sequence[str],
             time_s: float, target: dict[int, float]) -> BallClip:
    """Offset ``joints`` (side-less names, both sides alike) in the keys ``key_ids`` so that the
    held ball's centre at ``time_s`` has the ``target`` coordinates ({axis: value})."""
    model = robot_model(robot)
    default = dict(zip(robot.joint_names, robot.default_joint_pos, strict=True))
    axes = sorted(target)
    if len(joints) > len(axes):
        raise MotionError("fit_keys needs at least as many target axes as joints")

    def moved(offset: np.ndarray) -> BallClip:
        keys = list(clip.keys)
        for i in key_ids:
            joint_values = dict(keys[i].joints)
            for j, d in zip(joints, offset, strict=True):
                for side in SIDES:
                    name = f"{side}_{j}"
                    value = joint_values.get(name, clip.base.get(name, default[name])) + d
                    lo, hi = model.jnt_range[model.joint(name).id]
                    joint_values[name] = float(np.clip(value, lo + LIMIT_MARGIN,
                                                       hi - LIMIT_MARGIN))
            keys[i] = replace(keys[i], joints=joint_values)
        return replace(clip, keys=keys)

    def residual(offset: np.ndarray) -> np.ndarray:
        centre = held_centre(robot, moved(offset), time_s)
        return np.array([centre[a] - target[a] for a in axes])

    sol = least_squares(residual, np.zeros(len(joints)), xtol=1e-12, ftol=1e-12,
                        diff_step=1e-6)
    if np.max(np.abs(sol.fun)) > 1e-5:
        raise MotionError(f"cannot bring the hands to the ball at {time_s} s "
                          f"(misses by {np.max(np.abs(sol.fun)):.4f} m)")
    return moved(sol.x)


def ballistic(p0: np.ndarray, v0: np.ndarray, dt: np.ndarray, radius: float,
              restitution: float) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """Positions and velocities at the increasing times ``dt`` after (p0, v0) under gravity,
    bouncing on the floor (z = radius: v_z -> -e v_z), and the bounce times."""
    if np.any(np.diff(dt) < 0):
        raise MotionError("ballistic times must be increasing")
    g = np.array([0.0, 0.0, -GRAVITY])
    pos, vel = np.zeros((len(dt), 3)), np.zeros((len(dt), 3))
    bounces: list[float] = []
    start, p, v = 0.0, np.array(p0, dtype=float), np.array(v0, dtype=float)
    for i, t in enumerate(dt):
        while True:  # bounce until the next floor contact is after t
            height = max(p[2] - radius, 0.0)
            hit = (v[2] + np.sqrt(v[2] ** 2 + 2.0 * GRAVITY * height)) / GRAVITY
            if hit <= 0.0 or start + hit > t:  # hit = 0: lying on the floor
                break
            p = p + v * hit + 0.5 * g * hit**2
            v = v + g * hit
            p[2], v[2] = radius, -restitution * v[2]
            start += hit
            bounces.append(start)
            if v[2] < SETTLED:
                v[2] = 0.0
        tau = t - start
        if v[2] == 0.0 and p[2] <= radius:  # rolling (no rolling resistance)
            pos[i], vel[i] = p + v * tau, v
        else:
            pos[i], vel[i] = p + v * tau + 0.5 * g * tau**2, v + g * tau
    return pos, vel, bounces


def ball_motion(robot: Robot, clip: BallClip, fps: float, meta: dict) -> Motion:
    """The clip's Motion with its object channels (ball pose and velocities) and the hand-ball
    contact channel (1 while held)."""
    times = frame_times(clip.keys, fps)
    T = len(times)
    q, root, quat = pose_track(robot, clip, times)
    qpos = qpos_trajectory(robot, root, quat, q)
    scene = HandsAndBall(robot, clip.ball)
    mid, hand_q = np.zeros((T, 3)), np.zeros((T, 4))
    for t in range(T):
        scene.place(qpos[t])
        mid[t] = scene.midpoint()
        quats = scene.hand_quats()
        if np.dot(quats[0], quats[1]) < 0:
            quats[1] = -quats[1]
        mean = quats.sum(axis=0)
        hand_q[t] = mean / np.linalg.norm(mean)
    t0 = times[0]
    holds = [(int(round((a - t0) * fps)), int(round((b - t0) * fps))) for a, b in clip.holds]
    if not holds or any(b < a for a, b in holds) or any(
            holds[i + 1][0] <= holds[i][1] for i in range(len(holds) - 1)):
        raise MotionError("holds must be increasing, non-overlapping intervals")
    pos, vel = np.zeros((T, 3)), np.zeros((T, 3))
    rot = np.tile([1.0, 0.0, 0.0, 0.0], (T, 1))
    ang = np.zeros((T, 3))
    contact = np.zeros((T, 1))
    bounces: list[float] = []
    first = holds[0][0]
    if first > 0:  # at rest on the floor where the hands will close on it
        if abs(mid[first, 2] - clip.radius) > MEET_TOL:
            raise MotionError(f"the hands close at z = {mid[first, 2]:.3f} m, not on a ball "
                              f"resting on the floor (z = {clip.radius} m)")
        pos[:first + 1] = mid[first] * [1, 1, 0] + [0, 0, clip.radius]
    before = Rotation.identity()
    for n, (a, b) in enumerate(holds):
        if a > 0 and n > 0 and np.linalg.norm(pos[a] - mid[a]) > MEET_TOL:
            raise MotionError(f"the hands miss the ball at frame {a} by "
                              f"{np.linalg.norm(pos[a] - mid[a]):.4f} m")
        pos[a:b + 1] = mid[a:b + 1]
        rel = Rotation.from_quat(hand_q[a:b + 1][:, [1, 2, 3, 0]])
        turned = rel * rel[0].inv() * before
        rot[a:b + 1] = turned.as_quat()[:, [3, 0, 1, 2]]
        if b > a:
            vel[a:b + 1] = np.gradient(pos[a:b + 1], 1.0 / fps, axis=0)
            ang[a:b + 1] = quat_angular_velocity(rot[a:b + 1], fps)
        contact[a:b + 1] = 1.0
        end = holds[n + 1][0] if n + 1 < len(holds) else T - 1
        if end > b:  # in flight from the release state
            v0 = (pos[b] - pos[b - 1]) * fps if b > a else np.zeros(3)
            w0 = quat_angular_velocity(rot[max(b - 1, a):b + 1], fps)[-1] if b > a else np.zeros(3)
            span = np.arange(1, end - b + 1) / fps
            p, v, hit = ballistic(pos[b], v0, span, clip.radius, clip.restitution)
            pos[b + 1:end + 1], vel[b + 1:end + 1] = p, v
            spin = Rotation.from_rotvec(span[:, None] * w0[None]) * turned[-1]
            rot[b + 1:end + 1] = spin.as_quat()[:, [3, 0, 1, 2]]
            ang[b + 1:end + 1] = w0
            bounces += [float(times[b] + h) for h in hit]
            before = spin[-1]
    meta = {**meta, "object": dict(clip.ball), "contact_channels": ["hand_ball"],
            "ball_holds_s": [[float(times[a]), float(times[b])] for a, b in holds],
            "ball_bounces_s": bounces}
    return motion_from_qpos(robot, fps, root, quat, q, object_pos=pos, object_quat=rot,
                            object_lin_vel=vel, object_ang_vel=ang, contact=contact, meta=meta)
