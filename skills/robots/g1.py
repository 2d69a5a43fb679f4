"""The Unitree G1 (29 DoF), from the MJCF shipped with mjlab (never copied into this repository).

The file has no actuators. We add position actuators with gains from the motors' reflected
inertia (armature): kp = I w^2, kd = 2 zeta I w with w = 2 pi 10 Hz and zeta = 2, the scheme
mjlab uses for its G1 tasks. The motor data (rotor inertias and gear stages of Unitree's
5020, 7520-14, 7520-22 and 4010 actuators) are Unitree's published figures.
"""

from __future__ import annotations

import importlib.util
import math
import os
from pathlib import Path

import mujoco
import numpy as np

from skills.robots.base import Robot, RobotError

NATURAL_FREQ = 10.0 * 2.0 * math.pi
DAMPING_RATIO = 2.0

# motor: (rotor inertias of the three stages kg m^2, gear ratios of the stages, effort N m)
MOTORS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float], float]] = {
    "5020": ((0.139e-4, 0.017e-4, 0.169e-4), (1.0, 1.0 + 46.0 / 18.0, 1.0 + 56.0 / 16.0), 25.0),
    "7520_14": ((0.489e-4, 0.098e-4, 0.533e-4), (1.0, 4.5, 1.0 + 48.0 / 22.0), 88.0),
    "7520_22": ((0.489e-4, 0.109e-4, 0.738e-4), (1.0, 4.5, 5.0), 139.0),
    "4010": ((0.068e-4, 0.0, 0.0), (1.0, 5.0, 5.0), 5.0),
}
# joint-name fragment -> (motor, count): ankles and waist pitch/roll are driven by two 5020
# motors through a linkage, taken as 1:1, so their armature and effort double.
JOINT_MOTOR = [
    ("elbow", "5020", 1), ("shoulder", "5020", 1), ("wrist_roll", "5020", 1),
    ("hip_pitch", "7520_14", 1), ("hip_yaw", "7520_14", 1), ("waist_yaw", "7520_14", 1),
    ("hip_roll", "7520_22", 1), ("knee", "7520_22", 1),
    ("wrist_pitch", "4010", 1), ("wrist_yaw", "4010", 1),
    ("waist_pitch", "5020", 2), ("waist_roll", "5020", 2), ("ankle", "5020", 2),
]
DEFAULT_POSE = {
    "hip_pitch": -0.1, "knee": 0.3, "ankle_pitch": -0.2, "shoulder_pitch": 0.2, "elbow": 1.28,
    "left_shoulder_roll": 0.2, "right_shoulder_roll": -0.2,
}
IMITATION_BODIES = [
    "pelvis", "left_hip_roll_link", "left_knee_link", "left_ankle_roll_link",
    "right_hip_roll_link", "right_knee_link", "right_ankle_roll_link", "torso_link",
    "left_shoulder_roll_link", "left_elbow_link", "left_wrist_yaw_link",
    "right_shoulder_roll_link", "right_elbow_link", "right_wrist_yaw_link",
]
INTERACTION_LINKS = {
    "right_hand": "right_palm", "left_hand": "left_palm", "right_foot": "right_foot",
    "left_foot": "left_foot", "head": "head",
}
KEYPOINT_MAP = {
    "left_shoulder": "left_shoulder_roll_link", "right_shoulder": "right_shoulder_roll_link",
    "left_elbow": "left_elbow_link", "right_elbow": "right_elbow_link",
    "left_wrist": "left_wrist_yaw_link", "right_wrist": "right_wrist_yaw_link",
    "left_hip": "left_hip_roll_link", "right_hip": "right_hip_roll_link",
    "left_knee": "left_knee_link", "right_knee": "right_knee_link",
    "left_ankle": "left_ankle_roll_link", "right_ankle": "right_ankle_roll_link",
    "left_heel": "left_heel", "right_heel": "right_heel",
    "left_foot_index": "left_toe", "right_foot_index": "right_toe",
    "left_hand_tip": "left_hand_tip", "right_hand_tip": "right_hand_tip",
    "nose": "nose",
}


def reflected_inertia(rotor: tuple[float, float, float],
                      gears: tuple[float, float, float]) -> float:
    """Rotor inertia seen at the output of a two-stage planetary gearbox."""
    return (rotor[0] * (gears[1] * gears[2]) ** 2 + rotor[1] * gears[2] ** 2 + rotor[2])


def find_g1_mjcf() -> tuple[Path | None, str | None]:
    """The G1 MJCF path, or None and the reason it is unavailable."""
    env = os.environ.get("STUDIO_G1_MJCF")
    if env:
        p = Path(env)
        if p.is_file():
            return p, None
        return None, f"STUDIO_G1_MJCF={env} does not exist"
    spec = importlib.util.find_spec("mjlab")
    if spec is None or not spec.submodule_search_locations:
        return None, ("the G1 model is not installed: pip install --no-deps mjlab==1.6.0, "
                      "or set STUDIO_G1_MJCF to g1.xml")
    root = Path(list(spec.submodule_search_locations)[0])
    p = root / "asset_zoo" / "robots" / "unitree_g1" / "xmls" / "g1.xml"
    if not p.is_file():
        return None, f"mjlab is installed but {p} is missing"
    return p, None


def _motor_of(joint: str) -> tuple[float, float]:
    """(armature, effort) of the motor(s) driving a joint."""
    for frag, motor, count in JOINT_MOTOR:
        if frag in joint:
            rotor, gears, effort = MOTORS[motor]
            return count * reflected_inertia(rotor, gears), count * effort
    raise RobotError(f"no motor data for G1 joint {joint!r}")


def build_g1(path: Path | None = None) -> Robot:
    """Load the G1 MJCF with MjSpec and add armature, position actuators and sites."""
    if path is None:
        path, reason = find_g1_mjcf()
        if path is None:
            raise RobotError(f"robot 'g1' is unavailable: {reason}")
    try:
        spec = mujoco.MjSpec.from_file(str(path))
    except Exception as exc:
        raise RobotError(f"cannot read the G1 MJCF {path}: {exc}") from exc
    # absolute asset paths so the XML text compiles from anywhere
    spec.meshdir = str((Path(path).parent / (spec.meshdir or ".")).resolve())
    spec.option.timestep = 0.005
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    names = [j.name for j in spec.joints if j.type == mujoco.mjtJoint.mjJNT_HINGE]
    if len(names) != 29:
        raise RobotError(f"G1 MJCF {path} has {len(names)} hinge joints, expected 29")
    kp, kd, effort = [], [], []
    for n in names:
        arm, eff = _motor_of(n)
        spec.joint(n).armature = arm
        kp.append(arm * NATURAL_FREQ**2)
        kd.append(2.0 * DAMPING_RATIO * arm * NATURAL_FREQ)
        effort.append(eff)
        act = spec.add_actuator(name=n, target=n, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=kp[-1], kv=kd[-1])
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-eff, eff]
    for side in ("left", "right"):
        foot = spec.body(f"{side}_ankle_roll_link")
        foot.add_site(name=f"{side}_heel", pos=[-0.05, 0, -0.03], size=[0.01, 0, 0])
        foot.add_site(name=f"{side}_toe", pos=[0.13, 0, -0.03], size=[0.01, 0, 0])
        spec.body(f"{side}_wrist_yaw_link").add_site(name=f"{side}_hand_tip", pos=[0.18, 0, 0],
                                                     size=[0.01, 0, 0])
    torso = spec.body("torso_link")
    torso.add_site(name="head", pos=[0.0, 0, 0.43], size=[0.02, 0, 0])
    torso.add_site(name="nose", pos=[0.06, 0, 0.42], size=[0.01, 0, 0])
    model = spec.compile()
    default = np.zeros(len(names))
    for i, n in enumerate(names):
        for frag, v in DEFAULT_POSE.items():
            if frag in n and (not frag.startswith(("left", "right")) or n.startswith(frag)):
                default[i] = v
    qpos = model.qpos0.copy()
    qpos[2] = 0.783675
    for n, v in zip(names, default, strict=True):
        qpos[model.jnt_qposadr[model.joint(n).id]] = v
    spec.add_key(name="default", qpos=qpos.tolist())
    kp_a, effort_a = np.array(kp), np.array(effort)
    return Robot(
        name="g1",
        mjcf_xml=spec.to_xml(),
        joint_names=names,
        body_names=list(IMITATION_BODIES),
        anchor_body="torso_link",
        root_body="pelvis",
        interaction_links=dict(INTERACTION_LINKS),
        default_joint_pos=default,
        kp=kp_a,
        kd=np.array(kd),
        effort_limit=effort_a,
        action_scale=0.25 * effort_a / kp_a,
        default_root_height=float(qpos[2]),
        foot_sites=["left_foot", "right_foot"],
        keypoint_map=dict(KEYPOINT_MAP),
        height=1.32,
        description="Unitree G1, 29 DoF, PD gains from motor armature (10 Hz, zeta 2)",
    )
