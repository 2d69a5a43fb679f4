"""Balls thrown at a trained library: the planner (``skills.planner``) picks and times the
skill, the policy plays it, MuJoCo says whether the interaction link met the ball.

One throw per env, all envs at once. A throw starts with the ball leaving the launcher; until
the planner locks a skill the ball flies in a scene of the floor and the ball alone (the robot
is not in play yet: it waits in the skill's start pose). At the lock the env starts the chosen
skill's episode at the frame that puts its nominal contact at the predicted contact time, and
the ball is handed over into the robot's scene. Every control step until contact the planner
moves the target (``TaskEnv.update_goals``). The tracker samples the ball at its own rate,
with noise, latency and dropouts; the planner only sees fixes that have arrived.

A miss says why: ``too late`` (no skill could start in time), ``out of reach`` (the ball passes
outside every skill's goal region), ``no contact`` (the link missed it) or ``fell``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from skills.evaluate import policy_env
from skills.motion import Motion
from skills.planner.ballistics import calibrated
from skills.planner.select import OUT_OF_REACH, TOO_LATE, SkillOption
from skills.skill import Skill
from skills.throws.config import (
    BALL,
    FELL,
    MISS_REASONS,
    NO_CONTACT,
    ThrowConfig,
    TrackerConfig,
)
from skills.throws.launcher import Launch, aim_bounce, aim_direct, draw_launches
from skills.throws.report import predicted_path, summarize
from skills.throws.simulate import run_throws

__all__ = ["BALL", "FELL", "MISS_REASONS", "NO_CONTACT", "OUT_OF_REACH", "TOO_LATE", "Launch",
           "ThrowConfig", "TrackerConfig", "aim_bounce", "aim_direct", "calibrated",
           "draw_launches", "evaluate_throws", "predicted_path", "run_throws", "summarize",
           "throws_env"]


def throws_env(checkpoint_path: str | Path, motion_of: Callable[[int], Motion],
               cfg: ThrowConfig) -> tuple[Any, Any, list[Skill]]:
    """The checkpoint's policy and env, with the incoming ball in the scene and each skill
    link's contact with it sensed (eager: a throw batch is short)."""
    return policy_env(checkpoint_path, motion_of, cfg.num_envs, seed=cfg.seed,
                      scene_object=cfg.ball, link_contacts=True)


def evaluate_throws(checkpoint_path: str | Path, motion_of: Callable[[int], Motion],
                    cfg: ThrowConfig, record: int = 1, indices: list[int] | None = None,
                    progress: Callable[[float, str], None] | None = None,
                    cancelled: Callable[[], bool] | None = None) -> dict[str, Any]:
    """``cfg.throws`` throws from the distribution at the checkpoint's library (``indices``:
    the skills the planner may choose, default all)."""
    cfg.check()
    env, policy, skills = throws_env(checkpoint_path, motion_of, cfg)
    try:
        chosen = list(range(len(skills))) if indices is None else list(indices)
        library = [skills[k] for k in chosen]
        model = calibrated(cfg.ball, env.cfg.sim_dt)
        launches = draw_launches(cfg, library, model, np.random.default_rng(cfg.seed))
        outcomes = run_throws(env, policy, skills, cfg, launches, record=record,
                              cancelled=cancelled, progress=progress, indices=chosen)
    finally:
        env.close()
    opts = [SkillOption.of(s, lead_s=cfg.lead_s) for s in library]
    return {**summarize(outcomes, library), "config": cfg.to_dict(),
            "robot": library[0].robot, "joint_names": list(env.robot.joint_names),
            "fps": 1.0 / env.step_dt, "sim_dt": env.cfg.sim_dt,
            "skills": [{"name": s.name, "skill_id": s.id, "link": s.interaction.link,
                        "contact": o.contact.tolist(), "lead_s": o.lead_s}
                       for s, o in zip(library, opts, strict=True)],
            "outcomes": outcomes}
