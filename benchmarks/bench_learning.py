"""Learning benchmark on the CPU: how far PPO gets within a wall-clock budget.

Tasks (the bundled examples): ``forehand`` = fixed-root racket strike (target: SR >= 0.8 and
mean target error < 5 cm within 15 min on 2 cores), ``backhand`` its mirror, ``strokes`` one
policy for both (the library ``bench_throws.py`` throws balls at); ``kick`` = floating-base kick
(target: the robot survives on average >= 80 % of its motion within 60 min); ball skills with
the ball simulated: ``pickup`` (the bundled pickup), ``ballplay-pickup`` and ``ballplay-layup``
(the shared BallPlay-M clips imported onto the humanoid; target: the pickup rule's success rate
>= 0.5 within 60 min), in the HOI reward mode by default. Training runs until the budget is
spent; the final policy is then evaluated deterministically (skills.evaluate) on targets
from the goal region. Writes metrics JSON and a PNG of the curves to --out.

    python benchmarks/bench_learning.py --task forehand --minutes 15 --out benchmarks/out

Reproducible results: the summary records the commit (``dirty`` when skills/, app/ or
benchmarks/ have uncommitted changes), the seed and every setting that affects the run, and
the files are named by them, ``<task>-<commit>[-dirty][-<slug>]-seed<n>[<tag>]`` where the
slug lists only the non-default settings (``SETTINGS``). ``--iterations`` is a budget that
does not depend on machine load; with both budgets the run stops at the first one reached.

TaskNPoint's ablations (section 6; ``benchmarks/bench_ablation.py`` sweeps them):
``--reward-window W`` gives the skill's window W rewarded policy frames around the contact
frame (0: the whole motion; see ``reward_window``), ``--target-reward per-frame`` pays the
paper's per-frame kernel instead of the closest approach (``per_frame_rewards``), and
``--target-shift CM`` moves the goal region's mean CM cm from the nominal contact
(``shift_goal``). The evaluation also reports the error at the demonstrated contact time
(``contact_error_mean_m``, ``contact_sr``), the same measure whatever the window.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TASKS = {
    "forehand": {"example": "example-forehand", "root": "fixed"},
    "backhand": {"example": "example-backhand", "root": "fixed"},
    # a library: one policy for both strokes (the throws benchmark's selection matters)
    "strokes": {"examples": ["example-forehand", "example-backhand"], "root": "fixed"},
    "kick": {"example": "example-kick", "root": "floating"},
    # ball skills (target: the pickup rule's success rate >= 0.5 within 60 min on 2 cores);
    # floating: a root that follows the reference exactly lifts the ball faster than the
    # palms' friction holds it (benchmarks/RESULTS-train.md, "The grip")
    "pickup": {"example": "example-ball-pickup", "root": "floating"},
    "ballplay-pickup": {"clip": "001_007pickle_pick_000.pt", "root": "floating",
                        "success": "pickup"},
    # the layup's window: the release (the last hand-ball contact), not the first (frame 0:
    # the player runs in holding the ball)
    "ballplay-layup": {"clip": "031_015pickle_layup_001_001.pt", "root": "floating",
                       "success": "layup", "contact": "last"},
    # a whole-body skill from a phone video (target: survives >= 80 % of its motion with
    # <= 10 % falls and SR >= 0.5 within 60 min on 2 cores)
    "dancer": {"video": "dancer_600x600_20fps.mp4", "root": "floating"},
    # the same video onto the G1 (its plausibility check reads "doubtful" where the humanoid's
    # reads "no": the README's targets not yet met)
    "g1-dancer": {"video": "dancer_600x600_20fps.mp4", "robot": "g1", "root": "floating"},
    # the G1 (targets: fixed root SR >= 0.9, GSR >= 0.7, < 3 cm within 20 min; floating
    # SR >= 0.6 with <= 10 % falls within 60 min)
    "g1-throw": {"g1_csv": "throw_g1_30fps.csv", "root": "fixed"},
    "g1-throw-floating": {"g1_csv": "throw_g1_30fps.csv", "root": "floating"},
}


FEET = {"l": "left", "r": "right", "b": "both"}


def plant_spec(text: str) -> str:
    """``left:60-102`` (a foot and a frame range) as the compact ``l60-102`` of file names."""
    try:
        foot, frames = text.split(":")
        first, last = (int(x) for x in frames.split("-"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--plant takes FOOT:FIRST-LAST (left:60-102), got "
                                         f"{text!r}") from exc
    if foot not in FEET.values() or not 0 <= first <= last:
        raise argparse.ArgumentTypeError(f"--plant: a foot left, right or both and frames "
                                         f"0 <= FIRST <= LAST, got {text!r}")
    return f"{foot[0]}{first}-{last}"


def g1_throw_skill(csv: str, retime: list[float] | None = None,
                   plant: list[str] | None = None):
    """The shared G1 recording of a throw, imported as a coach imports it (``g1_csv``), the
    right hand marked at the release (its fastest frame), a window of 0.1 s either side.
    ``retime`` (first, last, factor): those frames played ``factor`` times as slowly first,
    as a coach does with *Retime range* (``skills.mend.retime``); then ``plant`` (compact
    ``plant_spec`` strings): a foot put on the floor on a frame range, as *Mark planted*
    does (``skills.mend.plant``)."""
    import numpy as np

    from skills.importers import import_motion_file
    from skills.kinematics import qpos_trajectory, site_positions
    from skills.robots import get_robot
    from skills.skill import build_skill

    robot = get_robot("g1")
    motion = import_motion_file(shared_data() / "g1" / csv, "g1_csv", "g1").motion
    if retime:
        from skills.mend import retime as retime_range

        motion = retime_range(motion, robot, int(retime[0]), int(retime[1]), float(retime[2]))
    for spec in plant or []:
        from skills.mend import plant as plant_range

        first, last = (int(x) for x in spec[1:].split("-"))
        motion = plant_range(motion, robot, first, last, FEET[spec[0]])
    q = qpos_trajectory(robot, motion.root_pos.astype(float), motion.root_quat.astype(float),
                        motion.joint_pos.astype(float))
    hand = site_positions(robot, q, [robot.interaction_links["right_hand"]])[:, 0]
    speed = np.linalg.norm(np.diff(hand, axis=0), axis=1)
    frame = int(np.argmax(speed)) + 1
    half = max(2, int(round(0.1 * motion.fps)))
    window = [max(0, frame - half), min(motion.num_frames - 1, frame + half)]
    skill = build_skill("g1-throw", robot, motion,
                        {"link": "right_hand", "contact_frame": frame, "window": window})
    return robot, skill, motion


def shared_data() -> Path:
    import os

    return Path(os.environ.get("STUDIO_SHARED_DATA", ROOT.parent / "shared" / "data"))


def video_skill(video: str, robot_name: str = "humanoid"):
    """A video of the shared data reconstructed onto a robot as the reconstruct job does
    (MediaPipe pose, retargeting), marked as a coach marks a leg kick of a dance: the foot
    that rises highest, its highest frame the contact, a window of 0.1 s either side."""
    import mujoco
    import numpy as np

    from skills.kinematics import qpos_trajectory, robot_model
    from skills.pose import reconstruct_track
    from skills.retarget import RetargetConfig, retarget
    from skills.robots import get_robot
    from skills.skill import build_skill

    robot = get_robot(robot_name)
    track, _ = reconstruct_track(shared_data() / "video" / video)
    motion = retarget(track, robot, RetargetConfig(balance=True)).motion  # the job's default
    model = robot_model(robot)
    data = mujoco.MjData(model)
    q = qpos_trajectory(robot, motion.root_pos.astype(float), motion.root_quat.astype(float),
                        motion.joint_pos.astype(float))
    height = np.zeros((len(q), len(robot.foot_sites)))
    for t, qt in enumerate(q):
        data.qpos[:] = qt
        mujoco.mj_kinematics(model, data)
        height[t] = [data.site_xpos[model.site(s).id][2] for s in robot.foot_sites]
    frame, foot = np.unravel_index(int(np.argmax(height)), height.shape)
    half = max(2, int(round(0.1 * motion.fps)))
    window = [max(0, int(frame) - half), min(motion.num_frames - 1, int(frame) + half)]
    link = robot.foot_sites[int(foot)]  # the foot site is named for its foot body
    skill = build_skill(f"dancer-{link}", robot, motion,
                        {"link": link, "contact_frame": int(frame), "window": window})
    return robot, skill, motion


def ballplay_skill(clip: str, success: str, trim: list[int] | None = None,
                   contact: str = "first"):
    """A BallPlay-M clip of the shared data imported onto the humanoid as a coach would:
    the importer's motion, its ball, and the window around the hand-ball contact that decides
    the outcome (``contact``: the first, a grab, or the last, a release);
    ``trim`` (first, last): only those frames, as a coach keeps them with *Trim to range*
    (``skills.mend.trim``: a walk-in the plausibility check fails cut away)."""

    import numpy as np

    from skills.importers import import_motion_file
    from skills.robots import get_robot
    from skills.skill import build_skill

    motion = import_motion_file(shared_data() / "ballplay" / clip, "ballplay_pt",
                                "humanoid").motion
    if trim:
        from skills.mend import trim as trim_range

        motion = trim_range(motion, int(trim[0]), int(trim[1]))
    on = np.flatnonzero(motion.contact[:, 0] > 0.5)
    frame = int(on[0 if contact == "first" else -1]) if len(on) else motion.num_frames // 2
    half = max(2, int(round(0.1 * motion.fps)))
    window = [max(0, frame - half), min(motion.num_frames - 1, frame + half)]
    robot = get_robot("humanoid")
    obj = {**motion.meta["object"], "success": success}
    skill = build_skill(f"ballplay-{clip.split('_')[2]}", robot, motion,
                        {"link": "right_hand", "contact_frame": frame, "window": window},
                        obj=obj)
    return robot, skill, motion


def task_library(task: dict[str, Any], retime: list[float] | None = None,
                 plant: list[str] | None = None, trim: list[int] | None = None):
    """(robot, skills, motions) of a ``TASKS`` entry: one skill, or several bundled examples
    trained as one policy (``examples``); ``retime`` and ``plant`` for the G1 throw
    (``g1_throw_skill``)."""
    from skills.examples.library import get_example
    from skills.robots import get_robot

    if "clip" in task:
        robot, skill, motion = ballplay_skill(task["clip"], task["success"], trim,
                                              task.get("contact", "first"))
    elif "video" in task:
        robot, skill, motion = video_skill(task["video"], task.get("robot", "humanoid"))
    elif "g1_csv" in task:
        robot, skill, motion = g1_throw_skill(task["g1_csv"], retime, plant)
    else:
        exs = [get_example(name) for name in task.get("examples", [task.get("example")])]
        motions = [ex.motion() for ex in exs]
        skills = [ex.skill(m) for ex, m in zip(exs, motions, strict=True)]
        return get_robot(exs[0].robot), skills, motions
    return robot, [skill], [motion]


def evaluate_checkpoint(path: Path, robot, skills, motions, episodes: int
                        ) -> tuple[dict[str, Any], float]:
    """(evaluation report, survival from frame 0) of a saved policy: deterministic, no
    randomisation, the benchmark's fixed targets (seed 123)."""
    from skills.env.task import TaskEnv
    from skills.evaluate import EvalConfig, evaluate
    from skills.train.checkpoint import load_policy

    policy, env_cfg = load_policy(path)
    env_cfg.num_envs = 32
    env_cfg.randomization.disable()
    env = TaskEnv(robot, skills, motions, env_cfg)
    try:
        report = evaluate(env, policy, skills, EvalConfig(episodes=episodes, num_envs=32,
                                                          seed=123))
        return report, survival(env, policy, 64)
    finally:
        env.close()


def survival(env, policy, episodes: int) -> float:
    """Mean fraction of the motion survived from frame 0 with the deterministic policy."""
    import torch

    k = 0
    length = int(env.ref.length[k])
    n = env.num_envs
    fractions = []
    for _ in range(max(1, episodes // n)):
        ids = torch.arange(n)
        skill = env.skills[k]
        pos = torch.as_tensor(skill.nominal.position, dtype=torch.float32).expand(n, 3)
        d = torch.as_tensor(skill.nominal.direction, dtype=torch.float32).expand(n, 3)
        env.set_goals(ids, k, pos, d, start_step=0)
        alive = torch.ones(n, dtype=torch.bool)
        survived = torch.zeros(n)
        obs = env.get_observations()
        for _ in range(length - 1):
            obs, _, dones, _ = env.step(policy(obs["actor"]))
            alive &= ~dones
            survived += alive.float()
        fractions.append(survived / (length - 1))
    return float(torch.cat(fractions).mean())


# every argument that affects a run, in file-name order: (short code of the slug, default).
# The slug names only the settings that differ from these defaults.
SETTINGS: dict[str, tuple[str, Any]] = {
    "minutes": ("m", 15.0), "iterations": ("it", None), "num_envs": ("n", 64),
    "action_mode": ("", "residual"), "steps_per_env": ("spe", 24), "init_std": ("std", 1.0),
    "hidden": ("h", None), "desired_kl": ("kl", None), "residual_scale": ("rs", None),
    "compile": ("c", False), "solver": ("s", None), "eval_episodes": ("ev", 128),
    "reward_mode": ("", "hoi"), "root": ("", None), "reward_window": ("w", None),
    "target_reward": ("", "closest"), "target_shift": ("sh", None),
    "goal_std": ("g", None), "time_jitter": ("tj", None),
    "probe_every": ("pe", 100), "probe_episodes": ("pep", 32), "reward": ("r", None),
    "torque_feedforward": ("tff", False), "retime": ("rt", None),
    "target_feedforward": ("tgt", False), "plant": ("pl", None), "trim": ("tr", None),
    "entropy_coef": ("ent", None), "entropy_anneal": ("ea", None),
}
DEFAULT_MINUTES = SETTINGS["minutes"][1]  # the budget without --minutes or --iterations
# the per-frame target terms (TaskNPoint's form): the weights and stds the closest-approach
# terms replaced (skills.env.config.default_rewards' docstring), paid at every window frame
PER_FRAME_TERMS = {"target_pos": (10.0, 0.3), "target_pos_fine": (20.0, 0.05)}
TRACKED = ("skills", "app", "benchmarks")  # the code a result depends on (``dirty``)


def reward_settings(items: list[str]) -> dict[str, float]:
    """``["anchor_pos_std=0.1"]`` as the flat reward settings of a train config."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        try:
            out[key.strip()] = float(value)
        except ValueError:
            sep = ""
        if not sep or not key.strip():
            raise SystemExit(f"--reward {item!r}: expected SETTING=NUMBER "
                             "(e.g. anchor_pos_std=0.1)")
    return out


HISTORY_EVERY = 8  # result files keep every this many iterations (and every probe, the last)


def thin_history(history: list[dict[str, Any]], every: int = HISTORY_EVERY
                 ) -> list[dict[str, Any]]:
    """The rows a result file keeps: a 60-minute run has ~5600 iterations of ~40 metrics
    (6 MB of JSON); every ``every``-th iteration, each evaluation probe and the last row
    draw the same curves."""
    return [h for i, h in enumerate(history)
            if i % every == every - 1 or "eval/success_rate" in h or i == len(history) - 1]


def lr_at_floor_share(history: list[dict[str, Any]]) -> float | None:
    """The share of iterations whose learning rate sat at the adaptive schedule's floor, over
    the whole run (the file keeps a thinned history): a run stuck there barely learns."""
    from skills.train.config import LR_FLOOR

    lrs = [float(h["learning_rate"]) for h in history if "learning_rate" in h]
    return sum(lr <= LR_FLOOR for lr in lrs) / len(lrs) if lrs else None


def to_success(history: list[dict[str, Any]], samples_per_iteration: int,
               sr: float = 0.8) -> dict[str, Any]:
    """Sample efficiency: the first probe (deterministic evaluation during training) at SR
    ``sr`` or above, as iterations, env-steps (samples) and wall-clock minutes; None where no
    probe reached it."""
    for h in history:
        if h.get("eval/success_rate", -1.0) >= sr:
            it = int(h["iteration"])
            return {"to_sr08_iterations": it, "to_sr08_env_steps": it * samples_per_iteration,
                    "to_sr08_minutes": float(h["wall_s"]) / 60.0}
    return {"to_sr08_iterations": None, "to_sr08_env_steps": None, "to_sr08_minutes": None}


def git_commit(root: Path = ROOT) -> tuple[str, bool]:
    """The short commit of HEAD and whether tracked files under ``TRACKED`` differ from it
    ("unknown", False outside a git checkout)."""
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, check=True,
                                capture_output=True, text=True).stdout.strip()
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                                 *TRACKED], cwd=root, check=True, capture_output=True,
                                text=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return "unknown", False
    return commit, bool(status.strip())


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return ""
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, list | tuple):
        return "x".join(_fmt(v) for v in value)
    return str(value)


def settings_of(args: argparse.Namespace) -> dict[str, Any]:
    """The run's settings (``SETTINGS``' keys) as plain data."""
    out = {}
    for key in SETTINGS:
        v = getattr(args, key)
        out[key] = list(v) if isinstance(v, list | tuple) else v
    return out


def settings_slug(settings: dict[str, Any]) -> str:
    """The non-default settings, dash separated (``kl0.05-rs0.2``; a flag by its code alone,
    a choice by its value: ``per-frame``)."""
    parts = []
    for key, (code, default) in SETTINGS.items():
        v = settings.get(key, default)
        if v is None or v == default:
            continue
        parts.append(code if isinstance(v, bool) else f"{code}{_fmt(v)}")
    return "-".join(parts)


def result_stem(task: str, commit: str, dirty: bool, settings: dict[str, Any], seed: int,
                tag: str = "") -> str:
    """The result files' name (without extension): task, commit, settings slug, seed, tag."""
    slug = settings_slug(settings)
    parts = [task, commit + ("-dirty" if dirty else "")] + ([slug] if slug else [])
    return "-".join(parts) + f"-seed{seed}{tag}"


def reward_window(skill: Any, motion: Any, width: int) -> tuple[int, int]:
    """The window [first, last] (motion frames) that rewards ``width`` policy frames centred
    on the contact frame c, clipped to the motion; 0 is the whole motion.

    The contact time is jittered continuously (the goal region's time_jitter_s) and the
    window moves with it, so a window [lo, hi] holds hi - lo policy steps (at the policy
    rate of the bundled motions, 50 Hz): W frames are [c - (W-1)//2, c - (W-1)//2 + W], and
    the one frame of W = 1 is the step at the contact time, the one the contact error is
    measured at. (A target with no time offset at all puts both bounds on policy steps: W + 1
    frames; goal regions with a time jitter draw that with probability 0.)"""
    last = motion.num_frames - 1
    if width == 0:
        return 0, last
    if width < 0:
        raise ValueError(f"--reward-window must be >= 0 frames, got {width}")
    c = skill.interaction.contact_frame
    lo = c - (width - 1) // 2
    return max(0, lo), min(last, lo + width)


def shift_direction(skill: Any) -> Any:
    """The unit vector a ``--target-shift`` moves the goal mean along: the horizontal part of
    the link's velocity at contact (the swing's or kick's direction of travel, so the target
    moves along the strike), or x where that is under 10 % of the speed (a vertical motion)."""
    import numpy as np

    d = np.asarray(skill.nominal.direction, dtype=np.float64).copy()
    d[2] = 0.0
    n = float(np.linalg.norm(d))
    return d / n if n >= 0.1 else np.array([1.0, 0.0, 0.0])


def shift_goal(skill: Any, cm: float) -> None:
    """Move the skill's goal region mean ``cm`` cm along ``shift_direction`` (in place):
    training draws its targets, and the evaluation its, around the shifted mean."""
    skill.goal.offset_mean = skill.goal.offset_mean + 0.01 * cm * shift_direction(skill)


def set_goal(skill: Any, std: list[float] | None, jitter: float | None) -> None:
    """The skill's goal region with another spread (m per axis) and contact-time jitter (s),
    validated as a coach's goal is (in place): training and evaluation draw from it."""
    from skills.goals import GoalRegion

    goal = skill.goal.to_dict()
    if std is not None:
        goal["offset_std"] = list(std)
        goal.pop("covariance", None)
    if jitter is not None:
        goal["time_jitter_s"] = jitter
    skill.goal = GoalRegion.from_dict(goal)


def per_frame_rewards(rewards: dict[str, Any]) -> None:
    """Replace the closest-approach target terms by the per-frame kernel (in place)."""
    from skills.env import rewards as terms
    from skills.env.terms import RewardTermCfg

    for name, (weight, std) in PER_FRAME_TERMS.items():
        rewards[name] = RewardTermCfg(terms.target_pos_frame, {"std": std}, weight=weight)


def build_parser() -> argparse.ArgumentParser:
    """The benchmark's arguments (bench_ablation parses its runs' with it to name them)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", choices=sorted(TASKS), default="forehand")
    p.add_argument("--minutes", type=float, default=None,
                   help=f"wall-clock budget (default {DEFAULT_MINUTES:g} without --iterations)")
    p.add_argument("--iterations", type=int, default=None,
                   help="iteration budget (with --minutes: whichever is reached first)")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--action-mode", choices=["default", "residual"], default="residual")
    p.add_argument("--steps-per-env", type=int, default=24)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--init-std", type=float, default=1.0)
    p.add_argument("--hidden", type=int, nargs="+", default=None,
                   help="actor and critic hidden sizes (default: PPOConfig's)")
    p.add_argument("--residual-scale", type=float, default=None,
                   help="EnvConfig.residual_action_scale (rad per unit action)")
    p.add_argument("--compile", action="store_true", help="EnvConfig.compile (torch.compile)")
    p.add_argument("--desired-kl", type=float, default=None, help="PPOConfig.desired_kl")
    p.add_argument("--entropy-coef", type=float, default=None,
                   help="PPOConfig.entropy_coef (the bonus that widens the action noise)")
    p.add_argument("--entropy-anneal", type=float, nargs=2, default=None,
                   metavar=("FINAL", "ITERATIONS"),
                   help="anneal that bonus linearly to FINAL over the first ITERATIONS")
    p.add_argument("--solver", type=int, nargs=2, default=None, metavar=("ITER", "LS_ITER"),
                   help="EnvConfig.solver_iterations / solver_ls_iterations")
    p.add_argument("--eval-episodes", type=int, default=128)
    p.add_argument("--reward", action="append", default=None, metavar="SETTING=VALUE",
                   help="a reward setting as a train job's \"rewards\" takes it "
                        "(anchor_pos_std=0.1, target_pos_weight=60); repeatable")
    p.add_argument("--probe-every", type=int, default=100, metavar="N",
                   help="the deterministic evaluation probe (skills.train.probe) every N "
                        "iterations into the history (eval/*: the curve to SR 0.8); 0: none")
    p.add_argument("--probe-episodes", type=int, default=32,
                   help="the probe's goal-region targets")
    p.add_argument("--reward-mode", choices=["additive", "hoi"], default="hoi",
                   help="object skills: the reward mode (EnvConfig via with_object)")
    p.add_argument("--root", choices=["fixed", "floating"], default=None,
                   help="override the task's root mode")
    p.add_argument("--reward-window", type=int, default=None, metavar="W",
                   help="the interaction window as W rewarded frames around the contact "
                        "frame (0: the whole motion; default: the skill's own window)")
    p.add_argument("--target-reward", choices=["closest", "per-frame"], default="closest",
                   help="closest: the window's closest approach paid once (the default "
                        "terms); per-frame: exp(-d^2/std^2) at every window frame")
    p.add_argument("--target-shift", type=float, default=None, metavar="CM",
                   help="shift the goal region's mean CM cm from the nominal contact along "
                        "the link's horizontal direction of travel (shift_direction)")
    p.add_argument("--goal-std", type=float, nargs=3, default=None, metavar=("X", "Y", "Z"),
                   help="the goal region's spread in m per axis (default: the skill's own)")
    p.add_argument("--time-jitter", type=float, default=None, metavar="S",
                   help="the goal region's contact-time jitter in s (default: the skill's)")
    p.add_argument("--torque-feedforward", action="store_true",
                   help="the PD targets carry the reference's inverse-dynamics torque / kp "
                        "(EnvConfig.torque_feedforward; on a floating base the planted legs carry "
                        "the body)")
    p.add_argument("--target-feedforward", action="store_true",
                   help="the PD targets carry the joint offset of the target's offset, faded "
                        "in before the target time (EnvConfig.target_feedforward)")
    p.add_argument("--retime", type=float, nargs=3, default=None,
                   metavar=("FIRST", "LAST", "FACTOR"),
                   help="G1 throw: play frames FIRST..LAST FACTOR times as slowly before "
                        "marking the release (skills.mend.retime; e.g. 108 122 2.5)")
    p.add_argument("--trim", type=int, nargs=2, default=None, metavar=("FIRST", "LAST"),
                   help="BallPlay clip: keep frames FIRST..LAST only, as Trim to range does "
                        "(skills.mend.trim; e.g. 140 280 cuts the pickup's walk-in)")
    p.add_argument("--plant", type=plant_spec, action="append", default=None,
                   metavar="FOOT:FIRST-LAST",
                   help="G1 throw: put a foot flat on the floor on those frames (after any "
                        "--retime) as Mark planted does (skills.mend.plant; repeatable, e.g. "
                        "right:0-29 left:60-102)")
    p.add_argument("--tag", default="", help="an extra suffix of the output file names")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "out"))
    return p


def budgets(args: argparse.Namespace) -> None:
    """The default wall-clock budget where no budget is given (in place)."""
    if args.minutes is None and args.iterations is None:
        args.minutes = DEFAULT_MINUTES


def run_stem(args: argparse.Namespace, commit: str | None = None,
             dirty: bool = False) -> str:
    """The output name of a run with these (parsed) arguments, at ``commit`` or the
    checkout's current one."""
    if commit is None:
        commit, dirty = git_commit()
    budgets(args)
    return result_stem(args.task, commit, dirty, settings_of(args), args.seed, args.tag)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    budgets(args)
    if args.iterations is not None and args.iterations < 1:
        raise SystemExit("--iterations must be at least 1")
    if args.reward_window is not None and args.reward_window < 0:
        raise SystemExit(f"--reward-window must be >= 0 frames, got {args.reward_window}")
    commit, dirty = git_commit()
    settings = settings_of(args)
    stem = run_stem(args, commit, dirty)

    import torch

    from skills.env.config import EnvConfig, apply_reward_overrides, with_object
    from skills.goals import InteractionWindow
    from skills.train.config import PPOConfig
    from skills.train.probe import Probe
    from skills.train.ranking import probe_rank
    from skills.train.runner import Trainer

    task = TASKS[args.task]
    if (args.retime is not None or args.plant) and "g1_csv" not in task:
        raise SystemExit("--retime and --plant apply to the G1 throw tasks only")
    if args.trim and "clip" not in task:
        raise SystemExit("--trim: only a BallPlay clip's task is trimmed (ballplay-pickup, "
                         "ballplay-layup)")
    robot, skills, motions = task_library(task, args.retime, args.plant, args.trim)
    skill = skills[0]  # the first skill: the object, the plot's title
    for sk, mo in zip(skills, motions, strict=True):
        if args.reward_window is not None:
            sk.interaction = InteractionWindow(sk.interaction.link, sk.interaction.contact_frame,
                                               reward_window(sk, mo, args.reward_window))
        if args.target_shift is not None:
            shift_goal(sk, args.target_shift)
        if args.goal_std is not None or args.time_jitter is not None:
            set_goal(sk, args.goal_std, args.time_jitter)
    cfg = EnvConfig(num_envs=args.num_envs, root=args.root or task["root"],
                    action_mode=args.action_mode, seed=args.seed, compile=args.compile)
    if skill.object.kind != "none":
        with_object(cfg, args.reward_mode)
    if args.target_reward == "per-frame":
        if "target_pos" not in cfg.rewards:
            raise SystemExit(f"--target-reward per-frame: the {args.reward_mode} reward mode "
                             "has no target_pos term to replace")
        per_frame_rewards(cfg.rewards)
    if args.reward:
        apply_reward_overrides(cfg.rewards, reward_settings(args.reward))
    if args.residual_scale is not None:
        cfg.residual_action_scale = args.residual_scale
    cfg.torque_feedforward = args.torque_feedforward
    cfg.target_feedforward = args.target_feedforward
    if args.solver is not None:
        cfg.solver_iterations, cfg.solver_ls_iterations = args.solver
    ppo = PPOConfig(num_steps_per_env=args.steps_per_env, init_noise_std=args.init_std)
    if args.desired_kl is not None:
        ppo.desired_kl = args.desired_kl
    if args.entropy_coef is not None:
        ppo.entropy_coef = args.entropy_coef
    if args.entropy_anneal is not None:
        ppo.entropy_coef_final = args.entropy_anneal[0]
        ppo.entropy_anneal_iterations = int(args.entropy_anneal[1])
    if args.hidden:
        ppo.actor_hidden_dims, ppo.critic_hidden_dims = list(args.hidden), list(args.hidden)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    trainer = Trainer(robot, skills, motions, cfg, ppo)
    history: list[dict] = []
    t0 = time.perf_counter()
    minutes = args.minutes
    budget = float("inf") if minutes is None else minutes * 60.0
    max_iterations = args.iterations if args.iterations is not None else float("inf")
    probe = (Probe(robot, skills, motions, cfg, args.probe_episodes)
             if args.probe_every > 0 else None)
    best: tuple[Any, int, Path] | None = None  # (probe rank, iteration, its checkpoint)
    while time.perf_counter() - t0 < budget and trainer.iteration < max_iterations:
        m = trainer.iterate()
        if probe is not None and trainer.iteration % args.probe_every == 0:
            m.update(trainer.probe(probe))  # its seconds count in the wall clock
            rank = probe_rank(m, trainer.iteration)
            if rank is not None and (best is None or rank > best[0]):
                # the policy a coach's Best checkpoint would pick (the studio ranks the same)
                best = (rank, trainer.iteration, trainer.save(out / f"{stem}-best.pt"))
        m["wall_s"] = time.perf_counter() - t0
        m["iteration"] = trainer.iteration
        history.append(m)
        if trainer.iteration % 10 == 0:
            print(f"it {trainer.iteration} {m['wall_s']:.0f}s SR {m.get('success_rate', 0):.2f}"
                  f" rule {m.get('object_success_rate', float('nan')):.2f}"
                  f" err {m.get('target_error_m', float('nan')):.3f} fall "
                  f"{m.get('fall_rate', float('nan')):.2f} steps/s {m['env_steps_per_s']:.0f}",
                  flush=True)
    ckpt = trainer.save(out / f"{stem}.pt")
    trainer.close()
    if probe is not None:
        probe.close()

    # deterministic evaluation of the final policy (no randomisation)
    report, surv = evaluate_checkpoint(ckpt, robot, skills, motions, args.eval_episodes)
    best_probe = None
    if best is not None:  # the best probe's policy, on the final evaluation's own targets
        b_report, b_surv = ((report, surv) if best[1] == trainer.iteration else
                            evaluate_checkpoint(best[2], robot, skills, motions,
                                                args.eval_episodes))
        best_probe = {"iteration": best[1], "eval_sr": b_report["sr"],
                      "eval_gsr": b_report["gsr"],
                      "eval_target_error_mean_m": b_report["target_error_mean_m"],
                      "eval_target_error_p90_m": b_report["target_error_p90_m"],
                      "eval_fall_rate": b_report["fall_rate"], "survival_fraction": b_surv,
                      "eval_object_success_rate": b_report.get("object_success_rate")}
    summary = {
        "task": args.task, "commit": commit, **({"dirty": True} if dirty else {}),
        "seed": args.seed, "settings": settings, "slug": settings_slug(settings),
        "action_mode": args.action_mode, "num_envs": args.num_envs,
        "minutes": minutes, "iterations": history[-1]["iteration"] if history else 0,
        "train_minutes": (history[-1]["wall_s"] / 60.0) if history else 0.0,
        "eval_sr": report["sr"], "eval_gsr": report["gsr"],
        "eval_target_error_mean_m": report["target_error_mean_m"],
        "eval_target_error_p90_m": report["target_error_p90_m"],
        "eval_contact_error_mean_m": report["contact_error_mean_m"],
        "eval_contact_sr": report["contact_sr"],
        "interaction_window": list(skill.interaction.window),
        "contact_frame": skill.interaction.contact_frame,
        "goal_offset_mean": [float(x) for x in skill.goal.offset_mean],
        "target_terms": {k: {"func": cfg.rewards[k].func.__name__,
                             "weight": cfg.rewards[k].weight, **cfg.rewards[k].params}
                         for k in ("target_pos", "target_pos_fine") if k in cfg.rewards},
        "eval_fall_rate": report["fall_rate"], "survival_fraction": surv,
        **({"eval_skills": [{k: r.get(k) for k in ("name", "sr", "gsr", "target_error_mean_m",
                                                    "target_error_p90_m", "fall_rate")}
                            for r in report["skills"]]} if len(skills) > 1 else {}),
        **to_success(history, args.num_envs * args.steps_per_env),
        "lr_at_floor_share": lr_at_floor_share(history),
        "eval_object_success_rate": report.get("object_success_rate"),
        "object_rule": skill.object.success, "reward_mode": args.reward_mode,
        "root": cfg.root,
        "mean_env_steps_per_s": sum(h["env_steps_per_s"] for h in history) / max(1, len(history)),
        "torch_threads": torch.get_num_threads(),
        "residual_action_scale": cfg.residual_action_scale, "compile": cfg.compile,
        "hidden": ppo.actor_hidden_dims, "init_std": args.init_std,
        "desired_kl": ppo.desired_kl,
        "solver": [cfg.solver_iterations, cfg.solver_ls_iterations],
        "torque_feedforward": cfg.torque_feedforward,
        "target_feedforward": cfg.target_feedforward,
        "entropy_coef": ppo.entropy_coef,
        "entropy_anneal": (None if ppo.entropy_coef_final is None
                           else [ppo.entropy_coef_final, ppo.entropy_anneal_iterations]),
        # the checkpoint of the best probe (skills.train.ranking), evaluated as the last is
        **({"best_probe": best_probe} if best_probe is not None else {}),
    }
    result = out / f"{stem}.json"
    result.write_text(json.dumps({"summary": summary, "history": thin_history(history),
                                  "history_note": f"every {HISTORY_EVERY}th iteration, each "
                                                  "probe and the last"}, indent=1))
    print(json.dumps(summary, indent=1))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(14, 4))
    w = [h["wall_s"] / 60 for h in history]
    probed = [h for h in history if "eval/success_rate" in h]
    pw = [h["wall_s"] / 60 for h in probed]
    ax[0].plot(w, [h.get("success_rate", float("nan")) for h in history],
               label="training (stochastic, randomised)")
    ax[0].plot(pw, [h["eval/success_rate"] for h in probed], "o-", color="tab:red",
               label="evaluation probe (deterministic)")
    ax[0].set_title("success rate")
    ax[0].legend()
    ax[1].plot(w, [100 * h.get("target_error_m", float("nan")) for h in history],
               label="training")
    ax[1].plot(pw, [100 * h.get("eval/target_error_m", float("nan")) for h in probed], "o-",
               color="tab:red", label="evaluation probe")
    ax[1].set_title("target error (cm)")
    ax[1].legend()
    ax[2].plot(w, [h.get("fall_rate", float("nan")) for h in history], label="fall rate")
    main_reward = "reward/hoi" if "reward/hoi" in history[-1] else "reward/body_pos"
    ax[2].plot(w, [h.get(main_reward, float("nan")) for h in history], label=main_reward)
    if skill.object.success != "none":
        ax[0].plot(w, [h.get("object_success_rate", float("nan")) for h in history],
                   label=f"{skill.object.success} rule")
        ax[0].legend()  # again, with the rule
    ax[2].legend()
    for a in ax:
        a.set_xlabel("wall-clock minutes")
    rule = summary["eval_object_success_rate"]
    rule_text = "" if rule is None else f"{skill.object.success} {rule:.2f}, "
    fig.suptitle(f"{stem}: {rule_text}eval SR {summary['eval_sr']:.2f}, err "
                 f"{100 * (summary['eval_target_error_mean_m'] or float('nan')):.1f} cm, "
                 f"survival {surv:.2f}")
    fig.tight_layout()
    fig.savefig(out / f"{stem}.png", dpi=80)
    plt.close(fig)
    print(f"result: {result}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
