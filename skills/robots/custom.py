"""Custom robots: an MJCF plus a profile (YAML or JSON) naming its parts.

Profile keys: name (required), bodies (imitation bodies, required), interaction_links (link ->
site, required), anchor_body, joints (default: every hinge/slide joint), default_joint_pos
({joint: rad}), effort_limit (number or {joint: N m}), natural_freq_hz, damping_ratio,
foot_sites, keypoint_map ({keypoint: body or site}), height, description. Every named joint,
body and site must exist in the model; the error names the missing part.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import yaml

from skills.robots.base import Robot, RobotError
from skills.robots.humanoid import pd_gains, reflected_inertia


def _read_profile(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text()
    except OSError as exc:
        raise RobotError(f"cannot read robot profile {path}: {exc}") from exc
    try:
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise RobotError(f"robot profile {path} is not valid {path.suffix[1:]}: {exc}") from exc
    if not isinstance(data, dict):
        raise RobotError(f"robot profile {path} must be a mapping")
    return data


def load_custom_robot(mjcf_path: Path, profile_path: Path) -> Robot:
    """Build a Robot from an MJCF and a profile, validated against the compiled model."""
    prof = _read_profile(Path(profile_path))
    for key in ("name", "bodies", "interaction_links"):
        if key not in prof:
            raise RobotError(f"robot profile lacks {key!r}")
    try:
        spec = mujoco.MjSpec.from_file(str(mjcf_path))
        model = spec.compile()
    except Exception as exc:
        raise RobotError(f"cannot load MJCF {mjcf_path}: {exc}") from exc
    spec.meshdir = str((Path(mjcf_path).parent / (spec.meshdir or ".")).resolve())
    spec.texturedir = str((Path(mjcf_path).parent / (spec.texturedir or ".")).resolve())
    if model.njnt == 0 or int(model.jnt_type[0]) != int(mujoco.mjtJoint.mjJNT_FREE):
        raise RobotError("the robot's root body must carry a free joint (first joint)")

    def names_of(obj: mujoco.mjtObj, n: int) -> set[str]:
        return {mujoco.mj_id2name(model, obj, i) for i in range(n)} - {None}

    bodies, sites = names_of(mujoco.mjtObj.mjOBJ_BODY, model.nbody), names_of(
        mujoco.mjtObj.mjOBJ_SITE, model.nsite)
    hinges = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(model.njnt)
              if int(model.jnt_type[j]) in (int(mujoco.mjtJoint.mjJNT_HINGE),
                                            int(mujoco.mjtJoint.mjJNT_SLIDE))]
    joints = list(prof.get("joints") or hinges)
    for j in joints:
        if j not in hinges:
            raise RobotError(f"profile names joint {j!r}, which is not a hinge/slide joint of "
                             "the model")
    for b in prof["bodies"]:
        if b not in bodies:
            raise RobotError(f"profile names body {b!r}, which the model lacks")
    anchor = prof.get("anchor_body", prof["bodies"][0])
    if anchor not in bodies:
        raise RobotError(f"profile names anchor body {anchor!r}, which the model lacks")
    links = dict(prof["interaction_links"])
    for link, site in links.items():
        if site not in sites:
            raise RobotError(f"interaction link {link!r} names site {site!r}, which the model "
                             "lacks")
    foot_sites = list(prof.get("foot_sites", []))
    for s in foot_sites:
        if s not in sites:
            raise RobotError(f"profile names foot site {s!r}, which the model lacks")
    kmap = dict(prof.get("keypoint_map", {}))
    for k, target in kmap.items():
        if target not in bodies and target not in sites:
            raise RobotError(f"keypoint {k!r} maps to {target!r}, neither a body nor a site")
    dpose = dict(prof.get("default_joint_pos", {}))
    for j in dpose:
        if j not in joints:
            raise RobotError(f"default_joint_pos names joint {j!r}, which is not actuated")
    default = np.array([float(dpose.get(j, 0.0)) for j in joints])
    qpos = model.qpos0.copy()
    for j, v in zip(joints, default, strict=True):
        qpos[model.jnt_qposadr[model.joint(j).id]] = v
    freq = float(prof.get("natural_freq_hz", 10.0))
    zeta = float(prof.get("damping_ratio", 1.0))
    if not (math.isfinite(freq) and freq > 0 and math.isfinite(zeta) and zeta > 0):
        raise RobotError("natural_freq_hz and damping_ratio must be positive")
    kp, kd = pd_gains(reflected_inertia(model, qpos, joints, set()), freq, zeta)
    eff = prof.get("effort_limit", 100.0)
    effort = np.array([float(eff.get(j, 100.0)) if isinstance(eff, dict) else float(eff)
                       for j in joints])
    existing = {a.name for a in spec.actuators}
    for i, j in enumerate(joints):
        if j in existing:
            raise RobotError(f"the MJCF already has an actuator named {j!r}; remove its "
                             "actuators, the studio adds position actuators itself")
        act = spec.add_actuator(name=j, target=j, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=float(kp[i]), kv=float(kd[i]))
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-effort[i], effort[i]]
    spec.option.timestep = float(prof.get("timestep", 0.005))
    try:
        spec.compile()
    except Exception as exc:
        raise RobotError(f"robot model does not compile with actuators: {exc}") from exc
    return Robot(
        name=str(prof["name"]), mjcf_xml=spec.to_xml(), joint_names=joints,
        body_names=list(prof["bodies"]), anchor_body=anchor,
        root_body=mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.jnt_bodyid[0]),
        interaction_links=links, default_joint_pos=default, kp=kp, kd=kd, effort_limit=effort,
        action_scale=0.25 * effort / kp, default_root_height=float(prof.get(
            "default_root_height", qpos[2])),
        foot_sites=foot_sites, keypoint_map=kmap, height=float(prof.get("height", 1.0)),
        description=str(prof.get("description", f"custom robot from {Path(mjcf_path).name}")),
    )
