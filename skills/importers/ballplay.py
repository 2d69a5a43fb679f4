"""SkillMimic BallPlay-M clips: a human and a basketball from optical motion capture.

The human's body positions become a keypoint track that is retargeted onto the robot; the
ball track (scaled with the human) and the hand-ball contact flag become the motion's object
and contact channels. The retargeter holds the ball as a geom: hands never enter it, and on
contact frames the touching hands' surfaces are pulled onto its surface. The report gives the
hand-ball gap (signed MuJoCo distance between hand geoms and ball) on contact frames and
``warnings`` for clips whose ball or contact channel carries no information.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from skills.ik_tasks import hand_ball_distance
from skills.importers import MIN_FRAMES, ImportResult
from skills.keypoints import KeypointError, KeypointTrack
from skills.kinematics import motion_from_qpos, robot_model
from skills.motion import MotionError
from skills.retarget import HAND_SIDES, BallContact, hand_geoms, solve
from skills.robots.base import Robot

COLUMNS = 337
NUM_BODIES = 53
BALL_RADIUS = 0.12
DEFAULT_FPS = 60.0
MOTIONLESS_BALL_M = 0.01  # a ball track spanning less than this was not tracked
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


def hand_centres(track: KeypointTrack) -> dict[str, np.ndarray]:
    """[T,3] mocap hand centre per side (wrist and knuckles: the back of the hand)."""
    return {side: sum(track.get(f"{side}_{p}").astype(np.float64)
                      for p in ("wrist", "index", "pinky")) / 3 for side in HAND_SIDES}


def touching_hands(track: KeypointTrack, ball: np.ndarray, contact: np.ndarray,
                   reach: float = 0.12) -> np.ndarray:
    """[T,2] (left, right): which hands touch the ball, only on contact frames.

    The flag says the ball is touched, not by which hand: a hand whose mocap centre is within
    ``reach`` of the ball's surface touches it (both when a ball is carried in two hands), and
    on a contact frame with neither that close, the nearer hand does.
    """
    centres = hand_centres(track)
    dist = np.stack([np.linalg.norm(centres[s] - ball, axis=1) - BALL_RADIUS
                     for s in HAND_SIDES], axis=1)
    on = np.asarray(contact, dtype=float) > 0.5
    touch = (dist < reach) & on[:, None]
    nearest = np.zeros_like(touch)
    nearest[np.arange(len(dist)), np.argmin(dist, axis=1)] = True
    return touch | (nearest & on[:, None] & ~touch.any(axis=1, keepdims=True))


def hand_overrides(track: KeypointTrack, ball: np.ndarray, touching: np.ndarray,
                   palm_offset: float = 0.045) -> dict[str, np.ndarray]:
    """Hand-centre targets beside the ball for the touching hands (``touching_hands``).

    They say where on the ball a hand goes (towards the human hand, at radius + ``palm_offset``
    from the centre); how close it gets is the retargeter's ball contact task's job, which
    puts the hand's surface on the ball's whatever the robot hand's thickness.
    """
    out = {}
    for i, (side, centre) in enumerate(hand_centres(track).items()):
        offset = centre - ball
        dist = np.linalg.norm(offset, axis=1)
        touch = touching[:, i] & (dist > 1e-6)
        target = np.full_like(centre, np.nan)
        target[touch] = ball[touch] + offset[touch] / dist[touch, None] * (BALL_RADIUS
                                                                           + palm_offset)
        out[f"{side}_hand"] = target
    return out


def hand_ball_gaps(robot: Robot, motion, radius: float) -> np.ndarray | None:
    """[T,2] signed distance (m, negative = inside, capped at 1 m) from each hand's collision
    geoms (left, right) to the ball of ``radius`` at the motion's object position, by MuJoCo.

    Measured on the finished motion, not inside the IK, so the report shows what is stored.
    None when the robot has no hand geoms; a hand without geoms reads +inf.
    """
    from skills.kinematics import qpos_trajectory
    from skills.robots.scene import OBJECT_GEOM, build_scene_model

    model = build_scene_model(robot, {"kind": "ball", "radius": radius, "mass": 0.6})
    data = mujoco.MjData(model)
    hands = hand_geoms(model, robot)
    if not any(hands.values()):
        return None
    ball_geom = model.geom(OBJECT_GEOM).id
    ball_adr = model.jnt_qposadr[model.joint("object_free").id]
    q = qpos_trajectory(robot, motion.root_pos.astype(float), motion.root_quat.astype(float),
                        motion.joint_pos.astype(float))
    gaps = np.full((motion.num_frames, 2), np.inf)
    for t in range(motion.num_frames):
        data.qpos[:q.shape[1]] = q[t]
        data.qpos[ball_adr:ball_adr + 3] = motion.object_pos[t]
        data.qpos[ball_adr + 3:ball_adr + 7] = [1, 0, 0, 0]
        mujoco.mj_kinematics(model, data)
        for i, side in enumerate(HAND_SIDES):
            if hands[side]:
                gaps[t, i] = hand_ball_distance(model, data, hands[side], ball_geom)[0]
    return gaps


def hand_ball_gap(robot: Robot, motion, radius: float) -> np.ndarray | None:
    """[T] signed distance from the ball's surface to the nearer hand's collision geoms."""
    gaps = hand_ball_gaps(robot, motion, radius)
    return None if gaps is None else gaps.min(axis=1)


def gap_figures(gaps: np.ndarray, touching: np.ndarray) -> dict[str, float]:
    """Report figures: |gap| of the touching hands on contact frames, worst penetration.

    Every (contact frame, touching hand) is one sample, so a two-handed carry counts both
    hands. Penetration is over all frames and both hands: a hand inside the ball is wrong
    whether or not the clip flags contact.
    """
    out = {"hand_ball_penetration_max_m": float(max(0.0, -float(np.min(gaps))))}
    on = np.abs(gaps[touching & np.isfinite(gaps)])
    if on.size:
        out.update(hand_ball_gap_contact_mean_m=float(on.mean()),
                   hand_ball_gap_contact_max_m=float(on.max()))
    return out


def ball_extent(ball: np.ndarray) -> float:
    """Largest per-axis range of the ball track (m): near 0 for a ball that was not tracked."""
    return float(np.ptp(ball, axis=0).max())


def clip_warnings(ball: np.ndarray, contact: np.ndarray) -> list[str]:
    """What makes a clip's hand-ball figures meaningless, in words for the import report."""
    out = []
    extent = ball_extent(ball)
    if extent < MOTIONLESS_BALL_M:
        out.append(f"the ball never moves (its track spans {extent * 100:.2f} cm, under "
                   f"{MOTIONLESS_BALL_M * 100:.0f} cm): it was probably not tracked, so the "
                   "hands are not pulled onto it (they are still kept out of it)")
    if not (np.asarray(contact) > 0.5).any():
        out.append("the clip has no hand-ball contact frames (column 336 is 0 throughout): "
                   "no hand is put on the ball and there is no contact gap to report")
    return out


# a basketball: 0.6 kg; SkillMimic's ball bounces with restitution about 0.8
BALL_MASS = 0.6
BALL_RESTITUTION = 0.8
# BallPlay-M names a clip after its skill (001_007pickle_pick_000, ..._layup_...): the success
# rule a coach would pick for it (``skills.skill.SUCCESS_RULES``)
_RULE_OF_NAME = (("pick", "pickup"), ("layup", "layup"), ("shot", "layup"),
                 ("dribble", "dribble"), ("drib", "dribble"))


def success_rule(name: str) -> str:
    """The object success rule a clip's name suggests ("none" if it names no known skill)."""
    words = name.lower().replace("-", "_").replace(".", "_").split("_")
    for key, rule in _RULE_OF_NAME:
        if any(w.startswith(key) for w in words):
            return rule
    return "none"


def import_ballplay(path: Path, robot: Robot, fps: float | None) -> ImportResult:
    """Retarget the clip's human onto ``robot`` with its hands on (never in) the ball."""
    arr = load_tensor(path)
    rate = float(fps) if fps is not None else DEFAULT_FPS
    track = keypoints_from_clip(arr, rate)
    ball_raw = arr[:, 324:327]
    contact = (arr[:, 336:337] > 0.5).astype(np.float64)
    warnings = clip_warnings(ball_raw, contact[:, 0])
    touching = touching_hands(track, ball_raw, contact[:, 0])
    # an untracked ball is not where the hands are: avoid it, but do not pull hands onto it
    pull = touching if ball_extent(ball_raw) >= MOTIONLESS_BALL_M else np.zeros_like(touching)
    try:
        solved = solve(track, robot, overrides=hand_overrides(track, ball_raw, pull),
                       ball=BallContact(centre=ball_raw, radius=BALL_RADIUS, touching=pull))
    except KeypointError as exc:
        raise MotionError(f"cannot retarget the clip: {exc}") from exc
    ball = solved.transform(ball_raw)
    ball_quat = Rotation.from_rotvec(-arr[:, 327:330]).as_quat()[:, [3, 0, 1, 2]]
    model = robot_model(robot)
    jq = model.jnt_qposadr[[model.joint(n).id for n in robot.joint_names]]
    q = solved.qpos
    report = dict(solved.report)
    report.update(format="ballplay_pt", ball_radius_m=BALL_RADIUS * solved.scale,
                  contact_frames=int(contact.sum()), ball_max_height_m=float(ball[:, 2].max()),
                  warnings=warnings)
    motion = motion_from_qpos(
        robot, rate, q[:, :3], q[:, 3:7], q[:, jq], object_pos=ball, object_quat=ball_quat,
        contact=contact,
        meta={"source": Path(path).name, "format": "ballplay_pt", "object": {
            "kind": "ball", "radius": BALL_RADIUS * solved.scale, "mass": BALL_MASS,
            "restitution": BALL_RESTITUTION, "success": success_rule(Path(path).name)},
            "contact_channels": ["hand_ball"], "scale": solved.scale})
    gaps = hand_ball_gaps(robot, motion, BALL_RADIUS * solved.scale)
    if gaps is not None:
        report.update(gap_figures(gaps, touching))
    motion = motion.with_meta(report=report)
    return ImportResult(motion=motion, report=report)
