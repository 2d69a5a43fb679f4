"""The studio's own humanoid: an MJCF generated from a body height.

Segment lengths and masses are fractions of body height and mass from Winter's anthropometric
tables (Biomechanics and Motor Control of Human Movement, table 4.1, with de Leva's mass
fractions). Collision geometry is capsules plus box feet, so it simulates fast. The PD gains of
each joint follow from its reflected inertia at the default pose (computed by MuJoCo, see
``pd_gains``) and a chosen natural frequency and damping ratio.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from skills.robots.base import Robot, RobotError

SIDES = ("left", "right")

# (name, axis, (lo, hi) for the left side in radians). Right side mirrors roll/yaw limits.
LEG_JOINTS = [
    ("hip_pitch", (0, 1, 0), (-2.1, 0.5)),
    ("hip_roll", (1, 0, 0), (-0.5, 0.8)),
    ("hip_yaw", (0, 0, 1), (-0.7, 0.7)),
    ("knee", (0, 1, 0), (-0.05, 2.6)),
    ("ankle_pitch", (0, 1, 0), (-0.5, 0.9)),
    ("ankle_roll", (1, 0, 0), (-0.4, 0.4)),
]
WAIST_JOINTS = [
    ("waist_yaw", (0, 0, 1), (-0.8, 0.8)),
    ("waist_roll", (1, 0, 0), (-0.5, 0.5)),
    ("waist_pitch", (0, 1, 0), (-0.5, 1.3)),
]
ARM_JOINTS = [
    ("shoulder_pitch", (0, 1, 0), (-3.1, 1.0)),
    ("shoulder_roll", (1, 0, 0), (-0.3, 3.0)),
    ("shoulder_yaw", (0, 0, 1), (-1.5, 1.5)),
    ("elbow", (0, -1, 0), (0.0, 2.6)),
    ("wrist_pitch", (0, 1, 0), (-1.2, 1.2)),
    ("wrist_roll", (1, 0, 0), (-0.4, 0.6)),
]
# joints whose sign flips on the right side (rotations about x or z mirror through the y=0 plane)
MIRRORED = {"hip_roll", "hip_yaw", "ankle_roll", "shoulder_roll", "shoulder_yaw", "wrist_roll"}

# mass fractions of total body mass (de Leva 1996 / Winter 2009)
MASS_FRACTION = {
    "pelvis": 0.142, "torso": 0.355, "head": 0.081, "upper_arm": 0.028, "forearm": 0.016,
    "hand": 0.006, "thigh": 0.100, "shin": 0.0465, "foot": 0.0145,
}
# effort limits (N m), of the order of human peak joint torques
EFFORT = {
    "hip": 250.0, "knee": 250.0, "ankle": 180.0, "waist": 200.0, "shoulder": 100.0,
    "elbow": 80.0, "wrist": 20.0,
}
# armature (kg m^2) per joint group: stands in for muscle/tendon inertia and keeps stiff PD
# gains numerically stable at dt = 0.005 s on light distal segments.
ARMATURE = {
    "hip": 0.1, "knee": 0.1, "ankle": 0.15, "waist": 0.1, "shoulder": 0.03, "elbow": 0.02,
    "wrist": 0.01,
}
DEFAULT_POSE = {
    "left_shoulder_roll": 0.2, "right_shoulder_roll": -0.2,
    "left_elbow": 0.3, "right_elbow": 0.3,
}
INTERACTION_LINKS = ["right_hand", "left_hand", "right_foot", "left_foot", "head"]
IMITATION_BODIES = [
    "pelvis", "torso", "head",
    "left_thigh", "left_shin", "left_foot", "right_thigh", "right_shin", "right_foot",
    "left_upper_arm", "left_forearm", "left_hand", "right_upper_arm", "right_forearm",
    "right_hand",
]
KEYPOINT_MAP = {
    "left_shoulder": "left_upper_arm", "right_shoulder": "right_upper_arm",
    "left_elbow": "left_forearm", "right_elbow": "right_forearm",
    "left_wrist": "left_wrist", "right_wrist": "right_wrist",
    "left_hip": "left_thigh", "right_hip": "right_thigh",
    "left_knee": "left_shin", "right_knee": "right_shin",
    "left_ankle": "left_ankle", "right_ankle": "right_ankle",
    "left_heel": "left_heel", "right_heel": "right_heel",
    "left_foot_index": "left_toe", "right_foot_index": "right_toe",
    "left_hand_tip": "left_hand_tip", "right_hand_tip": "right_hand_tip",
    "nose": "nose",
}


@dataclass
class HumanoidConfig:
    """Parameters of the generated humanoid."""

    height: float = 1.75  # m
    mass: float = 70.0  # kg
    natural_freq_hz: float = 6.0  # PD natural frequency on the swing (subtree) inertia
    stance_freq_hz: float = 1.5  # natural frequency on the stance inertia of the leg joints
    damping_ratio: float = 1.0
    racket: bool = False  # a tennis racket in the right hand
    timestep: float = 0.005


def _f(*v: float) -> str:
    return " ".join(f"{x:.5g}" for x in v)


def _group(joint: str) -> str:
    for g in EFFORT:
        if g in joint:
            return g
    raise KeyError(joint)


def _joint_xml(side: str, name: str, axis, rng) -> str:
    lo, hi = rng
    base = name
    if side == "right" and base in MIRRORED:
        lo, hi = -hi, -lo
    full = f"{side}_{name}" if side else name
    arm = ARMATURE[_group(full)]
    return (f'<joint name="{full}" axis="{_f(*axis)}" range="{_f(lo, hi)}" '
            f'armature="{arm}" damping="0.5"/>')


def joint_names(racket: bool = False) -> list[str]:
    """Actuated joints in qpos order (the generator's document order)."""
    names = [f"{s}_{j}" for s in SIDES for j, _, _ in LEG_JOINTS]
    names += [j for j, _, _ in WAIST_JOINTS]
    names += [f"{s}_{j}" for s in SIDES for j, _, _ in ARM_JOINTS]
    return names


def _body_xml(cfg: HumanoidConfig, actuators: str = "") -> str:
    H, M = cfg.height, cfg.mass
    m = {k: v * M for k, v in MASS_FRACTION.items()}
    hip_z = 0.530 * H
    root_z = 0.56 * H
    legs = []
    for side in SIDES:
        s = 1 if side == "left" else -1
        j = {n: _joint_xml(side, n, a, r) for n, a, r in LEG_JOINTS}
        legs.append(f"""
      <body name="{side}_thigh" pos="{_f(0, s * 0.05 * H, hip_z - root_z)}">
        {j['hip_pitch']}{j['hip_roll']}{j['hip_yaw']}
        <geom name="{side}_thigh_geom" type="capsule"
              fromto="{_f(0, 0, -0.02 * H, 0, 0, -0.22 * H)}"
              size="{0.034 * H:.5g}" mass="{m['thigh']:.5g}"/>
        <body name="{side}_shin" pos="{_f(0, 0, -0.245 * H)}">
          {j['knee']}
          <geom name="{side}_shin_geom" type="capsule"
                fromto="{_f(0, 0, -0.02 * H, 0, 0, -0.215 * H)}"
                size="{0.025 * H:.5g}" mass="{m['shin']:.5g}"/>
          <body name="{side}_foot" pos="{_f(0, 0, -0.246 * H)}">
            {j['ankle_pitch']}{j['ankle_roll']}
            <geom name="{side}_foot_geom" type="box" class="foot"
                  pos="{_f(0.035 * H, 0, -0.0195 * H)}" size="{_f(0.076 * H, 0.03 * H, 0.0195 * H)}"
                  mass="{m['foot']:.5g}"/>
            <site name="{side}_foot" pos="{_f(0.035 * H, 0, -0.039 * H)}" size="0.02"/>
            <site name="{side}_ankle" pos="0 0 0" size="0.01"/>
            <site name="{side}_heel" pos="{_f(-0.035 * H, 0, -0.03 * H)}" size="0.01"/>
            <site name="{side}_toe" pos="{_f(0.105 * H, 0, -0.03 * H)}" size="0.01"/>
          </body>
        </body>
      </body>""")
    arms = []
    for side in SIDES:
        s = 1 if side == "left" else -1
        j = {n: _joint_xml(side, n, a, r) for n, a, r in ARM_JOINTS}
        racket = ""
        if cfg.racket and side == "right":
            racket = f"""
              <body name="racket" pos="{_f(0, 0, -0.05 * H)}">
                <geom name="racket_handle" type="capsule" fromto="0 0 0.04 0 0 -0.33" size="0.016"
                      mass="0.12" rgba="0.15 0.15 0.15 1"/>
                <geom name="racket_head" type="ellipsoid" pos="0 0 -0.5" size="0.13 0.012 0.16"
                      mass="0.18" rgba="0.9 0.85 0.2 1"/>
                <site name="racket_sweet_spot" pos="0 0 -0.48" size="0.02"/>
              </body>"""
        arms.append(f"""
        <body name="{side}_upper_arm" pos="{_f(0, s * 0.1 * H, 0.218 * H)}">
          {j['shoulder_pitch']}{j['shoulder_roll']}{j['shoulder_yaw']}
          <geom name="{side}_upper_arm_geom" type="capsule"
                fromto="{_f(0, 0, -0.02 * H, 0, 0, -0.168 * H)}" size="{0.022 * H:.5g}"
                mass="{m['upper_arm']:.5g}"/>
          <body name="{side}_forearm" pos="{_f(0, 0, -0.188 * H)}">
            {j['elbow']}
            <geom name="{side}_forearm_geom" type="capsule"
                  fromto="{_f(0, 0, -0.015 * H, 0, 0, -0.13 * H)}" size="{0.018 * H:.5g}"
                  mass="{m['forearm']:.5g}"/>
            <body name="{side}_hand" pos="{_f(0, 0, -0.145 * H)}">
              {j['wrist_pitch']}{j['wrist_roll']}
              <geom name="{side}_hand_geom" type="box" pos="{_f(0, 0, -0.05 * H)}"
                    size="{_f(0.025 * H, 0.012 * H, 0.045 * H)}" mass="{m['hand']:.5g}"/>
              <site name="{side}_hand" pos="{_f(0, 0, -0.05 * H)}" size="0.02"/>
              <site name="{side}_wrist" pos="0 0 0" size="0.01"/>
              <site name="{side}_hand_tip" pos="{_f(0, 0, -0.095 * H)}" size="0.01"/>{racket}
            </body>
          </body>
        </body>""")
    w = {n: _joint_xml("", n, a, r) for n, a, r in WAIST_JOINTS}
    return f"""<mujoco model="humanoid{'_racket' if cfg.racket else ''}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{cfg.timestep}" integrator="implicitfast"/>
  <default>
    <geom contype="1" conaffinity="1" condim="3" friction="0.9 0.02 0.01"
          rgba="0.55 0.62 0.75 1"/>
    <site group="4" rgba="1 0.2 0.2 1"/>
    <default class="foot"><geom rgba="0.25 0.25 0.3 1" friction="1.0 0.02 0.01"/></default>
  </default>
  <worldbody>
    <body name="pelvis" pos="{_f(0, 0, root_z + 0.001)}">
      <freejoint name="root"/>
      <geom name="pelvis_geom" type="capsule" fromto="{_f(0, -0.045 * H, 0, 0, 0.045 * H, 0)}"
            size="{0.05 * H:.5g}" mass="{m['pelvis']:.5g}"/>
      {''.join(legs)}
      <body name="torso" pos="{_f(0, 0, 0.04 * H)}">
        {w['waist_yaw']}{w['waist_roll']}{w['waist_pitch']}
        <geom name="abdomen_geom" type="capsule"
              fromto="{_f(0, -0.05 * H, 0.05 * H, 0, 0.05 * H, 0.05 * H)}"
              size="{0.055 * H:.5g}" mass="{0.4 * m['torso']:.5g}"/>
        <geom name="chest_geom" type="capsule"
              fromto="{_f(0, -0.06 * H, 0.17 * H, 0, 0.06 * H, 0.17 * H)}"
              size="{0.06 * H:.5g}" mass="{0.6 * m['torso']:.5g}"/>
        <body name="head" pos="{_f(0, 0, 0.25 * H)}">
          <geom name="head_geom" type="sphere" pos="{_f(0, 0, 0.085 * H)}" size="{0.065 * H:.5g}"
                mass="{m['head']:.5g}"/>
          <site name="head" pos="{_f(0, 0, 0.085 * H)}" size="0.02"/>
          <site name="nose" pos="{_f(0.06 * H, 0, 0.075 * H)}" size="0.01"/>
        </body>
        {''.join(arms)}
      </body>
    </body>
  </worldbody>
  <contact>
    <exclude body1="pelvis" body2="torso"/>
    <exclude body1="left_thigh" body2="right_thigh"/>
  </contact>
  {actuators}
</mujoco>
"""


def reflected_inertia(model: mujoco.MjModel, qpos: np.ndarray, names: list[str],
                      stance: set[str]) -> np.ndarray:
    """Inertia each joint moves at ``qpos``, from MuJoCo's joint-space inertia matrix.

    Swing joints move their subtree: diag(M) (armature included by MuJoCo). Stance joints (legs)
    with the foot planted move the rest of the body instead: the kinetic energy of the motion in
    which the whole model turns about the joint axis while the joint turns back, so the distal
    part stays still. The larger of the two is used for the stance joints.
    """
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_forward(model, data)
    M = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, M)
    out = np.zeros(len(names))
    root_pos = data.qpos[:3].copy()
    root_rot = data.xmat[model.jnt_bodyid[0]].reshape(3, 3)
    for i, name in enumerate(names):
        jid = model.joint(name).id
        dof = model.jnt_dofadr[jid]
        out[i] = M[dof, dof]
        if name in stance:
            axis = data.xaxis[jid]
            anchor = data.xanchor[jid]
            v = np.zeros(model.nv)
            v[:3] = np.cross(axis, root_pos - anchor)
            v[3:6] = root_rot.T @ axis
            v[dof] = -1.0
            out[i] = max(out[i], float(v @ M @ v))
    return out


def pd_gains(inertia: np.ndarray, natural_freq_hz: float,
             damping_ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """kp = I w^2, kd = 2 zeta I w: a critically damped second-order joint response."""
    w = 2.0 * np.pi * natural_freq_hz
    return inertia * w**2, 2.0 * damping_ratio * inertia * w


def build_humanoid(cfg: HumanoidConfig | None = None, name: str | None = None) -> Robot:
    """Generate the humanoid (optionally with a racket) and derive its PD gains with MuJoCo."""
    cfg = cfg or HumanoidConfig()
    if not (1.0 <= cfg.height <= 2.5) or not (20.0 <= cfg.mass <= 200.0):
        raise RobotError(f"humanoid height {cfg.height} m / mass {cfg.mass} kg out of range")
    names = joint_names(cfg.racket)
    bare = mujoco.MjModel.from_xml_string(_body_xml(cfg))
    default = np.array([DEFAULT_POSE.get(n, 0.0) for n in names])
    qpos = bare.qpos0.copy()
    for n, v in zip(names, default, strict=True):
        qpos[bare.jnt_qposadr[bare.joint(n).id]] = v
    stance = {n for n in names if any(k in n for k in ("hip", "knee", "ankle"))}
    swing_i = reflected_inertia(bare, qpos, names, set())
    stance_i = reflected_inertia(bare, qpos, names, stance)
    # a leg joint must hold the body when its foot is planted (stance inertia, ~100x the swing
    # inertia, at a lower frequency) and stay stable when it swings: take the stiffer of the two
    kp_sw, kd_sw = pd_gains(swing_i, cfg.natural_freq_hz, cfg.damping_ratio)
    kp_st, kd_st = pd_gains(stance_i, cfg.stance_freq_hz, cfg.damping_ratio)
    use_stance = kp_st > kp_sw
    kp = np.where(use_stance, kp_st, kp_sw)
    kd = np.where(use_stance, kd_st, kd_sw)
    effort = np.array([EFFORT[_group(n)] for n in names])
    acts = "\n".join(
        f'    <position name="{n}" joint="{n}" kp="{kp[i]:.6g}" kv="{kd[i]:.6g}" '
        f'forcerange="{_f(-effort[i], effort[i])}"/>' for i, n in enumerate(names))
    xml = _body_xml(cfg, f"<actuator>\n{acts}\n  </actuator>")
    key = " ".join(f"{x:.6g}" for x in qpos)
    xml = xml.replace("</mujoco>", f'  <keyframe><key name="default" qpos="{key}"/></keyframe>\n'
                      "</mujoco>")
    links = {n: n for n in INTERACTION_LINKS}
    if cfg.racket:
        links["racket_sweet_spot"] = "racket_sweet_spot"
    robot_name = name or ("humanoid_racket" if cfg.racket else "humanoid")
    return Robot(
        name=robot_name,
        mjcf_xml=xml,
        joint_names=names,
        body_names=list(IMITATION_BODIES),
        anchor_body="torso",
        root_body="pelvis",
        interaction_links=links,
        default_joint_pos=default,
        kp=kp,
        kd=kd,
        effort_limit=effort,
        action_scale=0.25 * effort / kp,
        default_root_height=float(qpos[2]),
        foot_sites=["left_foot", "right_foot"],
        keypoint_map=dict(KEYPOINT_MAP),
        height=cfg.height,
        description=(f"Studio humanoid, {cfg.height:.2f} m, {cfg.mass:.0f} kg, {len(names)} hinge "
                     "joints, capsule/box geometry"
                     + (", tennis racket in the right hand" if cfg.racket else "")),
    )
