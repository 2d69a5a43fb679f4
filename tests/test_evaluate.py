"""Evaluation and rollouts on the real environment (skills.env.task.TaskEnv, MuJoCo physics).

The policy is the pure reference tracker of residual actions (zero residual: PD on the
demonstration), which lags the reference, so it misses the nominal target. The test first
records where the link really is at contact, then checks that evaluation scores targets there
as hits (error ~ 0) and targets 0.5 m away as misses: the success rule and the error can fail.
Randomisation is off, so the physics is deterministic. Runs in about 15 s.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from skills.env.config import EnvConfig
from skills.env.task import TaskEnv
from skills.evaluate import EvalConfig, evaluate, rollout
from skills.examples import get_example
from skills.goals import GoalRegion
from skills.robots import get_robot


@pytest.fixture(scope="module")
def setup():
    ex = get_example("example-forehand")
    motion = ex.motion()
    skill = ex.skill(motion)
    skill.id = 7
    cfg = EnvConfig(num_envs=4, action_mode="residual", nthread=1)
    cfg.randomization.disable()
    env = TaskEnv(get_robot(ex.robot), [skill], [motion], cfg)

    def policy(obs):
        return torch.zeros(env.num_envs, env.num_actions)

    yield env, policy, skill
    env.close()


def test_rollout_records_a_replayable_episode(setup) -> None:
    env, policy, skill = setup
    r = rollout(env, policy, 0, skill, None)
    assert r["skill_id"] == 7 and r["link"] == "racket_sweet_spot"
    assert r["target"]["position"] == pytest.approx(skill.nominal.position.tolist())
    assert r["contact_time_s"] == pytest.approx(skill.nominal.time_s)
    frames = r["frames"]
    assert len(frames) > 50
    f = frames[0]
    assert len(f["joint_pos"]) == len(r["joint_names"]) == env.num_actions
    assert len(f["root_pos"]) == 3 and len(f["root_quat"]) == 4 and len(f["link_pos"]) == 3
    assert r["outcome"]["finished"] and not r["outcome"]["fallen"]
    # the lagging tracker misses the nominal target
    assert r["outcome"]["error_m"] > 0.1 and r["outcome"]["success"] is False


def test_evaluate_scores_hits_and_misses(setup) -> None:
    env, policy, skill = setup
    r = rollout(env, policy, 0, skill, None)
    t_contact = r["contact_time_s"]
    frame = min(r["frames"], key=lambda f: abs(f["t"] - t_contact))
    actual = np.array(frame["link_pos"])
    nominal_goal = skill.goal
    try:
        skill.goal = GoalRegion(offset_mean=actual - skill.nominal.position,
                                offset_std=[0, 0, 0], cone_deg=0, time_jitter_s=0)
        rep = evaluate(env, policy, [skill], EvalConfig(episodes=4, num_envs=4, widen=2.0))
        assert rep["sr"] == 1.0 and rep["gsr"] == 1.0
        assert rep["target_error_mean_m"] < 0.01
        assert rep["fall_rate"] == 0.0 and rep["imitation_error_m"] < 0.1
        s = rep["skills"][0]
        assert s["skill_id"] == 7 and len(s["outcomes"]) == 4 and s["sr"] == 1.0
        assert all(o["success"] for o in s["outcomes"])
        skill.goal = GoalRegion(offset_mean=actual - skill.nominal.position + [0, 0, 0.5],
                                offset_std=[0, 0, 0], cone_deg=0, time_jitter_s=0)
        rep = evaluate(env, policy, [skill], EvalConfig(episodes=4, num_envs=4))
        assert rep["sr"] == 0.0
        # the error is the link path's closest approach: at most the 0.5 m offset, not far below
        assert 0.4 < rep["target_error_mean_m"] <= 0.5 + 0.01
        # a real goal region: the p90 is at least the mean, the wide region errs more
        skill.goal = GoalRegion(offset_mean=actual - skill.nominal.position,
                                offset_std=[0.1, 0.1, 0.1])
        rep = evaluate(env, policy, [skill], EvalConfig(episodes=8, num_envs=4, seed=1))
        assert rep["target_error_p90_m"] >= rep["target_error_mean_m"]
        assert rep["skills"][0]["wide"]["target_error_mean_m"] > rep["target_error_mean_m"]
        assert rep["sr"] >= rep["gsr"]
    finally:
        skill.goal = nominal_goal


def test_checkpoint_policy_env_evaluate_and_rollout(tmp_path) -> None:
    """A real (1-iteration) PPO checkpoint: rebuilt from the file alone, evaluated, replayed."""
    from skills.evaluate import policy_env
    from skills.train.config import PPOConfig
    from skills.train.runner import Trainer

    ex = get_example("example-forehand")
    motion = ex.motion()
    skill = ex.skill(motion, motion_id=11)
    skill.id = 5
    cfg = EnvConfig(num_envs=4, action_mode="residual", nthread=1)
    ppo = PPOConfig(num_steps_per_env=4, num_learning_epochs=1, num_mini_batches=1,
                    actor_hidden_dims=[32], critic_hidden_dims=[32])
    trainer = Trainer(get_robot(ex.robot), [skill], [motion], cfg, ppo)
    trainer.iterate()
    path = trainer.save(tmp_path / "policy.pt")
    trainer.close()
    asked = []

    def motion_of(motion_id: int):  # type: ignore[no-untyped-def]
        asked.append(motion_id)
        return motion

    env, policy, skills = policy_env(path, motion_of, num_envs=3)
    try:
        assert asked == [11] and [s.id for s in skills] == [5] and env.num_envs == 3
        assert env.cfg.randomization.push_vel == 0.0 and env.cfg.action_mode == "residual"
        rep = evaluate(env, policy, skills, EvalConfig(episodes=3, num_envs=3), indices=[0])
        s = rep["skills"][0]
        assert s["skill_id"] == 5 and len(s["outcomes"]) == 3 and len(s["wide"]["outcomes"]) == 3
        assert 0.0 <= rep["sr"] <= 1.0 and 0.0 <= rep["gsr"] <= 1.0
        assert rep["target_error_mean_m"] is not None and rep["target_error_mean_m"] >= 0
        r = rollout(env, policy, 0, skills[0], {"position": skills[0].nominal.position.tolist()})
        assert r["frames"] and r["outcome"]["finished"]
    finally:
        env.close()
