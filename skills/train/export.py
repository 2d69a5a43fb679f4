"""ONNX export of a checkpoint's policy, with what a robot needs to run it in ``metadata_props``.

The graph is rsl-rl-lib's deterministic actor with its empirical normaliser inside (input
``obs`` [batch, D] raw observations, output ``actions`` [batch, J]). A deployment also needs
how those map to the robot: joint order, default pose, PD gains, action scale and mode, the
observation layout, the control rate and how the skill/goal inputs are encoded. They are
attached as string key/value pairs, named as mjlab's exporter names them (``joint_names``,
``joint_stiffness``, ``joint_damping``, ``default_joint_pos``, ``action_scale``,
``observation_names``; lists as comma-separated values) plus the studio's own keys. Numbers
are written with 9 significant digits, so float32 values read back exactly.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from skills.train.checkpoint import actor_model, load_checkpoint

FORMAT = "tasknpoint-onnx/1"
ACTION_CLIP = 100.0  # TaskEnv clips actions to +-this before scaling them
# what each goal/skill observation term holds (skills/env/observations.py)
GOAL_TERMS = {
    "skill_onehot": "one-hot of the skill, in the order of skill_ids",
    "target_pos_anchor": "target position less the anchor body's, in the anchor frame (m)",
    "target_dir_anchor": "unit velocity direction at contact, in the anchor frame",
    "target_axis_anchor": "the link's orientation axis at contact, in the anchor frame",
    "target_offset": "target less the skill's nominal contact point, motion coordinates (m)",
    "time_to_contact": "seconds to the skill's contact time (clipped)",
    "in_window": "1 inside the skill's interaction window, else 0",
}
NOTE_OLD = ("this checkpoint predates stored deployment data: joint names, default pose, PD "
            "gains and action scale were read from the robot profile {robot!r} at export time")


def deployment_data(robot: Any, env_cfg: Any, action_scale: Any,
                    lead: Any = None) -> dict[str, Any]:
    """What a checkpoint stores at save time for export: the robot profile as trained (a
    later change to the profile must not change an exported policy's metadata), and with
    ``target_feedforward`` the target lead's lattice a deployment adds to the targets
    (``lead``: (offsets [skills, G, G, G, joints], low corners [skills, 3], steps [skills,
    3]), ``skills.env.target_lead``)."""
    led = bool(env_cfg.action_mode == "residual"
               and getattr(env_cfg, "target_feedforward", False) and lead is not None)
    extra = {"target_lead_offsets": np.asarray(lead[0], np.float64).round(7).tolist(),
             "target_lead_lo": np.asarray(lead[1], np.float64).tolist(),
             "target_lead_step": np.asarray(lead[2], np.float64).tolist(),
             "target_feedforward_ramp_s": float(env_cfg.target_feedforward_ramp_s),
             "target_feedforward_drift": bool(env_cfg.target_feedforward_drift),
             } if led else {}
    return {
        "joint_names": list(robot.joint_names),
        "default_joint_pos": [float(x) for x in np.asarray(robot.default_joint_pos)],
        "kp": [float(x) for x in np.asarray(robot.kp)],
        "kd": [float(x) for x in np.asarray(robot.kd)],
        "action_scale": [float(x) for x in np.asarray(action_scale, dtype=np.float64)],
        "action_mode": env_cfg.action_mode,
        "velocity_feedforward": bool(env_cfg.action_mode == "residual"
                                     and env_cfg.velocity_feedforward),
        "torque_feedforward": bool(env_cfg.action_mode == "residual"
                                   and getattr(env_cfg, "torque_feedforward", False)),
        "target_feedforward": led,
        "action_clip": ACTION_CLIP,
        **extra,
    }


def _fallback_deployment(ckpt: dict, env_cfg: Any) -> dict[str, Any]:
    """Old checkpoints: the robot profile now, the action scale computed as TaskEnv does."""
    from skills.robots import get_robot

    robot = get_robot(ckpt["robot"])
    scale = env_cfg.action_scale * np.asarray(robot.action_scale, dtype=np.float32)
    if env_cfg.action_mode == "residual":
        scale = np.full_like(scale, env_cfg.action_scale * env_cfg.residual_action_scale)
    out = deployment_data(robot, env_cfg, scale)
    out["note"] = NOTE_OLD.format(robot=ckpt["robot"])
    return out


def _csv(values: Any) -> str:
    return ",".join(v if isinstance(v, str) else format(float(v), ".9g") for v in values)


def _normaliser(actor: torch.nn.Module) -> tuple[list[float], list[float], float] | None:
    norm = getattr(actor, "obs_normalizer", None)
    if norm is None or not hasattr(norm, "_mean"):
        return None
    return norm.mean.tolist(), norm.std.tolist(), float(norm.eps)


def policy_metadata(ckpt: dict, actor: torch.nn.Module | None = None) -> dict[str, str]:
    """The ``metadata_props`` of a checkpoint's exported policy (all values strings)."""
    from skills.env.config import EnvConfig

    env_cfg = EnvConfig.from_dict(ckpt["env_config"])
    dep = ckpt.get("deployment") or _fallback_deployment(ckpt, env_cfg)
    layout = [(str(n), int(s)) for n, s in ckpt["obs_layout"]["actor"]]
    skills = ckpt.get("skills") or []
    offset, blocks = 0, {}
    for name, size in layout:
        blocks[name] = (offset, size)
        offset += size
    goal: dict[str, Any] = {}
    for name, meaning in GOAL_TERMS.items():
        if name in blocks:
            goal[name] = {"offset": blocks[name][0], "size": blocks[name][1], "meaning": meaning}
    if "skill_onehot" in goal:
        goal["skill_onehot"]["order"] = [s.get("id") for s in skills]
    base = "default_joint_pos" if dep["action_mode"] == "default" else \
        "the reference motion's joint pose at this step"
    if dep.get("velocity_feedforward"):
        base += " + (kd / kp) * the reference's joint velocity at this step"
    if dep.get("torque_feedforward"):
        base += (" + the torque the reference needs at this step (MuJoCo's mj_inverse of the "
                 "robot model, contacts off, capped at the effort limit) / kp"
                 + ("" if env_cfg.root == "fixed" else ", zero on the joints between the "
                    "root and a foot"))
    if dep.get("target_feedforward"):
        base += (" + w(t) * L[skill](x), L the trilinear interpolation of "
                 "target_lead_offsets[skill] (a G x G x G lattice of joint offsets at target "
                 "offsets target_lead_lo[skill] + target_lead_step[skill] * (i, j, k), clamped "
                 "to the lattice) at x = target - nominal contact"
                 + (" - the root's drift from the reference (both in the motion's coordinates)"
                    if dep.get("target_feedforward_drift") else "")
                 + ", w rising over a raised cosine from 0 at target_feedforward_ramp_s before "
                 "the target time to 1 at it, 1 until the window closes, falling to 0 over the "
                 "same time after it")
    meta: dict[str, Any] = {
        "format": FORMAT,
        "robot": ckpt["robot"],
        "iteration": int(ckpt["iteration"]),
        "joint_names": dep["joint_names"],
        "default_joint_pos": dep["default_joint_pos"],
        "joint_stiffness": dep["kp"],
        "joint_damping": dep["kd"],
        "action_scale": dep["action_scale"],
        "action_mode": dep["action_mode"],
        "action_clip": dep.get("action_clip", ACTION_CLIP),
        "velocity_feedforward": str(bool(dep.get("velocity_feedforward", False))).lower(),
        "torque_feedforward": str(bool(dep.get("torque_feedforward", False))).lower(),
        "target_feedforward": str(bool(dep.get("target_feedforward", False))).lower(),
        "action_formula": f"pd_target = {base} + action_scale * clip(actions, -action_clip, "
                          "action_clip); torque = kp * (pd_target - q) - kd * qdot",
        "observation_names": [n for n, _ in layout],
        "observation_sizes": [s for _, s in layout],
        "observation_dim": offset,
        "control_rate_hz": 1.0 / env_cfg.step_dt,
        "step_dt": env_cfg.step_dt,
        "sim_dt": env_cfg.sim_dt,
        "decimation": env_cfg.decimation,
        "root": env_cfg.root,
        "skill_ids": [s.get("id") if s.get("id") is not None else "" for s in skills],
        "skill_names": [str(s.get("name", "")) for s in skills],
        "goal_encoding": json.dumps(goal, sort_keys=True),
    }
    norm = _normaliser(actor if actor is not None else actor_model(ckpt))
    if norm is None:
        meta["obs_normalization"] = "none"
    else:
        mean, std, eps = norm
        meta["obs_normalization"] = ("empirical, inside the graph: feed raw observations; "
                                     "normalised = (obs - obs_mean) / (obs_std + obs_eps)")
        meta.update(obs_mean=mean, obs_std=std, obs_eps=eps)
    if dep.get("target_feedforward"):
        for key in ("target_lead_offsets", "target_lead_lo", "target_lead_step"):
            meta[key] = json.dumps(dep[key])
        meta["target_feedforward_ramp_s"] = dep["target_feedforward_ramp_s"]
    if dep.get("note"):
        meta["metadata_note"] = dep["note"]
    return {k: _csv(v) if isinstance(v, list) else str(v) for k, v in meta.items()}


def export_onnx(checkpoint: str | Path, out_path: str | Path) -> Path:
    """Export the deterministic actor (normaliser included) to ONNX with ``policy_metadata``."""
    import onnx

    ckpt = load_checkpoint(checkpoint)
    actor = actor_model(ckpt)
    module = actor.as_onnx()  # rsl-rl-lib 5.5.2 dropped its verbose flag
    module.eval()
    out_path = Path(out_path)
    torch.onnx.export(module, module.get_dummy_inputs(), str(out_path), export_params=True,
                      opset_version=18, input_names=["obs"], output_names=["actions"],
                      dynamic_axes={"obs": {0: "batch"}, "actions": {0: "batch"}},
                      dynamo=False)
    model = onnx.load(str(out_path))
    for key, value in policy_metadata(ckpt, actor).items():
        model.metadata_props.add(key=key, value=value)
    onnx.save(model, str(out_path))
    return out_path


def read_metadata(path: str | Path) -> dict[str, str]:
    """The ``metadata_props`` of an ONNX file as a dict."""
    import onnx

    model = onnx.load(str(path), load_external_data=False)
    return {p.key: p.value for p in model.metadata_props}
