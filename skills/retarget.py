"""Retargeting: human 3D keypoints onto a robot, by inverse kinematics with mink.

Per frame, position tasks pull robot points (pelvis/hips, knees, feet, shoulders, elbows,
wrists, hands, head) to the uniformly scaled keypoints, frame tasks align the pelvis and
torso orientations with the hip and shoulder lines, and a posture task regularises towards the
default pose. Joint limits (mink.ConfigurationLimit) are hard constraints; each frame
warm-starts from the last and may move at most the joint velocity limit (mink.VelocityLimit).
Feet are kept on and above the floor: heel/toe targets never go below the robot's sole, and a
frame whose feet still dip below z = 0 is lifted.

Planted feet (``RetargetConfig.contact_constraints``): the foot contacts detected from the
keypoints (skills/contacts.py) hold each planted foot's heel, toe and ankle targets still and
at the floor for the whole contact, and a strong frame task holds the robot's foot site there,
flat, with the foot's heading: it outweighs the pelvis keypoints, so the root follows from the
stance feet rather than the feet from the root. The first frame is solved from the default
pose with many small steps under every limit, and frames with too few trusted keypoints (or
untrusted hips) are held from the last good frame instead of pulling the solve off. A limb that
still ends a frame inside the trunk or the other leg is pushed out to the self-collision
margin by a few extra steps (``SeparationTask``). With ``contact_constraints=False`` the solver
behaves as before those changes (ankle-speed stance lock), for before/after comparisons.

With a ball (``BallContact``, e.g. from a BallPlay-M clip) the IK model also holds the ball as
a mocap sphere placed at the scaled ball position each frame: a collision-avoidance limit keeps
the hand geoms out of it on every frame, and on contact frames a ``BallSurfaceTask`` per
touching hand drives the signed hand-ball distance to zero, so the hand's surface (not its
centre) rests on the ball's surface. A hand the moving ball ends up inside is pushed out to the
surface, and a frame that still ends with one inside gets a few extra IK steps.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import mink
import mujoco
import numpy as np

from skills.balance import zmp, zmp_path
from skills.contacts import (
    ContactConfig,
    FootContacts,
    agreement,
    apply_overrides,
    detect_contacts,
    runs,
)
from skills.ik_tasks import (
    BallSurfaceTask,
    PointsTask,
    SeparationTask,
    hand_ball_distance,
    min_pair_distance,
    pair_list,
)
from skills.keypoints import KeypointError, KeypointTrack
from skills.kinematics import default_qpos, motion_from_qpos, robot_model
from skills.motion import Motion, MotionError
from skills.robots.base import Robot
from skills.robots.scene import FLOOR_GEOM
from skills.support import footprint, outside

# keypoint -> task cost (position). Keypoints the robot does not map are ignored.
DEFAULT_COSTS = {
    "left_hip": 6.0, "right_hip": 6.0, "left_knee": 3.0, "right_knee": 3.0,
    "left_ankle": 5.0, "right_ankle": 5.0, "left_heel": 2.0, "right_heel": 2.0,
    "left_foot_index": 2.0, "right_foot_index": 2.0,
    "left_shoulder": 3.0, "right_shoulder": 3.0, "left_elbow": 3.0, "right_elbow": 3.0,
    "left_wrist": 4.0, "right_wrist": 4.0, "left_hand": 5.0, "right_hand": 5.0, "nose": 1.0,
    "left_hand_tip": 2.0, "right_hand_tip": 2.0,
}
# segments used to estimate the human-to-robot scale
SCALE_SEGMENTS = [
    ("left_hip", "left_knee"), ("right_hip", "right_knee"), ("left_knee", "left_ankle"),
    ("right_knee", "right_ankle"), ("left_shoulder", "left_elbow"),
    ("right_shoulder", "right_elbow"), ("left_elbow", "left_wrist"),
    ("right_elbow", "right_wrist"), ("mid_hip", "mid_shoulder"),
]


@dataclass
class RetargetConfig:
    """Tuning of the IK retargeter; the defaults suit 20-60 fps human tracks."""

    costs: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_COSTS))
    pelvis_orientation_cost: float = 2.0
    torso_orientation_cost: float = 1.0
    # Levenberg-Marquardt term of those two tasks. On bent-over poses their upright targets
    # conflict with the keypoints, a large-residual case where plain Gauss-Newton steps
    # oscillate (the G1's elbows and wrists flip by ~0.13 rad every frame of a pick-up) and
    # carry a hand into a ball. None: 1.0 when retargeting with a ball, else 0 (the tuning
    # the video path and its tests were measured with).
    orientation_lm_damping: float | None = None
    posture_cost: float = 0.05
    first_frame_iterations: int = 60
    iterations: int = 3  # per frame after the first (warm-started)
    damping: float = 1e-3
    max_joint_vel: float = 25.0  # rad/s between frames
    min_confidence: float = 0.3
    scale: float | None = None  # human -> robot; None: estimated from segment lengths
    solver: str = "daqp"
    lock_stance_feet: bool = True  # hold foot targets still while a foot is planted
    stance_height_m: float = 0.03  # above the foot's lowest height in the track
    stance_speed_mps: float = 0.3
    foot_lock_cost: float = 8.0
    floor_limit: bool = True  # feet may not pass below the floor (mink collision limit)
    self_collision_limit: bool = True  # forearms/hands stay out of the trunk, shins apart
    self_margin_m: float = 0.02  # kept between those pairs (absorbs linearisation jumps)
    ball_contact_cost: float = 50.0  # hand surface onto the ball surface on contact frames
    ball_contact_gap_m: float = 0.0  # signed hand-ball distance aimed for on contact frames
    ball_margin_m: float = 0.0  # the hands keep at least this far from the ball (collision limit)
    ball_settle_iterations: int = 3  # extra steps on a frame that ends with a hand in the ball
    ball_tolerance_m: float = 0.002  # penetration that needs no extra step
    # planted feet from the detected contacts (False: the ankle-speed lock of before)
    contact_constraints: bool = True
    contact: ContactConfig = field(default_factory=ContactConfig)
    contact_position_cost: float = 60.0  # foot site held on the floor: dominant over the hips
    contact_orientation_cost: float = 6.0  # ... flat, with the heading it landed with
    # Levenberg-Marquardt term of the planted-foot tasks: a foot out of reach means a
    # straight knee, a singular leg on which plain Gauss-Newton steps oscillate
    contact_lm_damping: float = 5.0
    # a planted foot is aimed this far into the floor and stopped on it by the floor limit: a
    # target exactly at the floor leaves the sole hovering where other tasks pull it up
    contact_press_m: float = 0.005
    # a foot not planted keeps its heel and toe this far above the floor: touching the floor
    # unplanted, it would slide (and a policy tracking it slip)
    swing_clearance_m: float = 0.015
    swing_lift_cost: float = 30.0  # ... lifting it there when its contact ends
    # balance (``skills.balance``): the CoM moved, at most ``balance_max_shift_m`` on x and
    # y, so that its zero-moment point stays over the planted soles (``balance_margin_m``
    # inside), its shift smooth over ``balance_smooth_s``; the track is then solved again
    # with a CoM task (``balance_cost``, x and y) aimed at that path, ``balance_passes``
    # times at most, until the ZMP is within ``balance_tolerance_m``. The keypoints give way
    # where balance needs it. Off by default (one more IK pass; measured in
    # benchmarks/RESULTS-train.md, "Balance": trained on, the dancer survives 35 % of its
    # motion instead of 17 %).
    balance: bool = False
    balance_cost: float = 100.0
    balance_margin_m: float = 0.02
    balance_smooth_s: float = 0.1
    balance_passes: int = 1
    balance_max_shift_m: float = 0.1
    balance_tolerance_m: float = 0.01
    # a balance pass starts its first frame from the previous pass's pose, not the default
    # one: this many full steps instead of ``first_frame_iterations``
    balance_first_iterations: int = 15
    min_keypoint_fraction: float = 0.5  # a frame with fewer trusted keypoints is held
    self_push_iterations: int = 4  # extra steps on a frame that ends with a limb in the body
    self_tolerance_m: float = 0.001  # self-penetration that needs no extra step


@dataclass
class RetargetResult:
    motion: Motion
    report: dict[str, Any]


@dataclass
class Solved:
    """Raw IK output: qpos per frame plus the scaling used and the quality report."""

    qpos: np.ndarray  # [T, nq]
    scale: float
    origin: np.ndarray  # [3] the point the human was scaled about (on the floor)
    report: dict[str, Any]
    contact: np.ndarray | None = None  # [T, 2] the planted feet the solve held
    first: int = 0  # the first frame solved (those before it copy it)

    def transform(self, points: np.ndarray) -> np.ndarray:
        """Apply the human -> robot scaling to other world points (e.g. a ball track)."""
        return self.origin + self.scale * (np.asarray(points) - self.origin)


@dataclass
class BallContact:
    """A ball the hands handle: it must never be inside a hand, and touching hands rest on it.

    In the track's coordinates; ``solve`` scales it with the human.
    """

    centre: np.ndarray  # [T, 3] ball centre per frame
    radius: float
    touching: np.ndarray  # [T, 2] bool: left / right hand on the ball (contact frames only)

    def validate(self, num_frames: int) -> None:
        """Refuse shapes that do not match the track (a programming error, said plainly)."""
        if self.centre.shape != (num_frames, 3) or self.touching.shape != (num_frames, 2):
            raise KeypointError(f"ball track shapes {self.centre.shape} / {self.touching.shape}"
                                f" do not match the track's {num_frames} frames")
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise KeypointError(f"ball radius must be positive, got {self.radius}")
        if not np.all(np.isfinite(self.centre)):
            raise KeypointError("the ball track has NaN or infinite positions")


HAND_SIDES = ("left", "right")
BALL_BODY = "retarget_ball"
BALL_GEOM = "retarget_ball_geom"

_floor_models: dict[str, mujoco.MjModel] = {}
_ball_models: dict[tuple[str, float], mujoco.MjModel] = {}


def floor_model(robot: Robot) -> mujoco.MjModel:
    """The robot on the floor plane (cached per MJCF): bodies, sites and qpos as the robot's."""
    from skills.robots.scene import build_scene_model

    key = robot.name + str(hash(robot.mjcf_xml))
    if key not in _floor_models:
        _floor_models[key] = build_scene_model(robot)
    return _floor_models[key]


def ball_model(robot: Robot, radius: float) -> mujoco.MjModel:
    """The floor model plus a mocap sphere of ``radius`` (cached; a few radii per robot).

    The sphere is added last, so every robot and floor geom id, and the qpos layout, are those
    of ``floor_model``; being a mocap body it adds no degree of freedom to the IK.
    """
    from skills.robots.scene import build_scene_spec

    key = (robot.name + str(hash(robot.mjcf_xml)), round(float(radius), 5))
    if key not in _ball_models:
        if len(_ball_models) >= 16:
            _ball_models.pop(next(iter(_ball_models)))
        spec = build_scene_spec(robot)
        body = spec.worldbody.add_body(name=BALL_BODY, mocap=True, pos=[0, 0, -10])
        body.add_geom(name=BALL_GEOM, type=mujoco.mjtGeom.mjGEOM_SPHERE,
                      size=[key[1], 0, 0], contype=1, conaffinity=1, rgba=[0.9, 0.45, 0.1, 1])
        _ball_models[key] = spec.compile()
    return _ball_models[key]


def hand_geoms(model: mujoco.MjModel, robot: Robot) -> dict[str, list[int]]:
    """Collision geoms of each hand (the body carrying the robot's ``{side}_hand`` site)."""
    out = {}
    for side in HAND_SIDES:
        site = robot.interaction_links.get(f"{side}_hand")
        if site is None:
            out[side] = []
            continue
        body = int(model.site_bodyid[model.site(site).id])
        out[side] = [g for g in range(model.ngeom) if int(model.geom_bodyid[g]) == body
                     and (model.geom_contype[g] or model.geom_conaffinity[g])]
    return out


def _virtual_keypoints(track: KeypointTrack) -> tuple[dict[str, np.ndarray],
                                                     dict[str, np.ndarray]]:
    """Positions [T,3] and confidences [T] by name, plus mid-hip/shoulder and hand centres."""
    pos = {n: track.positions[:, i].astype(np.float64) for i, n in enumerate(track.names)}
    conf = {n: track.confidence[:, i].astype(np.float64) for i, n in enumerate(track.names)}
    for a, b, mid in (("left_hip", "right_hip", "mid_hip"),
                      ("left_shoulder", "right_shoulder", "mid_shoulder")):
        if a in pos and b in pos:
            pos[mid] = (pos[a] + pos[b]) / 2
            conf[mid] = np.minimum(conf[a], conf[b])
    for side in ("left", "right"):
        parts = [f"{side}_wrist", f"{side}_index", f"{side}_pinky"]
        if all(p in pos for p in parts):
            pos[f"{side}_hand"] = sum(pos[p] for p in parts) / 3
            conf[f"{side}_hand"] = np.minimum.reduce([conf[p] for p in parts])
    return pos, conf


def _frame_kind(model: mujoco.MjModel, name: str) -> str:
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name) >= 0:
        return "site"
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name) >= 0:
        return "body"
    raise MotionError(f"robot has no body or site {name!r} for retargeting")


def _point(data: mujoco.MjData, model: mujoco.MjModel, name: str) -> np.ndarray:
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)
    if sid >= 0:
        return data.site_xpos[sid].copy()
    return data.xpos[model.body(name).id].copy()


def robot_keypoint_map(robot: Robot) -> dict[str, str]:
    """Keypoint -> robot frame, including the hand centres mapped to the hand links."""
    kmap = dict(robot.keypoint_map)
    for side in ("left", "right"):
        link = robot.interaction_links.get(f"{side}_hand")
        if link:
            kmap.setdefault(f"{side}_hand", link)
    return kmap


def default_pose_points(robot: Robot, names: list[str]) -> dict[str, np.ndarray]:
    """Robot points of keypoints at the default pose (for scale and floor clearances)."""
    model = robot_model(robot)
    data = mujoco.MjData(model)
    data.qpos[:] = default_qpos(model, robot)
    mujoco.mj_kinematics(model, data)
    kmap = robot_keypoint_map(robot)
    out = {k: _point(data, model, kmap[k]) for k in names if k in kmap}
    for a, b, mid in (("left_hip", "right_hip", "mid_hip"),
                      ("left_shoulder", "right_shoulder", "mid_shoulder")):
        if a in out and b in out:
            out[mid] = (out[a] + out[b]) / 2
    return out


def estimate_scale(robot: Robot, pos: dict[str, np.ndarray], good: np.ndarray) -> float:
    """Robot/human ratio of summed limb and trunk lengths (median over good frames)."""
    names = sorted({n for seg in SCALE_SEGMENTS for n in seg} - {"mid_hip", "mid_shoulder"}
                   | {"left_hip", "right_hip", "left_shoulder", "right_shoulder"})
    ref = default_pose_points(robot, names)
    human, rob = 0.0, 0.0
    for a, b in SCALE_SEGMENTS:
        if a in pos and b in pos and a in ref and b in ref:
            human += float(np.median(np.linalg.norm(pos[a][good] - pos[b][good], axis=1)))
            rob += float(np.linalg.norm(ref[a] - ref[b]))
    if human <= 1e-6:
        raise KeypointError("cannot estimate the human's size: the hip, knee, ankle, shoulder, "
                            "elbow and wrist keypoints are missing or coincide")
    scale = rob / human
    if not 0.2 <= scale <= 5.0:
        raise KeypointError(f"the human's limbs are {human:.3g} m long in total against the "
                            f"robot's {rob:.3g} m: not a plausible human size (positions must be "
                            "in metres)")
    return scale


def _frame_rotation(y_axis: np.ndarray, up: np.ndarray) -> np.ndarray | None:
    """Rotation with y along y_axis and z as close as possible to up (x = y cross z)."""
    y = y_axis / (np.linalg.norm(y_axis) + 1e-12)
    z = up - np.dot(up, y) * y
    nz = np.linalg.norm(z)
    if nz < 1e-6 or not np.isfinite(nz):
        return None
    z /= nz
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=1)


def soles_by_site(model: mujoco.MjModel, robot: Robot) -> dict[str, list[int]]:
    """Per foot site, the collision geoms of the body that carries it."""
    out = {}
    for s in robot.foot_sites:
        body = int(model.site_bodyid[model.site(s).id])
        out[s] = [g for g in range(model.ngeom) if int(model.geom_bodyid[g]) == body
                  and model.geom_contype[g] | model.geom_conaffinity[g]]
    return out


def _foot_geoms(model: mujoco.MjModel, robot: Robot) -> list[int]:
    return [g for geoms in soles_by_site(model, robot).values() for g in geoms]


def lowest_point(model: mujoco.MjModel, data: mujoco.MjData, geoms: list[int]) -> float:
    """Signed height of the lowest of ``geoms`` above the floor (negative: below), by MuJoCo.

    ``model`` must be a floor model (``floor_model``); heights are capped at 2 m.
    """
    floor = model.geom(FLOOR_GEOM).id
    return min((mujoco.mj_geomDistance(model, data, g, floor, 2.0, None) for g in geoms),
               default=2.0)


def self_collision_pairs(model: mujoco.MjModel, robot: Robot) -> list:
    """Geom pairs the retargeted motion must keep apart: forearms and hands vs the trunk,
    left vs right shin and foot (bodies found through the robot's keypoint map)."""
    kmap = robot_keypoint_map(robot)

    def body_of(name: str) -> int | None:
        target = kmap.get(name)
        if target is None:
            return None
        sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, target)
        if sid >= 0:
            return int(model.site_bodyid[sid])
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, target)
        return bid if bid >= 0 else None

    def geoms(bodies: set[int | None]) -> list[int]:
        return [g for g in range(model.ngeom) if int(model.geom_bodyid[g]) in bodies
                and (model.geom_contype[g] or model.geom_conaffinity[g])]

    trunk = {model.body(robot.root_body).id, model.body(robot.anchor_body).id}
    arms = {body_of(f"{s}_{p}") for s in ("left", "right") for p in ("elbow", "wrist", "hand")}
    legs = {s: {body_of(f"{s}_knee"), body_of(f"{s}_ankle")} for s in ("left", "right")}
    pairs = []
    for a, b in ((geoms(arms - {None} - trunk), geoms(trunk)),
                 (geoms(legs["left"] - {None}), geoms(legs["right"] - {None}))):
        if a and b:
            pairs.append((a, b))
    return pairs


def lock_stance(spos: dict[str, np.ndarray], good: np.ndarray, fps: float, height: float,
                speed: float) -> int:
    """Hold each planted foot's targets at their mean horizontal position (in place).

    A foot is planted on frames where its ankle keypoint is within ``height`` of its lowest
    height in the track and moves slower than ``speed``. Returns the number of (frame, foot)
    stance samples. Removes the jitter and slide of reconstructed feet that would otherwise
    become robot foot skating.
    """
    count = 0
    for side in ("left", "right"):
        ankle = spos.get(f"{side}_ankle")
        if ankle is None:
            continue
        ok = good & np.all(np.isfinite(ankle), axis=1)
        if ok.sum() < 3:
            continue
        vel = np.zeros(len(ankle))
        vel[1:-1] = np.linalg.norm(ankle[2:, :2] - ankle[:-2, :2], axis=1) * fps / 2
        vel[0], vel[-1] = vel[1], vel[-2]
        planted = ok & (ankle[:, 2] < np.nanmin(ankle[ok, 2]) + height) & (vel < speed)
        t = 0
        while t < len(planted):
            if not planted[t]:
                t += 1
                continue
            end = t
            while end + 1 < len(planted) and planted[end + 1]:
                end += 1
            if end - t >= 2:
                for k in (f"{side}_ankle", f"{side}_heel", f"{side}_foot_index"):
                    if k in spos:
                        seg = spos[k][t:end + 1]
                        spos[k][t:end + 1, :2] = np.nanmean(seg[:, :2], axis=0)
                count += end - t + 1
            t = end + 1
    return count


FOOT_PARTS = ("heel", "foot_index", "ankle")


def lock_contacts(spos: dict[str, np.ndarray], contact: np.ndarray,
                  stand_z: dict[str, float]) -> int:
    """Hold each planted foot's heel, toe and ankle targets still during each detected contact.

    ``contact`` [T, 2] (left, right) from ``detect_contacts``; the targets take their mean
    horizontal position over the contact and the height ``stand_z[k]`` that keypoint has on
    the robot standing on the floor. Returns the number of (frame, foot) contact samples.
    """
    count = 0
    for i, side in enumerate(HAND_SIDES):
        for a, b in runs(contact[:, i]):
            for part in FOOT_PARTS:
                k = f"{side}_{part}"
                if k not in spos:
                    continue
                seg = spos[k][a:b + 1]
                ok = np.all(np.isfinite(seg), axis=1)
                if not ok.any():
                    continue
                seg[:, :2] = seg[ok, :2].mean(axis=0)
                if k in stand_z:
                    seg[:, 2] = stand_z[k]
            count += b - a + 1
    return count


def _yaw(v: np.ndarray) -> float:
    return float(np.arctan2(v[1], v[0]))


def _rot_z(angle: float) -> np.ndarray:
    c, s_ = np.cos(angle), np.sin(angle)
    return np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class FootLock:
    """One detected contact of one foot: frames ``first..last`` hold the foot site at one pose.

    The position is where the robot's foot site stands when its heel/toe/ankle points sit on
    the held keypoint targets (``centre``): the default pose's site offset from those points,
    turned by the foot's heading, at the standing height. The heading is the robot foot's own
    as the contact starts (MediaPipe's toe-heel direction is too noisy to steer a leg by),
    the foot flat.
    """

    site: str
    first: int
    last: int
    centre: np.ndarray  # [3] mean of the held keypoint targets
    offset: np.ndarray  # [3] default pose: site minus the mean of the same robot points
    rest_rot: np.ndarray  # [3, 3] the site's orientation at the default pose (standing flat)
    press: float = 0.0  # aimed this far below the floor: the floor limit stops the sole on it
    target: mink.SE3 | None = None

    def set_heading(self, site_rot: np.ndarray) -> mink.SE3:
        """Fix the target from the foot's current orientation (only its yaw is kept)."""
        fwd = site_rot @ self.rest_rot.T @ np.array([1.0, 0.0, 0.0])
        Rz = _rot_z(_yaw(fwd))
        pos = self.centre + Rz @ self.offset
        pos[2] = self.centre[2] + self.offset[2] - self.press
        self.target = mink.SE3.from_rotation_and_translation(
            mink.SO3.from_matrix(Rz @ self.rest_rot), pos)
        return self.target


def foot_locks(robot: Robot, model: mujoco.MjModel, q_default: np.ndarray,
               spos: dict[str, np.ndarray], contact: np.ndarray, used: list[str]
               ) -> list[FootLock]:
    """A ``FootLock`` per contact run of each foot whose keypoints are on the robot."""
    data = mujoco.MjData(model)
    data.qpos[:] = q_default
    mujoco.mj_kinematics(model, data)
    kmap = robot_keypoint_map(robot)
    out = []
    for site in robot.foot_sites:
        side = "left" if site.startswith("left") else "right"
        parts = [f"{side}_{p}" for p in FOOT_PARTS if f"{side}_{p}" in used]
        if not parts:
            continue
        sid = model.site(site).id
        m0 = np.mean([_point(data, model, kmap[k]) for k in parts], axis=0)
        for a, b in runs(contact[:, HAND_SIDES.index(side)]):
            pts = [spos[k][a] for k in parts]
            if not all(np.all(np.isfinite(p)) for p in pts):
                continue
            centre = np.mean(pts, axis=0)
            # the held targets stand at the robot's own standing heights: centre z is m0's
            centre[2] = m0[2]
            out.append(FootLock(site=site, first=a, last=b, centre=centre,
                                offset=data.site_xpos[sid] - m0,
                                rest_rot=data.site_xmat[sid].reshape(3, 3).copy()))
    return out


def trusted_frames(conf: dict[str, np.ndarray], used: list[str], good: np.ndarray,
                   min_conf: float, min_fraction: float) -> np.ndarray:
    """[T] frames worth solving: a person, both hips trusted, and at least ``min_fraction`` of
    the used keypoints trusted (a frame MediaPipe half lost would drag the solve off)."""
    c = np.stack([conf[k] for k in used], axis=1)
    hips = (conf["left_hip"] >= min_conf) & (conf["right_hip"] >= min_conf)
    return good & hips & ((c >= min_conf).mean(axis=1) >= min_fraction)


# the balance figures of the quality report, kept from the first pass as ``<name>_unbalanced``
BALANCE_FIGURES = ("com_outside_planted_max_mm", "zmp_outside_planted_max_mm",
                   "zmp_outside_planted_frames")


def solve(track: KeypointTrack, robot: Robot, config: RetargetConfig | None = None,
          progress: Callable[[float], None] | None = None,
          overrides: dict[str, np.ndarray] | None = None,
          ball: BallContact | None = None,
          contact_overrides: np.ndarray | None = None) -> Solved:
    """IK over the whole track (``solve_pass``), then, with ``RetargetConfig.balance``, the
    balance passes: the centre of mass and the planted soles of the solved motion, the CoM
    path nearest it whose ZMP stays over them (``skills.balance.zmp_path``), and the track
    solved again with the CoM task aimed at that path. The report keeps the first pass's
    balance figures (``<figure>_unbalanced``) and the number of passes."""
    cfg = config or RetargetConfig()
    passes = 1 + (cfg.balance_passes if cfg.balance else 0)

    def part(i: int) -> Callable[[float], None] | None:
        return None if progress is None else (lambda f: progress((i + f) / passes))

    solved = solve_pass(track, robot, cfg, part(0), overrides, ball, contact_overrides)
    first_figures = {k: solved.report.get(k) for k in BALANCE_FIGURES}
    done = 0
    while (cfg.balance and cfg.contact_constraints and solved.contact is not None
           and done < cfg.balance_passes):
        com, polygons = planted_support(robot, solved.qpos, solved.contact)
        if zmp_outside(com, polygons, track.fps).max() <= cfg.balance_tolerance_m:
            break
        path = zmp_path(com, polygons, track.fps, cfg.balance_margin_m, cfg.balance_smooth_s,
                        cfg.balance_max_shift_m)
        targets = np.concatenate([path, com[:, 2:]], axis=1)
        done += 1
        solved = solve_pass(track, robot, cfg, part(done), overrides, ball, contact_overrides,
                            com_targets=targets, start=solved.qpos[solved.first])
    solved.report.update(balance_passes=done,
                         **{f"{k}_unbalanced": v for k, v in first_figures.items()})
    if progress is not None:
        progress(1.0)
    return solved


def support_at(model: mujoco.MjModel, data: mujoco.MjData, robot: Robot,
               planted: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """On ``data`` after ``mj_kinematics``: the centre of mass [3] and the corners [N, 2] of
    the soles ``planted`` [2] (None with no foot planted)."""
    mujoco.mj_comPos(model, data)
    down = [s_ for i, s_ in enumerate(robot.foot_sites[:len(HAND_SIDES)]) if planted[i]]
    corners = np.concatenate([footprint(data, model, s_) for s_ in down]) if down else None
    return data.subtree_com[1].copy(), corners


def planted_support(robot: Robot, qpos: np.ndarray, contact: np.ndarray
                    ) -> tuple[np.ndarray, list[np.ndarray | None]]:
    """Per frame of a solved motion: the centre of mass [T, 3] and the corners [N, 2] of the
    soles planted on that frame (None with no foot planted)."""
    model = floor_model(robot)
    data = mujoco.MjData(model)
    com = np.zeros((len(qpos), 3))
    polygons: list[np.ndarray | None] = []
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        com[t], corners = support_at(model, data, robot, contact[t])
        polygons.append(corners)
    return com, polygons


def zmp_outside(com: np.ndarray, polygons: list[np.ndarray | None], fps: float) -> np.ndarray:
    """[T] how far the ZMP lies outside the planted soles' polygon (m; 0 with none planted)."""
    z = zmp(com, fps)
    return np.array([0.0 if c is None else outside(z[t], c) for t, c in enumerate(polygons)])


def solve_pass(track: KeypointTrack, robot: Robot, config: RetargetConfig | None = None,
               progress: Callable[[float], None] | None = None,
               overrides: dict[str, np.ndarray] | None = None,
               ball: BallContact | None = None,
               contact_overrides: np.ndarray | None = None,
               com_targets: np.ndarray | None = None,
               start: np.ndarray | None = None) -> Solved:
    """One IK pass over the whole track; returns the qpos trajectory and the quality report.

    ``overrides`` replaces (virtual) keypoint positions [T,3] on the frames where they are
    finite, in the track's coordinates: e.g. hands placed on a ball's surface during contact.
    ``ball`` adds the ball to the IK (scaled with the human): no hand enters it, and the
    touching hands' surfaces are pulled onto its surface. ``contact_overrides`` [T, 2]
    (``skills.contacts.apply_overrides``) replaces the detected foot contacts where a coach
    marked a foot planted or airborne by hand. ``com_targets`` [T, 3] pulls the centre of mass
    (x, y) to each finite row (``solve`` aims it over the planted feet); ``start`` [nq] is the
    first solved frame's initial pose (a balance pass starts from the previous pass's).
    """
    cfg = config or RetargetConfig()
    track.validate()
    T = track.num_frames
    if T < 2:
        raise KeypointError(f"a keypoint track needs at least 2 frames, got {T}")
    if ball is not None:
        ball.validate(T)
    model = floor_model(robot)  # the robot plus the floor (same qpos layout), for the floor limit
    pos, conf = _virtual_keypoints(track)
    for k, arr in (overrides or {}).items():
        if k not in pos or arr.shape != pos[k].shape:
            raise KeypointError(f"override for {k!r} does not match the track")
        mask = np.all(np.isfinite(arr), axis=1)
        pos[k] = np.where(mask[:, None], arr, pos[k])
    good = np.asarray(track.detected, dtype=bool)
    if not good.any():
        raise KeypointError("no frame of the track has a detected person")
    kmap = robot_keypoint_map(robot)
    used = [k for k in cfg.costs if k in kmap and k in pos]
    for needed in ("left_hip", "right_hip"):
        if needed not in used:
            raise KeypointError(f"retargeting needs the {needed} keypoint (track has "
                                f"{len(track.names)} keypoints)")
    scale = cfg.scale if cfg.scale is not None else estimate_scale(robot, pos, good)
    usable = good
    contacts: FootContacts | None = None
    if cfg.contact_constraints:
        usable = trusted_frames(conf, used, good, cfg.min_confidence, cfg.min_keypoint_fraction)
        if not usable.any():
            raise KeypointError("no frame has both hips and at least "
                                f"{cfg.min_keypoint_fraction:.0%} of the keypoints with "
                                f"confidence >= {cfg.min_confidence}")
        try:
            contacts = detect_contacts(track, cfg.contact)
        except KeypointError:
            contacts = None  # no foot keypoints: nothing to plant
        if contacts is not None and contact_overrides is not None:
            contacts = replace(contacts, contact=apply_overrides(contacts.contact,
                                                                 contact_overrides))
    first = int(np.argmax(usable))
    origin = np.array([*pos["mid_hip"][first, :2], 0.0])
    spos = {k: origin + scale * (v - origin) for k, v in pos.items()}
    if ball is not None:  # same robot/floor geom ids and qpos layout, plus the mocap ball
        model = ball_model(robot, ball.radius * scale)
    ref = default_pose_points(robot, used)
    stance_frames = 0
    contact_mask = None
    swing_lift: dict[str, np.ndarray] = {}
    if contacts is not None:
        contact_mask = contacts.contact & usable[:, None]
        for i, side in enumerate(HAND_SIDES):
            for part in ("heel", "foot_index"):
                swing_lift[f"{side}_{part}"] = np.where(contact_mask[:, i], 0.0,
                                                        cfg.swing_clearance_m)
        stand_z = {k: float(ref[k][2]) for k in used
                   if any(k.endswith(p) for p in FOOT_PARTS) and k in ref}
        stance_frames = lock_contacts(spos, contact_mask, stand_z)
    elif cfg.lock_stance_feet:
        stance_frames = lock_stance(spos, good, track.fps, cfg.stance_height_m,
                                    cfg.stance_speed_mps)

    config_ik = mink.Configuration(model)
    # with planted feet, the keypoints are one PointsTask (the same objective, a fraction of
    # the cost per IK step); the solver before them keeps a FrameTask per keypoint
    frames = [(kmap[k], _frame_kind(model, kmap[k])) for k in used]
    points = (PointsTask(model, frames, [cfg.costs[k] for k in used])
              if cfg.contact_constraints else None)
    tasks = {} if points is not None else {
        k: mink.FrameTask(name, kind, position_cost=cfg.costs[k], orientation_cost=0.0)
        for k, (name, kind) in zip(used, frames, strict=True)}
    lm = cfg.orientation_lm_damping
    if lm is None:
        lm = 1.0 if ball is not None else 0.0
    pelvis_task = mink.FrameTask(robot.root_body, "body", position_cost=0.0,
                                 orientation_cost=cfg.pelvis_orientation_cost, lm_damping=lm)
    torso_task = mink.FrameTask(robot.anchor_body, "body", position_cost=0.0,
                                orientation_cost=cfg.torso_orientation_cost, lm_damping=lm)
    posture = mink.PostureTask(model, cost=cfg.posture_cost)
    q_default = default_qpos(model, robot)
    posture.set_target(q_default)
    conf_limit = mink.ConfigurationLimit(model)
    vel_limit = mink.VelocityLimit(model, {n: cfg.max_joint_vel for n in robot.joint_names})
    # rest orientation offsets: robot frame orientation at default pose vs the keypoint frame
    data0 = mujoco.MjData(model)
    data0.qpos[:] = q_default
    mujoco.mj_kinematics(model, data0)
    rest = {}
    for body, a, b, up_from in ((robot.root_body, "left_hip", "right_hip", None),
                                (robot.anchor_body, "left_shoulder", "right_shoulder", "mid_hip")):
        if a in ref and b in ref:
            up = np.array([0, 0, 1.0])
            if up_from == "mid_hip" and "mid_hip" in ref:
                up = (ref[a] + ref[b]) / 2 - ref["mid_hip"]
            R_kp = _frame_rotation(ref[a] - ref[b], up)
            R_body = data0.xmat[model.body(body).id].reshape(3, 3)
            rest[body] = R_kp.T @ R_body if R_kp is not None else None
    # keep heel/toe targets above the floor by the robot's own sole clearance
    floor_min = {k: float(ref[k][2]) for k in used
                 if k in ("left_heel", "right_heel", "left_foot_index", "right_foot_index")}

    # position-only tasks: target -> point. mink's frame error is an SE(3) logarithm whose
    # translation part is turned by the rotation error; against an identity target rotation a
    # link yawed by ~2.5 rad gets its position error turned by ~1 rad and Gauss-Newton crawls
    # (the feet hovered 2 cm above their targets after 60 first-frame steps). The new solver
    # aims each point target of a frame task (a planted foot's) at the link's current
    # rotation, so the error is the position error alone; the keypoints are world-frame
    # points (PointsTask).
    point_targets: dict[mink.FrameTask, np.ndarray] = {}

    # every frame's keypoint targets at once: [T, K, 3] and which are trusted [T, K]; heel and
    # toe targets kept above the floor by the sole's clearance (plus the swing lift)
    goal = np.stack([spos[k] for k in used], axis=1)
    goal_on = np.stack([conf[k] >= cfg.min_confidence if k in conf else np.ones(T, bool)
                        for k in used], axis=1) & np.all(np.isfinite(goal), axis=2)
    for i, k in enumerate(used):
        if k in floor_min:
            lift = swing_lift[k] if k in swing_lift else 0.0
            goal[:, i, 2] = np.maximum(goal[:, i, 2], floor_min[k] + lift)

    def frame_targets(t: int) -> list:
        point_targets.clear()
        active: list = []
        if points is not None:
            points.set_targets(np.where(goal_on[t, :, None], goal[t], 0.0), goal_on[t])
            active.append(points)
        else:
            for i in np.flatnonzero(goal_on[t]):  # an untrusted keypoint: no task this frame
                tasks[used[i]].set_target(mink.SE3.from_translation(goal[t, i]))
                active.append(tasks[used[i]])
        up = np.array([0, 0, 1.0])
        for body, task, a, b, up_vec in (
                (robot.root_body, pelvis_task, "left_hip", "right_hip", up),
                (robot.anchor_body, torso_task, "left_shoulder", "right_shoulder",
                 spos["mid_shoulder"][t] - spos["mid_hip"][t]
                 if "mid_shoulder" in spos else None)):
            if rest.get(body) is None or a not in spos or up_vec is None:
                continue
            if min(conf[a][t], conf[b][t]) < cfg.min_confidence:
                continue
            R = _frame_rotation(spos[a][t] - spos[b][t], up_vec)
            if R is None:
                continue
            R = R @ rest[body]
            task.set_target(mink.SE3.from_rotation(mink.SO3.from_matrix(R)))
            active.append(task)
        active.append(posture)
        return active

    # warm start: stand the robot at the first frame's pelvis with the hips' heading
    q = q_default.copy()
    q[:2] = spos["mid_hip"][first, :2]
    q[2] = robot.default_root_height + (spos["mid_hip"][first, 2] - ref["mid_hip"][2])
    R0 = _frame_rotation(spos["left_hip"][first] - spos["right_hip"][first],
                         np.array([0, 0, 1.0]))
    if R0 is not None and rest.get(robot.root_body) is not None:
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, (R0 @ rest[robot.root_body]).reshape(-1))
        q[3:7] = quat
    config_ik.update(q if start is None else start)
    dt = 1.0 / track.fps
    qpos = np.zeros((T, model.nq))
    foot_geoms = _foot_geoms(model, robot)
    if foot_geoms and cfg.floor_limit:
        floor_limit = mink.CollisionAvoidanceLimit(
            model, geom_pairs=[(foot_geoms, [FLOOR_GEOM])], minimum_distance_from_collisions=0.0,
            collision_detection_distance=0.05)
        conf_limit_list = [conf_limit, floor_limit]
    else:
        conf_limit_list = [conf_limit]
    self_pairs = self_collision_pairs(model, robot) if cfg.self_collision_limit else []
    if self_pairs:
        conf_limit_list.append(mink.CollisionAvoidanceLimit(
            model, geom_pairs=self_pairs, minimum_distance_from_collisions=cfg.self_margin_m,
            collision_detection_distance=0.1))
    fallback = [conf_limit] + ([floor_limit] if foot_geoms and cfg.floor_limit else [])
    # a foot that is not planted is lifted ``swing_clearance_m`` off the floor (a task: a
    # collision limit only forbids approaching) and kept there (a limit). The soft heel/toe
    # targets alone let a sweeping foot drag along the floor: the dancer's toe skims it, and
    # the reference's foot slid 30 cm on the floor, which a policy's foot would slip through.
    swing_limits: dict[int, mink.CollisionAvoidanceLimit] = {}
    swing_tasks: dict[int, SeparationTask] = {}
    if contact_mask is not None and cfg.floor_limit and cfg.swing_clearance_m > 0:
        floor_id = model.geom(FLOOR_GEOM).id
        soles = soles_by_site(model, robot)
        for i, site in enumerate(robot.foot_sites[:len(HAND_SIDES)]):
            sole = soles[site]
            if sole:
                swing_limits[i] = mink.CollisionAvoidanceLimit(
                    model, geom_pairs=[(sole, [FLOOR_GEOM])],
                    minimum_distance_from_collisions=cfg.swing_clearance_m,
                    collision_detection_distance=0.05)
                swing_tasks[i] = SeparationTask([(floor_id, g) for g in sole],
                                                cfg.swing_lift_cost, cfg.swing_clearance_m)
    relaxed = 0
    ball_tasks: dict[int, BallSurfaceTask] = {}
    ball_relaxed, ball_task_frames = 0, 0
    ball_limit: mink.CollisionAvoidanceLimit | None = None
    ball_geom = -1
    if ball is not None:
        ball_geom = model.geom(BALL_GEOM).id
        ball_mocap = int(model.body_mocapid[model.body(BALL_BODY).id])
        ball_s = origin + scale * (np.asarray(ball.centre, dtype=np.float64) - origin)
        hands = hand_geoms(model, robot)
        all_hand = [g for side in HAND_SIDES for g in hands[side]]
        if all_hand:
            # detection distance: more than a hand moves in one IK step, so none jumps inside
            ball_limit = mink.CollisionAvoidanceLimit(
                model, geom_pairs=[(all_hand, [ball_geom])],
                minimum_distance_from_collisions=cfg.ball_margin_m,
                collision_detection_distance=0.15)
            conf_limit_list.append(ball_limit)
            fallback.append(ball_limit)
        ball_tasks = {i: BallSurfaceTask(hands[side], ball_geom, cfg.ball_contact_cost,
                                         cfg.ball_contact_gap_m)
                      for i, side in enumerate(HAND_SIDES) if hands[side]}
    no_ball = [lim for lim in fallback if lim is not ball_limit]
    # contact lock: a robot sole that touched the floor on the previous frame stays where it
    # was while the human's ankle moves slowly (the foot is planted, not sliding)
    sole_geoms = soles_by_site(model, robot)
    lock_tasks = {s_: mink.FrameTask(s_, "site", position_cost=cfg.foot_lock_cost,
                                     orientation_cost=0.0) for s_ in robot.foot_sites}
    ankle_speed = {}
    for s_ in robot.foot_sites:
        side = "left" if s_.startswith("left") else "right"
        a = spos.get(f"{side}_ankle")
        v = np.full(T, np.inf)
        if a is not None and T > 1:
            v[1:] = np.linalg.norm(np.diff(a[:, :2], axis=0), axis=1) * track.fps
        ankle_speed[s_] = np.nan_to_num(v, nan=np.inf)
    planted: dict[str, np.ndarray] = {}
    locked_frames = 0
    # detected contacts: the foot site held on the floor, flat, for the whole contact
    contact_at: dict[str, list] = {}  # site -> per frame: its FootLock or None
    # position and orientation as two tasks: one SE(3) error would couple them (its
    # translation part is turned by the rotation error), and a foot that cannot be quite
    # flat would then hover above its target
    contact_tasks: dict[str, tuple[mink.FrameTask, mink.FrameTask]] = {}
    if contact_mask is not None:
        for lock in foot_locks(robot, model, q_default, spos, contact_mask, used):
            # not with a ball: lifting the robot out of a pressed foot's dip (``lift_feet``)
            # would carry the hands off the ball they hold
            lock.press = cfg.contact_press_m if cfg.floor_limit and ball is None else 0.0
            if lock.site not in contact_at:
                contact_at[lock.site] = [None] * T
                contact_tasks[lock.site] = (
                    mink.FrameTask(lock.site, "site", position_cost=cfg.contact_position_cost,
                                   orientation_cost=0.0, lm_damping=cfg.contact_lm_damping),
                    mink.FrameTask(lock.site, "site", position_cost=0.0,
                                   orientation_cost=cfg.contact_orientation_cost,
                                   lm_damping=cfg.contact_lm_damping))
            contact_at[lock.site][lock.first:lock.last + 1] = [lock] * (lock.last - lock.first + 1)
    sep_pairs = pair_list(model, self_pairs) if cfg.contact_constraints else []
    self_pushed = 0
    lifted = 0
    settled, pushed = 0, 0

    def ik_step(active: list, step: float, limits: list, is_first: bool) -> None:
        """One IK iteration in place; falls back to fewer limits when the QP has no solution."""
        nonlocal relaxed, ball_relaxed, pushed
        tasks = list(active)
        if cfg.contact_constraints:
            for task in tasks:
                p = point_targets.get(task)
                if p is not None:
                    rot = config_ik.get_transform_frame_to_world(task.frame_name,
                                                                 task.frame_type).rotation()
                    task.set_target(mink.SE3.from_rotation_and_translation(rot, p))
        for task in ball_tasks.values():  # a hand inside the ball is pushed out to its surface
            if task not in tasks and hand_ball_distance(model, config_ik.data, task.geoms,
                                                        ball_geom, 0.05)[0] < 0.0:
                tasks.append(task)
                pushed += 1
        try:
            vel = mink.solve_ik(config_ik, tasks, step, cfg.solver, damping=cfg.damping,
                                limits=limits)
        except mink.exceptions.NoSolutionFound:
            # the targets put a limb inside the body and the self-collision limit cannot
            # be met this step: solve without it (reported as a relaxed frame)
            relaxed += 1
            lim = fallback if is_first else [*fallback, vel_limit]
            try:
                vel = mink.solve_ik(config_ik, tasks, step, cfg.solver, damping=cfg.damping,
                                    limits=lim)
            except mink.exceptions.NoSolutionFound:
                if ball is None:
                    raise
                # the ball moved into a hand faster than the joints may move it out
                ball_relaxed += 1
                lim = no_ball if is_first else [*no_ball, vel_limit]
                vel = mink.solve_ik(config_ik, tasks, step, cfg.solver, damping=cfg.damping,
                                    limits=lim)
        config_ik.integrate_inplace(vel, step)

    def ball_penetration() -> float:
        """Deepest hand inside the ball now (0 when none is)."""
        d = [hand_ball_distance(model, config_ik.data, task.geoms, ball_geom, 0.05)[0]
             for task in ball_tasks.values()]
        return max(0.0, -min(d, default=0.0))

    def lift_feet() -> bool:
        """Lift the whole robot out of a residual floor dip the floor limit let through."""
        low = lowest_point(model, config_ik.data, foot_geoms) if foot_geoms else 0.0
        if low >= -1e-4:
            return False
        q_up = config_ik.q.copy()
        q_up[2] -= low
        config_ik.update(q_up)
        return True

    com_task = mink.ComTask(cost=[cfg.balance_cost, cfg.balance_cost, 0.0])

    new_first = cfg.contact_constraints  # the solve starts at the first trusted frame
    for t in range(T):
        if new_first and t < first:
            continue
        if not usable[t] and t > 0:
            qpos[t] = qpos[t - 1]
            continue
        active = frame_targets(t)
        if ball is not None:
            config_ik.data.mocap_pos[ball_mocap] = ball_s[t]
            config_ik.update()
            for i, task in ball_tasks.items():
                if ball.touching[t, i]:
                    active.append(task)
                    ball_task_frames += 1
        for site, per in contact_at.items():
            lock = per[t]
            if lock is not None:
                if lock.target is None:  # the contact starts: the foot's heading now
                    lock.set_heading(config_ik.data.site_xmat[model.site(site).id].reshape(3, 3))
                at, turn = contact_tasks[site]
                at.set_target(mink.SE3.from_translation(lock.target.translation()))
                point_targets[at] = lock.target.translation()
                turn.set_target(lock.target)
                active += [at, turn]
                locked_frames += 1
        if cfg.lock_stance_feet and t > first and contact_mask is None:
            for s_, task in lock_tasks.items():
                if s_ in planted and ankle_speed[s_][t] < cfg.stance_speed_mps:
                    task.set_target(mink.SE3.from_translation(planted[s_]))
                    active.append(task)
                    locked_frames += 1
        # the first frame: many full steps from the default pose without the velocity limit
        # (small steps under every limit end in other local minima: an arm the trunk's
        # limit keeps on the wrong side); what that leaves inside the body is pushed out below
        n_iter = cfg.iterations
        if t == first:
            n_iter = cfg.first_frame_iterations if start is None else cfg.balance_first_iterations
        swing = [lim for i, lim in swing_limits.items() if not contact_mask[t, i]]
        active += [task for i, task in swing_tasks.items() if not contact_mask[t, i]]
        limits = ([*conf_limit_list, *swing] if t == first
                  else [*conf_limit_list, *swing, vel_limit])
        step = dt if t == first else dt / n_iter
        is_first = t == first
        if com_targets is not None and np.all(np.isfinite(com_targets[t])):
            com_task.set_target(com_targets[t])
            active.append(com_task)
        for _ in range(n_iter):
            ik_step(active, step, limits, is_first)
        # the ball is moved, not driven: one it carried into a hand, or lifting the whole
        # robot out of the floor, can leave a hand inside it; settle with a few more steps
        was_lifted = False
        for _ in range(cfg.ball_settle_iterations if ball_tasks else 0):
            was_lifted |= lift_feet()
            if ball_penetration() <= cfg.ball_tolerance_m:
                break
            settled += 1
            ik_step(active, step, limits, is_first)
        pushes = cfg.self_push_iterations * (5 if t == first else 1) if sep_pairs else 0
        for _ in range(pushes):
            dmin, inside = min_pair_distance(model, config_ik.data, sep_pairs)
            if dmin >= -cfg.self_tolerance_m:
                break
            self_pushed += 1
            ik_step([*active, SeparationTask(inside, 100.0, cfg.self_margin_m)], step, limits,
                    is_first)
        if lift_feet() or was_lifted:
            lifted += 1
        q_t = config_ik.q.copy()
        qpos[t] = q_t
        planted = {}
        for s_ in robot.foot_sites:
            if sole_geoms[s_] and lowest_point(model, config_ik.data, sole_geoms[s_]) < 0.01:
                planted[s_] = config_ik.data.site_xpos[model.site(s_).id].copy()
        if progress is not None and (t % 10 == 0 or t == T - 1):
            progress((t + 1) / T)
    if first > 0:
        qpos[:first] = qpos[first]
    if contact_mask is None and not cfg.contact_constraints:
        try:  # the previous solver's motion, measured against the same detected contacts
            contact_mask = detect_contacts(track, cfg.contact).contact & good[:, None]
        except KeypointError:
            contact_mask = None
    report = quality_report(robot, qpos, spos, conf, used, kmap, cfg.min_confidence,
                            foot_geoms, usable, contacts=contact_mask, fps=track.fps)
    if ball is not None:
        report.update(ball_contact_hand_frames=ball_task_frames,
                      ball_limit_relaxed_steps=ball_relaxed, ball_push_out_steps=pushed,
                      ball_settle_steps=settled)
    report.update(scale=float(scale), frames=T, frames_lifted_off_floor=lifted,
                  human_stance_frames=stance_frames, foot_lock_frames=locked_frames,
                  self_collision_relaxed_steps=relaxed, self_collision_pairs=len(self_pairs),
                  self_push_out_steps=self_pushed, frames_held=int((good & ~usable).sum()),
                  contact_constraints=bool(contacts is not None),
                  frames_without_person=int((~good).sum()), fps=float(track.fps))
    return Solved(qpos=qpos, scale=float(scale), origin=origin, report=report,
                  contact=contact_mask, first=first)


def quality_report(robot: Robot, qpos: np.ndarray, spos: dict[str, np.ndarray],
                   conf: dict[str, np.ndarray], used: list[str], kmap: dict[str, str],
                   min_conf: float, foot_geoms: list[int], good: np.ndarray,
                   contacts: np.ndarray | None = None, fps: float = 30.0) -> dict[str, Any]:
    """Keypoint error after scaling, joint-limit violations, foot penetration and skating,
    frames with both soles off the floor; with the detected ``contacts`` [T, 2] also how
    often the robot's soles are on the floor exactly when the person's feet are planted, the
    skating of the feet while planted, and how far the centre of mass and the ZMP (at
    ``fps``) leave the planted soles."""
    model = floor_model(robot)  # geom ids of ``foot_geoms`` refer to this model
    data = mujoco.MjData(model)
    T = qpos.shape[0]
    errs = []
    low = np.zeros(T)
    foot_xy = np.zeros((T, len(robot.foot_sites), 2))
    foot_low = np.zeros((T, len(robot.foot_sites)))
    sole_geoms = soles_by_site(model, robot)
    pairs = self_collision_pairs(model, robot)
    self_min = 0.05
    two = contacts is not None and len(robot.foot_sites) == 2
    com = np.zeros((T, 3))
    polygons: list[np.ndarray | None] = []
    for t in range(T):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        if two:  # the balance figures, from this same kinematics
            com[t], corners = support_at(model, data, robot, contacts[t])
            polygons.append(corners)
        if good[t]:
            for k in used:
                if conf[k][t] >= min_conf and np.all(np.isfinite(spos[k][t])):
                    errs.append(np.linalg.norm(_point(data, model, kmap[k]) - spos[k][t]))
        low[t] = lowest_point(model, data, foot_geoms) if foot_geoms else 0.0
        for i, s in enumerate(robot.foot_sites):
            foot_xy[t, i] = data.site_xpos[model.site(s).id][:2]
            foot_low[t, i] = lowest_point(model, data, sole_geoms[s])
        for a_list, b_list in pairs:
            for ga in a_list:
                for gb in b_list:
                    self_min = min(self_min, mujoco.mj_geomDistance(model, data, ga, gb, 0.05,
                                                                    None))
    jids = [model.joint(n).id for n in robot.joint_names]
    jq = model.jnt_qposadr[jids]
    lo, hi = model.jnt_range[jids, 0], model.jnt_range[jids, 1]
    viol = int(np.sum((qpos[:, jq] < lo - 1e-6) | (qpos[:, jq] > hi + 1e-6)))
    stance = foot_low < 0.01  # sole within 1 cm of the floor: in contact
    both = stance[1:] & stance[:-1]
    slide = np.linalg.norm(foot_xy[1:] - foot_xy[:-1], axis=-1)
    skating = float(slide[both].mean() * 1000) if both.any() else 0.0
    errs_a = np.array(errs) if errs else np.zeros(1)
    off = ~stance.any(axis=1)
    extra: dict[str, Any] = {"both_feet_off_frames": int(off.sum())}
    if two:
        planted = np.asarray(contacts, bool)
        held = planted[1:] & planted[:-1]
        com_out = np.array([0.0 if c is None else outside(com[t, :2], c)
                            for t, c in enumerate(polygons)])
        zmp_out = zmp_outside(com, polygons, fps)
        extra.update(
            both_feet_off_frames_while_planted=int((off & planted.any(axis=1)).sum()),
            human_airborne_frames=int((~planted.any(axis=1)).sum()),
            stance_agreement=agreement(stance, planted),
            contact_frames=[int(n) for n in planted.sum(axis=0)],
            foot_skating_planted_mm_per_frame=float(slide[held].mean() * 1000)
            if held.any() else 0.0,
            # balance: how far the centre of mass leaves the planted soles' polygon
            com_outside_planted_max_mm=float(com_out.max() * 1000),
            com_outside_planted_frames=int((com_out > 0.02).sum()),
            zmp_outside_planted_max_mm=float(zmp_out.max() * 1000),
            zmp_outside_planted_frames=int((zmp_out > 0.02).sum()),
        )
    return {**extra,
        "mean_keypoint_error_m": float(errs_a.mean()),
        "max_keypoint_error_m": float(errs_a.max()),
        "joint_limit_violations": viol,
        "foot_penetration_max_mm": float(max(0.0, -low.min()) * 1000),
        "foot_skating_mm_per_frame": skating,
        "self_penetration_max_mm": float(max(0.0, -self_min) * 1000),
        "stance_fraction": float(stance.mean()),
    }


KEYPOINT_FIGURES = ("mean_keypoint_error_m", "max_keypoint_error_m")


def trajectory_report(robot: Robot, qpos: np.ndarray, track: KeypointTrack | None = None,
                      config: RetargetConfig | None = None, first_frame: int = 0,
                      contact_overrides: np.ndarray | None = None) -> dict[str, Any]:
    """The quality figures of a robot trajectory ``qpos`` [T, nq] edited after retargeting.

    Without a track only what the robot motion shows (penetration, skating, feet off the
    floor, self-penetration, joint limits); with the ``track`` it came from (its frames
    ``first_frame .. first_frame + T - 1``) also the keypoint error and the planted-foot
    figures, the keypoints scaled about the same origin as ``solve`` scales them and the
    contacts detected with the coach's ``contact_overrides`` [track frames, 2] applied.
    """
    cfg = config or RetargetConfig()
    model = floor_model(robot)
    foot_geoms = _foot_geoms(model, robot)
    T = int(qpos.shape[0])
    if track is None:
        rep = quality_report(robot, qpos, {}, {}, [], {}, cfg.min_confidence, foot_geoms,
                             np.zeros(T, bool))
        return {k: v for k, v in rep.items() if k not in KEYPOINT_FIGURES}
    track.validate()
    if first_frame < 0 or first_frame + T > track.num_frames:
        raise KeypointError(f"frames {first_frame}-{first_frame + T - 1} are not in the track "
                            f"({track.num_frames} frames)")
    pos, conf = _virtual_keypoints(track)
    good = np.asarray(track.detected, dtype=bool)
    kmap = robot_keypoint_map(robot)
    used = [k for k in cfg.costs if k in kmap and k in pos]
    if "left_hip" not in used or "right_hip" not in used or not good.any():
        raise KeypointError("the track has no detected hips to measure the motion against")
    scale = cfg.scale if cfg.scale is not None else estimate_scale(robot, pos, good)
    usable = good
    if cfg.contact_constraints:
        usable = trusted_frames(conf, used, good, cfg.min_confidence, cfg.min_keypoint_fraction)
    start = int(np.argmax(usable)) if usable.any() else int(np.argmax(good))
    origin = np.array([*pos["mid_hip"][start, :2], 0.0])
    sl = slice(first_frame, first_frame + T)
    spos = {k: (origin + scale * (v - origin))[sl] for k, v in pos.items()}
    try:
        contact = apply_overrides(detect_contacts(track, cfg.contact).contact,
                                  contact_overrides) & usable[:, None]
    except KeypointError:
        contact = None
    rep = quality_report(robot, qpos, spos, {k: v[sl] for k, v in conf.items()}, used, kmap,
                         cfg.min_confidence, foot_geoms, usable[sl],
                         contacts=None if contact is None else contact[sl], fps=track.fps)
    return {**rep, "scale": float(scale)}


def retarget(track: KeypointTrack, robot: Robot, config: RetargetConfig | None = None,
             progress: Callable[[float], None] | None = None,
             contact_overrides: np.ndarray | None = None) -> RetargetResult:
    """Retarget a keypoint track onto ``robot``; the report holds the quality figures.
    ``contact_overrides``: foot contacts marked by hand (see ``solve``)."""
    solved = solve(track, robot, config, progress, contact_overrides=contact_overrides)
    q = solved.qpos
    jq = robot_model(robot).jnt_qposadr[[robot_model(robot).joint(n).id
                                        for n in robot.joint_names]]
    motion = motion_from_qpos(robot, track.fps, q[:, :3], q[:, 3:7], q[:, jq],
                              meta={"source": "retarget", "report": solved.report})
    return RetargetResult(motion=motion, report=solved.report)
