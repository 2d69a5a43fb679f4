"""Evaluation of a goal-conditioned policy on a skill library, and single rollouts for replay.

For each skill, targets are drawn from its goal region (SR) and from the region twice as wide
(GSR, the generalised success rate of the paper); one episode is run per target in the real
environment (``skills.env.task.TaskEnv``) with the explicit-goal interface, starting a little
before the interaction window. A target counts as hit when the interaction link came within
``tolerance_m`` of it inside the window and the robot did not fall. Reported per skill and
overall: SR, GSR, target position error at contact (mean, p90), fall rate, imitation error
(mean body position error against the reference), and every target's outcome. The distance
at the demonstrated contact time (``contact_error_m``; overall ``contact_error_mean_m`` and
``contact_sr``, the share within ``tolerance_m`` there without a fall) measures every window
the same way, where the window's closest approach depends on its width.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from skills.goals import GoalTargets
from skills.motion import Motion
from skills.skill import Skill, SkillObject

Policy = Callable[[Any], torch.Tensor]


@dataclass
class EvalConfig:
    """What an evaluation runs."""

    episodes: int = 32  # targets per skill and region
    tolerance_m: float = 0.1
    widen: float = 2.0  # GSR: the goal region this many times as wide
    lead_s: float = 1.0  # episodes start this long before the window (or at frame 0)
    num_envs: int = 32
    seed: int = 0
    randomize: bool = False  # keep the training randomisation (pushes etc.) during evaluation


def actor_obs(obs: Any) -> Any:
    """The actor group of an observation TensorDict (policies take the actor tensor)."""
    try:
        return obs["actor"]
    except (KeyError, TypeError, IndexError):
        return obs


def policy_env(checkpoint_path: str | Path, motion_of: Callable[[int], Motion], num_envs: int,
               randomize: bool = False, seed: int = 0, nthread: int = 0,
               object_change: tuple[str, float] | None = None,
               scene_object: dict[str, Any] | None = None, link_contacts: bool = False,
               backend: str = "mujoco", warp_device: str = "cpu",
               ) -> tuple[Any, Policy, list[Skill]]:
    """The trained policy, its skills and an environment built exactly as in training.

    The skill order (and so the skill-id observation) is the checkpoint's; ``motion_of`` gives
    the Motion of a motion id. Randomisation is switched off unless ``randomize``.
    ``object_change`` (property, factor) scales the skills' object (``scaled_object``).
    ``scene_object`` puts a free object in the scene of a library without one and
    ``link_contacts`` senses the skill links against it (``EnvConfig``): the throws of
    ``skills.throws``, which run eager (a short batch does not repay a compile).
    ``backend`` is the physics the episodes run on, whatever the checkpoint trained on: the
    model is the same, so a policy trained on MuJoCo Warp (a GPU) evaluates and replays on C
    MuJoCo (any machine), and the other way round.
    """
    from skills.env.task import TaskEnv
    from skills.robots import get_robot
    from skills.train.checkpoint import load_policy

    policy, env_cfg = load_policy(checkpoint_path)
    meta = getattr(policy, "meta", {})
    skills = [Skill.from_dict(d) for d in meta.get("skills", [])]
    if not skills:
        raise ValueError("the checkpoint lists no skills")
    if object_change is not None:
        skills = [replace(s, object=scaled_object(s.object, *object_change))
                  if s.object.kind != "none" else s for s in skills]
    motions = []
    for sk in skills:
        if sk.motion_id is None:
            raise ValueError(f"skill {sk.name!r} of the checkpoint has no motion id")
        motions.append(motion_of(sk.motion_id))
    env_cfg.num_envs = int(num_envs)
    env_cfg.seed = int(seed)
    env_cfg.nthread = int(nthread)
    env_cfg.backend, env_cfg.warp_device = backend, warp_device  # type: ignore[assignment]
    if scene_object is not None or link_contacts:
        env_cfg.scene_object, env_cfg.link_contacts = scene_object, link_contacts
        env_cfg.compile = False
    if not randomize:
        env_cfg.randomization.disable()
    env = TaskEnv(get_robot(meta.get("robot") or skills[0].robot), skills, motions, env_cfg)
    return env, policy, skills


def _start_step(env: Any, k: int, lead_s: float) -> int:
    lo = float(env.win_lo0[k])
    return max(0, int(math.floor((lo - lead_s) / env.step_dt)))


def run_targets(env: Any, policy: Policy, k: int, targets: GoalTargets, lead_s: float,
                cancelled: Callable[[], bool] | None = None,
                record: bool = False,
                on_step: Callable[[Any, torch.Tensor], None] | None = None
                ) -> list[dict[str, Any]]:
    """One episode per target of skill index ``k``; returns each episode's outcome.

    With ``record`` the first env's frames (root pose, joints, link) are kept for replay.
    ``on_step(env, done)`` sees the env after every step (``done``: the batch's episodes that
    had ended before it), for measures of the whole episode.
    """
    n_envs = env.num_envs
    out: list[dict[str, Any]] = []
    start = _start_step(env, k, lead_s)
    length = int(env.ref.length[k])
    max_steps = length - start + 5
    for lo in range(0, len(targets), n_envs):
        hi = min(len(targets), lo + n_envs)
        m = hi - lo
        ids = torch.arange(m, device=env.device)
        env.set_goals(ids, k, torch.as_tensor(targets.position[lo:hi]),
                      torch.as_tensor(targets.direction[lo:hi]),
                      time_offset=torch.as_tensor(targets.time_offset[lo:hi]),
                      target_axis=torch.as_tensor(targets.axis[lo:hi]), start_step=start)
        # envs beyond this batch run too (the env is vectorised) but are not recorded
        env.pop_completed()
        obs = env._observations()
        env.obs = obs
        done = torch.zeros(m, dtype=torch.bool)
        result: dict[str, torch.Tensor] = {}
        imit_sum = torch.zeros(m)
        imit_n = torch.zeros(m)
        frames: list[dict[str, Any]] = []
        for _ in range(max_steps):
            if cancelled is not None and cancelled():
                raise InterruptedError("cancelled")
            with torch.inference_mode():
                actions = policy(actor_obs(obs))
            obs, _, _, _ = env.step(actions)
            rel = getattr(env, "rel_ref_pos", None)
            if rel is not None:
                err = torch.linalg.norm(env.body_pos[:m] - rel[:m], dim=-1).mean(-1).cpu()
                imit_sum += torch.where(done, 0.0, err)
                imit_n += (~done).float()
            if record:
                frames.append(_frame(env))
            if on_step is not None:
                on_step(env, done)
            comp = env.pop_completed()
            if comp is not None:
                for j in range(len(comp["env"])):
                    e = int(comp["env"][j])
                    if e < m and not done[e]:
                        done[e] = True
                        result[e] = {key: comp[key][j] for key in comp}
            if bool(done.all()):
                break
        for e in range(m):
            r = result.get(e)
            if r is None:  # did not finish within the motion (should not happen): a miss
                out.append({"target": targets.position[lo + e].tolist(), "error_m": None,
                            "min_dist_m": None, "success": False, "fallen": False,
                            "finished": False})
                continue
            err = float(r["target_error"])
            out.append({**_object_outcome(env.skills[k], r),
                "target": targets.position[lo + e].tolist(),
                "direction": targets.direction[lo + e].tolist(),
                "time_offset_s": float(targets.time_offset[lo + e]),
                "error_m": err if math.isfinite(err) else None,
                "min_dist_m": float(r["min_dist"]) if math.isfinite(float(r["min_dist"]))
                else None,
                "contact_error_m": _contact_error(r),
                "fallen": bool(r["fallen"]),
                "imitation_error_m": float(imit_sum[e] / max(1.0, float(imit_n[e]))),
                "finished": True,
            })
            if record and e == 0:
                out[-1]["frames"] = frames
    return out


def _contact_error(r: dict[str, torch.Tensor]) -> float | None:
    """The link-target distance at the demonstrated (jittered) contact time, whatever the
    window: the measure that compares windows of different widths (None if the motion ended
    before it, or the env records no such outcome)."""
    v = r.get("dist_at_contact_time")
    if v is None:
        return None
    x = float(v)
    return x if math.isfinite(x) else None


def _object_outcome(skill: Skill, r: dict[str, torch.Tensor]) -> dict[str, Any]:
    """An object skill's outcome: its success rule's value (a bool, or the dribble's share of
    valid frames), the object's final error and highest point."""
    if skill.object.kind == "none" or "object_error" not in r:
        return {}
    out: dict[str, Any] = {"object_error_m": float(r["object_error"]),
                           "object_max_height_m": float(r["object_max_height"])}
    rule = skill.object.success
    if rule != "none":
        v = r[rule]
        out["rule_success"] = bool(v) if v.dtype == torch.bool else float(v)
    return out


def _frame(env: Any) -> dict[str, Any]:
    """The first env's state for replay: root pose, joint angles, link position."""
    b = env.backend
    root_pos, root_quat = b.root_pose() if hasattr(b, "root_pose") else (None, None)
    link_pos, _, _ = env.link_state()
    frame = {"joint_pos": env.joint_pos[0].tolist(), "link_pos": link_pos[0].tolist(),
             "t": float(env.step_idx[0]) * env.step_dt}
    if root_pos is not None:
        frame["root_pos"] = np.asarray(root_pos[0]).tolist()
        frame["root_quat"] = np.asarray(root_quat[0]).tolist()
    else:
        root = env.robot.root_body
        i = env.bodies.index(root) if root in env.bodies else 0
        frame["root_pos"] = env.body_pos[0, i].tolist()
        frame["root_quat"] = env.body_quat[0, i].tolist()
    if getattr(env, "object", None) is not None:
        frame["object_pos"] = env.object_pos[0, 0].tolist()
        frame["object_quat"] = env.object_quat[0, 0].tolist()
    return frame


def _summary(outcomes: list[dict[str, Any]], tol: float) -> dict[str, Any]:
    hits = [o.get("min_dist_m") is not None and o["min_dist_m"] < tol and not o["fallen"]
            for o in outcomes]
    for o, h in zip(outcomes, hits, strict=True):
        o["success"] = bool(h)
    errs = np.array([o["error_m"] for o in outcomes if o.get("error_m") is not None])
    contact = np.array([o["contact_error_m"] for o in outcomes
                        if o.get("contact_error_m") is not None])
    contact_hits = [o.get("contact_error_m") is not None and o["contact_error_m"] < tol
                    and not o["fallen"] for o in outcomes]
    imit = np.array([o["imitation_error_m"] for o in outcomes if "imitation_error_m" in o])
    n = max(1, len(outcomes))
    rules = [float(o["rule_success"]) for o in outcomes if "rule_success" in o]
    obj = {"object_success_rate": float(np.mean(rules))} if rules else {}
    return {**obj,
        "episodes": len(outcomes),
        "success_rate": float(np.sum(hits)) / n,
        "target_error_mean_m": float(errs.mean()) if errs.size else None,
        "target_error_p90_m": float(np.percentile(errs, 90)) if errs.size else None,
        "fall_rate": float(np.mean([o["fallen"] for o in outcomes])) if outcomes else 0.0,
        "imitation_error_m": float(imit.mean()) if imit.size else None,
        "contact_error_mean_m": float(contact.mean()) if contact.size else None,
        "contact_sr": float(np.sum(contact_hits)) / n,
    }


def evaluate(env: Any, policy: Policy, skills: list[Skill], cfg: EvalConfig,
             progress: Callable[[float, str], None] | None = None,
             cancelled: Callable[[], bool] | None = None,
             indices: list[int] | None = None, wide: bool = True) -> dict[str, Any]:
    """SR/GSR, errors and per-target outcomes for the skills of ``env`` (``skills`` in the env's
    order; ``indices`` picks some of them, default all; ``wide`` False skips the GSR region,
    whose figures are then None)."""
    rng = np.random.default_rng(cfg.seed)
    per_skill = []
    all_goal: list[dict[str, Any]] = []
    all_wide: list[dict[str, Any]] = []
    chosen = list(range(len(skills))) if indices is None else list(indices)
    regions = (("goal", 1.0), ("wide", cfg.widen)) if wide else (("goal", 1.0),)
    total = len(regions) * len(chosen)
    for n_done, k in enumerate(chosen):
        skill = skills[k]
        res: dict[str, Any] = {"skill_id": skill.id, "name": skill.name,
                               "link": skill.interaction.link}
        if skill.object.success != "none":
            res["object_rule"] = skill.object.success
        for r, (label, widen) in enumerate(regions):
            targets = skill.sample_goals(cfg.episodes, rng, widen=widen)
            outcomes = run_targets(env, policy, k, targets, cfg.lead_s, cancelled)
            summary = _summary(outcomes, cfg.tolerance_m)
            if label == "goal":
                res.update(summary)
                res["sr"] = summary["success_rate"]
                res["outcomes"] = outcomes
                all_goal += outcomes
            else:
                res["gsr"] = summary["success_rate"]
                res["wide"] = {**summary, "outcomes": outcomes}
                all_wide += outcomes
            if progress is not None:
                progress((len(regions) * n_done + r + 1) / total,
                         f"{skill.name}: {label} targets done")
        per_skill.append(res)
    overall = _summary(all_goal, cfg.tolerance_m)
    gsr = _summary(all_wide, cfg.tolerance_m)["success_rate"] if wide else None
    return {
        "tolerance_m": cfg.tolerance_m, "episodes_per_skill": cfg.episodes, "widen": cfg.widen,
        "sr": overall["success_rate"], "gsr": gsr,
        "target_error_mean_m": overall["target_error_mean_m"],
        "target_error_p90_m": overall["target_error_p90_m"],
        "fall_rate": overall["fall_rate"], "imitation_error_m": overall["imitation_error_m"],
        "contact_error_mean_m": overall["contact_error_mean_m"],
        "contact_sr": overall["contact_sr"],
        **({"object_success_rate": overall["object_success_rate"]}
           if "object_success_rate" in overall else {}),
        "skills": per_skill,
    }


# --- robustness sweeps (SkillMimic, table 2) ----------------------------------------------------

SWEEP_FACTORS: dict[str, tuple[float, ...]] = {
    "radius": (0.5, 0.7, 0.9, 1.1, 1.3, 1.5),
    "density": (0.1, 0.4, 0.7, 2.0, 3.0, 4.0),
    "restitution": (0.6, 0.8, 1.2, 1.4, 1.6, 1.8),
}


def scaled_object(obj: SkillObject, prop: str, factor: float) -> SkillObject:
    """The object with one property scaled: the radius (a ball; a box's size) at its mass,
    the density (so the mass) at its size, or the restitution (capped at 1, where a bounce
    keeps all its speed)."""
    d = obj.to_dict()
    if prop == "radius":
        if obj.kind == "ball":
            d["radius"] = float(obj.radius) * factor
        else:
            d["size"] = [float(x) * factor for x in obj.size or []]
    elif prop == "density":
        d["mass"] = float(obj.mass) * factor
    elif prop == "restitution":
        d["restitution"] = min(1.0, float(obj.restitution) * factor)
    else:
        raise ValueError(f"unknown sweep property {prop!r} (known: {list(SWEEP_FACTORS)})")
    return SkillObject.from_dict(d)


def sweep(checkpoint_path: str | Path, motion_of: Callable[[int], Motion], cfg: EvalConfig,
          factors: dict[str, tuple[float, ...]] | None = None, indices: list[int] | None = None,
          progress: Callable[[float, str], None] | None = None,
          cancelled: Callable[[], bool] | None = None) -> dict[str, Any]:
    """Replay a checkpoint under scaled object properties, one factor at a time: for each
    property and factor, an environment with the changed object, ``cfg.episodes`` goal-region
    targets per object skill, and the skills' object success rate (their rule) and SR.
    Factor 1 (the trained object) is the baseline row."""
    factors = SWEEP_FACTORS if factors is None else factors
    for prop in factors:
        if prop not in SWEEP_FACTORS:
            raise ValueError(f"unknown sweep property {prop!r} (known: {list(SWEEP_FACTORS)})")
    runs = [("baseline", 1.0)] + [(p, float(f)) for p, fs in factors.items() for f in fs]
    rows: list[dict[str, Any]] = []
    for i, (prop, factor) in enumerate(runs):
        env, policy, skills = policy_env(
            checkpoint_path, motion_of, cfg.num_envs, cfg.randomize, cfg.seed,
            object_change=None if prop == "baseline" else (prop, factor))
        try:
            chosen = [k for k in (range(len(skills)) if indices is None else indices)
                      if skills[k].object.kind != "none"]
            if not chosen:
                raise ValueError("the checkpoint's skills have no object to sweep")
            res = evaluate(env, policy, skills, cfg, cancelled=cancelled, indices=chosen,
                           wide=False)["skills"]
        finally:
            env.close()
        obj = env.object
        for r in res:
            rows.append({"property": prop, "factor": factor, "skill_id": r["skill_id"],
                         "skill": r["name"], "rule": r.get("object_rule", "none"),
                         "object_success_rate": r.get("object_success_rate"),
                         "sr": r["success_rate"], "fall_rate": r["fall_rate"],
                         "radius": obj.radius, "size": obj.size, "mass": obj.mass,
                         "restitution": obj.restitution})
        if progress is not None:
            progress((i + 1) / len(runs), f"{prop} x{factor:g} done")
    return {"factors": {p: list(f) for p, f in factors.items()},
            "episodes_per_value": cfg.episodes, "rows": rows}


SWEEP_COLUMNS = ("property", "factor", "skill_id", "skill", "rule", "object_success_rate",
                 "sr", "fall_rate", "radius", "mass", "restitution")


def sweep_csv(result: dict[str, Any]) -> str:
    """The sweep's rows as CSV (one row per property, factor and skill)."""
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(SWEEP_COLUMNS)
    for row in result["rows"]:
        w.writerow(["" if row.get(c) is None else row.get(c) for c in SWEEP_COLUMNS])
    return buf.getvalue()


def rollout(env: Any, policy: Policy, skill_index: int, skill: Skill,
            target: dict[str, Any] | None, lead_s: float = 1.0,
            tolerance_m: float = 0.1) -> dict[str, Any]:
    """One episode for one explicit target, recorded frame by frame for replay.

    ``target``: {"position": [3]} (required if given), optional "direction", "time_offset_s";
    None means the nominal interaction.
    """
    nom = skill.nominal
    if nom is None:
        raise ValueError(f"skill {skill.name!r} has no nominal interaction")
    target = {k: v for k, v in (target or {}).items() if v is not None}
    pos = np.asarray(target.get("position", nom.position), dtype=np.float64)
    direction = np.asarray(target.get("direction", nom.direction), dtype=np.float64)
    if pos.shape != (3,) or direction.shape != (3,) or not np.all(np.isfinite(pos)) \
            or not np.all(np.isfinite(direction)) or np.linalg.norm(direction) < 1e-9:
        raise ValueError("target: position and direction must be 3 finite numbers "
                         "(direction non-zero)")
    pos = pos.reshape(1, 3)
    direction = (direction / np.linalg.norm(direction)).reshape(1, 3)
    dt = np.array([float(target.get("time_offset_s", 0.0))])
    targets = GoalTargets(position=pos, direction=direction, axis=nom.axis.reshape(1, 3),
                          time_offset=dt)
    out = run_targets(env, policy, skill_index, targets, lead_s, record=True)[0]
    _summary([out], tolerance_m)
    frames = out.pop("frames", [])
    return {
        "skill_id": skill.id, "skill": skill.name, "robot": skill.robot,
        "link": skill.interaction.link, "fps": 1.0 / env.step_dt,
        "target": {"position": pos[0].tolist(), "direction": direction[0].tolist(),
                   "time_offset_s": float(dt[0])},
        "contact_time_s": float(nom.time_s + dt[0]),
        "outcome": {**{k: out.get(k) for k in ("success", "error_m", "min_dist_m", "fallen",
                                               "imitation_error_m", "finished")},
                    **{k: out[k] for k in ("rule_success", "object_error_m",
                                           "object_max_height_m") if k in out}},
        "object": skill.object.to_dict(),
        "joint_names": list(env.robot.joint_names),
        "frames": frames,
    }
