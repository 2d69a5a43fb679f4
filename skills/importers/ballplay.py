"""SkillMimic BallPlay-M clips: a human and a basketball from optical motion capture.

The human's body positions become a keypoint track that is retargeted onto the robot; the
ball track (scaled with the human) and the hand-ball contact flag become the motion's object
and contact channels.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from skills.importers import MIN_FRAMES, ImportResult
from skills.keypoints import KeypointError, KeypointTrack
from skills.kinematics import motion_from_qpos, robot_model
from skills.motion import MotionError
from skills.retarget import solve
from skills.robots.base import Robot

COLUMNS = 337
NUM_BODIES = 53
BALL_RADIUS = 0.12
DEFAULT_FPS = 60.0
# mocap_humanoid.xml bodies in document order (the order of columns 165..323)
MOCAP_BODIES = [
    "Pelvis", "L_Hip", "L_Knee", "L_Ankle", "L_Toe", "R_Hip", "R_Knee", "R_Ankle", "R_Toe",
    "Torso", "Spine", "Spine2", "Chest", "Neck", "Head", "L_Thorax", "L_Shoulder", "L_Elbow",
    "L_Wrist", "L_Index1", "L_Index2", "L_Index3", "L_Middle1", "L_Middle2", "L_Middle3",
    "L_Pinky1", "L_Pinky2", "L_Pinky3", "L_Ring1", "L_Ring2", "L_Ring3", "L_Thumb1", "L_Thumb2",
    "L_Thumb3", "R_Thorax", "R_Shoulder", "R_Elbow", "R_Wrist", "R_Index1", "R_Index2",
    "R_Index3", "R_Middle1", "R_Middle2", "R_Middle3", "R_Pinky1", "R_Pinky2", "R_Pinky3",
    "R_Ring1", "R_Ring2", "R_Ring3", "R_Thumb1", "R_Thumb2", "R_Thumb3",
]
TO_KEYPOINT = {}
for _s, _side in (("L", "left"), ("R", "right")):
    TO_KEYPOINT.update({
        f"{_s}_Hip": f"{_side}_hip", f"{_s}_Knee": f"{_side}_knee",
        f"{_s}_Ankle": f"{_side}_ankle", f"{_s}_Toe": f"{_side}_foot_index",
        f"{_s}_Shoulder": f"{_side}_shoulder", f"{_s}_Elbow": f"{_side}_elbow",
        f"{_s}_Wrist": f"{_side}_wrist", f"{_s}_Index1": f"{_side}_index",
        f"{_s}_Pinky1": f"{_side}_pinky", f"{_s}_Middle3": f"{_side}_hand_tip",
    })


def load_tensor(path: Path) -> np.ndarray:
    """The clip as a float64 [T, 337] array; MotionError when it is anything else."""
    import torch

    try:
        obj = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as exc:
        raise MotionError(f"not a readable torch tensor file: {str(exc).splitlines()[0]}") from exc
    if not isinstance(obj, torch.Tensor):
        raise MotionError(f"the file holds a {type(obj).__name__}, expected one tensor [T, 337]")
    if obj.ndim != 2 or obj.shape[1] != COLUMNS:
        raise MotionError(f"wrong tensor shape {tuple(obj.shape)}, expected (T, {COLUMNS})")
    arr = obj.detach().to(torch.float64).numpy()
    if arr.shape[0] < MIN_FRAMES:
        raise MotionError(f"too few frames: {arr.shape[0]}, at least {MIN_FRAMES} needed")
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        raise MotionError(f"frame {int(np.argmin(finite))} has NaN or infinite values")
    return arr


def keypoints_from_clip(arr: np.ndarray, fps: float) -> KeypointTrack:
    bodies = arr[:, 165:165 + 3 * NUM_BODIES].reshape(-1, NUM_BODIES, 3)
    names = [TO_KEYPOINT[b] for b in MOCAP_BODIES if b in TO_KEYPOINT]
    idx = [MOCAP_BODIES.index(b) for b in MOCAP_BODIES if b in TO_KEYPOINT]
    T = arr.shape[0]
    return KeypointTrack(fps=fps, names=names, positions=bodies[:, idx],
                         confidence=np.ones((T, len(names))), detected=np.ones(T, dtype=bool))


def hand_overrides(track: KeypointTrack, ball: np.ndarray, contact: np.ndarray,
                   reach: float = 0.12, palm_offset: float = 0.045) -> dict[str, np.ndarray]:
    """Hand-centre targets on the ball's surface for the hands touching it on contact frames.

    The mocap hand centre (wrist and knuckles) sits on the back of the hand, several cm off the
    ball; the robot's hand link is its palm. A hand within ``reach`` of the ball surface on a
    contact frame is placed at radius + ``palm_offset`` (about half a hand thickness plus the
    palm box corners) from the centre, towards the human hand.
    """
    out = {}
    for side in ("left", "right"):
        parts = [track.get(f"{side}_{p}").astype(np.float64) for p in ("wrist", "index", "pinky")]
        centre = sum(parts) / 3
        offset = centre - ball
        dist = np.linalg.norm(offset, axis=1)
        touch = (contact > 0.5) & (dist - BALL_RADIUS < reach)
        target = np.full_like(centre, np.nan)
        unit = offset[touch] / dist[touch, None]
        target[touch] = ball[touch] + unit * (BALL_RADIUS + palm_offset)
        out[f"{side}_hand"] = target
    return out


def hand_ball_gap(robot: Robot, motion, radius: float) -> np.ndarray | None:
    """[T] distance from the ball's surface to the nearer hand's collision geometry (MuJoCo)."""
    from skills.kinematics import qpos_trajectory
    from skills.robots.scene import OBJECT_GEOM, build_scene_model

    model = build_scene_model(robot, {"kind": "ball", "radius": radius, "mass": 0.6})
    data = mujoco.MjData(model)
    hand_bodies = {int(model.site_bodyid[model.site(robot.interaction_links[k]).id])
                   for k in ("left_hand", "right_hand") if k in robot.interaction_links}
    geoms = [g for g in range(model.ngeom) if int(model.geom_bodyid[g]) in hand_bodies
             and (model.geom_contype[g] or model.geom_conaffinity[g])]
    if not geoms:
        return None
    ball_geom = model.geom(OBJECT_GEOM).id
    ball_adr = model.jnt_qposadr[model.joint("object_free").id]
    q = qpos_trajectory(robot, motion.root_pos.astype(float), motion.root_quat.astype(float),
                        motion.joint_pos.astype(float))
    gaps = np.zeros(motion.num_frames)
    for t in range(motion.num_frames):
        data.qpos[:q.shape[1]] = q[t]
        data.qpos[ball_adr:ball_adr + 3] = motion.object_pos[t]
        data.qpos[ball_adr + 3:ball_adr + 7] = [1, 0, 0, 0]
        mujoco.mj_kinematics(model, data)
        gaps[t] = min(mujoco.mj_geomDistance(model, data, g, ball_geom, 1.0, None)
                      for g in geoms)
    return gaps


def import_ballplay(path: Path, robot: Robot, fps: float | None) -> ImportResult:
    arr = load_tensor(path)
    rate = float(fps) if fps is not None else DEFAULT_FPS
    track = keypoints_from_clip(arr, rate)
    ball_raw = arr[:, 324:327]
    contact = (arr[:, 336:337] > 0.5).astype(np.float64)
    try:
        solved = solve(track, robot, overrides=hand_overrides(track, ball_raw, contact[:, 0]))
    except KeypointError as exc:
        raise MotionError(f"cannot retarget the clip: {exc}") from exc
    ball = solved.transform(ball_raw)
    ball_quat = Rotation.from_rotvec(-arr[:, 327:330]).as_quat()[:, [3, 0, 1, 2]]
    model = robot_model(robot)
    jq = model.jnt_qposadr[[model.joint(n).id for n in robot.joint_names]]
    q = solved.qpos
    report = dict(solved.report)
    report.update(format="ballplay_pt", ball_radius_m=BALL_RADIUS * solved.scale,
                  contact_frames=int(contact.sum()), ball_max_height_m=float(ball[:, 2].max()))
    motion = motion_from_qpos(
        robot, rate, q[:, :3], q[:, 3:7], q[:, jq], object_pos=ball, object_quat=ball_quat,
        contact=contact,
        meta={"source": Path(path).name, "format": "ballplay_pt", "object": {
            "kind": "ball", "radius": BALL_RADIUS * solved.scale},
            "contact_channels": ["hand_ball"], "scale": solved.scale})
    gap = hand_ball_gap(robot, motion, BALL_RADIUS * solved.scale)
    if gap is not None and contact.any():
        on = gap[contact[:, 0] > 0]
        report.update(hand_ball_gap_contact_mean_m=float(np.mean(np.abs(on))),
                      hand_ball_gap_contact_max_m=float(np.max(np.abs(on))),
                      hand_ball_penetration_max_m=float(max(0.0, -on.min())))
    motion = motion.with_meta(report=report)
    return ImportResult(motion=motion, report=report)
