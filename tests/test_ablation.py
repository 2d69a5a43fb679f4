"""TaskNPoint's ablations: the per-frame target term, the W-frame window, the shifted goal
mean and the evaluation's error at the contact time that compares windows.

Real MuJoCo on the bundled forehand (pinned pelvis, residual actions); about 15 s.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from skills.env import rewards
from skills.env.config import EnvConfig, RandomizationConfig
from skills.env.task import TaskEnv
from skills.env.terms import RewardTermCfg
from skills.evaluate import EvalConfig, evaluate
from skills.examples.library import get_example
from skills.goals import InteractionWindow
from skills.robots import get_robot

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import bench_learning  # noqa: E402

NO_RANDOM = RandomizationConfig(push_vel=0.0, com_offset=0.0, encoder_bias=0.0,
                                foot_friction=(1.0, 1.0))
N = 6


@pytest.fixture()
def forehand():
    ex = get_example("example-forehand")
    motion = ex.motion()
    return get_robot(ex.robot), ex.skill(motion), motion


def _cfg(**kw) -> EnvConfig:  # noqa: ANN003
    return EnvConfig(num_envs=N, root="fixed", action_mode="residual", seed=0,
                     randomization=NO_RANDOM, nthread=1, **kw)


def _with_window(skill, motion, width: int):  # noqa: ANN001, ANN202
    skill.interaction = InteractionWindow(skill.interaction.link,
                                          skill.interaction.contact_frame,
                                          bench_learning.reward_window(skill, motion, width))
    return skill


def test_reward_window_spans_w_frames_around_the_contact_and_clips(forehand):
    _, skill, motion = forehand
    c = skill.interaction.contact_frame
    assert bench_learning.reward_window(skill, motion, 1) == (c, c + 1)
    assert bench_learning.reward_window(skill, motion, 3) == (c - 1, c + 2)
    assert bench_learning.reward_window(skill, motion, 9) == (c - 4, c + 5)
    assert bench_learning.reward_window(skill, motion, 0) == (0, motion.num_frames - 1)
    assert bench_learning.reward_window(skill, motion, 1000) == (0, motion.num_frames - 1)
    with pytest.raises(ValueError, match="reward-window"):
        bench_learning.reward_window(skill, motion, -1)


@pytest.mark.parametrize("width", [1, 3])
def test_per_frame_target_term_pays_the_step_distance_kernel_at_w_jittered_frames(
        forehand, width):
    """target_pos_frame = exp(-d^2/std^2) of the link's segment distance over the step, at
    exactly W steps of each motion whatever its contact-time jitter, and 0 elsewhere."""
    robot, skill, motion = forehand
    _with_window(skill, motion, width)
    cfg = _cfg()
    std = 0.3
    cfg.rewards["target_pos_frame"] = RewardTermCfg(rewards.target_pos_frame, {"std": std},
                                                    weight=10.0)
    env = TaskEnv(robot, [skill], [motion], cfg)
    try:
        nom = skill.nominal
        ids = torch.arange(N)
        # targets a few cm off the nominal point, contact times jittered both ways (as goal
        # regions draw them, continuously: a time offset of exactly 0 puts both window bounds
        # on policy steps, W + 1 of them)
        pos = torch.as_tensor(nom.position, dtype=torch.float32) + torch.linspace(
            -0.05, 0.05, N)[:, None] * torch.tensor([1.0, 0.0, 0.5])
        jitter = torch.tensor([-0.039, -0.021, -0.004, 0.009, 0.017, 0.033])
        start = skill.interaction.window[0] - 8
        env.set_goals(ids, 0, pos, torch.as_tensor(nom.direction).expand(N, 3),
                      time_offset=jitter, start_step=start)
        env.step(torch.zeros(N, env.num_actions))  # the first step after the restart
        paid = torch.zeros(N, dtype=torch.long)
        contact_steps = torch.zeros(N, dtype=torch.long)
        for _ in range(20):
            before = env.link_state()[0].clone()
            t_contact = env.t_contact.clone()
            t_before = env.step_idx.float() * env.step_dt
            env.step(torch.zeros(N, env.num_actions))
            after = env.link_state()[0]
            dist = rewards.segment_distance(before, after, env.target_pos)
            win = env.in_window()
            expected = torch.exp(-dist**2 / std**2) * win.float() * skill.reward_scale
            got = env.term_values["target_pos_frame"]
            assert torch.allclose(got, expected, atol=1e-5), (got, expected)
            assert bool(torch.all(got[~win] == 0.0))
            paid += win.long()
            # the step at which the env records the distance at the contact time
            t = env.step_idx.float() * env.step_dt
            at_contact = (t >= t_contact) & (t_before < t_contact)
            contact_steps += (at_contact & win).long()
        assert paid.tolist() == [width] * N
        if width == 1:  # the one rewarded frame is the contact frame
            assert contact_steps.tolist() == [1] * N
    finally:
        env.close()


def test_per_frame_rewards_replace_the_closest_approach_terms():
    cfg = EnvConfig()
    bench_learning.per_frame_rewards(cfg.rewards)
    for name, (weight, std) in bench_learning.PER_FRAME_TERMS.items():
        assert cfg.rewards[name].func is rewards.target_pos_frame
        assert cfg.rewards[name].weight == weight and cfg.rewards[name].params == {"std": std}
    # the declaration survives a checkpoint
    back = EnvConfig.from_dict(cfg.to_dict())
    assert back.rewards["target_pos_fine"].func is rewards.target_pos_frame


def test_target_shift_moves_the_goal_mean_along_the_horizontal_direction_of_travel(forehand):
    _, skill, _ = forehand
    before = np.array(skill.goal.offset_mean)
    bench_learning.shift_goal(skill, 20.0)
    moved = skill.goal.offset_mean - before
    assert np.linalg.norm(moved) == pytest.approx(0.2)
    assert moved[2] == 0.0
    d = np.array(skill.nominal.direction, dtype=float)
    d[2] = 0.0
    assert np.dot(moved, d) / (np.linalg.norm(moved) * np.linalg.norm(d)) == pytest.approx(1.0)
    # the targets training and evaluation draw are centred on the shifted point
    goals = skill.sample_goals(4000, np.random.default_rng(0))
    centre = goals.position.mean(axis=0) - skill.nominal.position
    assert np.allclose(centre, moved, atol=0.01)


def test_evaluation_reports_the_error_at_the_contact_time(forehand):
    """contact_error_m is the distance at the demonstrated contact time: never below the
    window's closest approach (the contact step lies in the window), the same for a 1-frame
    window; the summary's contact SR and mean follow from the outcomes."""
    robot, skill, motion = forehand
    for width in (None, 1):
        if width is not None:
            _with_window(skill, motion, width)
        env = TaskEnv(robot, [skill], [motion], _cfg())
        try:
            actions = env.num_actions

            def policy(obs: torch.Tensor, actions: int = actions) -> torch.Tensor:
                return torch.zeros(obs.shape[0], actions)

            tol = 0.1
            rep = evaluate(env, policy, [skill], EvalConfig(episodes=N, num_envs=N, seed=3,
                                                            tolerance_m=tol), wide=False)
        finally:
            env.close()
        outs = rep["skills"][0]["outcomes"]
        errs = [o["contact_error_m"] for o in outs]
        assert all(e is not None and math.isfinite(e) for e in errs)
        for o in outs:
            assert o["error_m"] <= o["contact_error_m"] + 1e-5
        assert rep["contact_error_mean_m"] == pytest.approx(float(np.mean(errs)))
        hits = [o["contact_error_m"] < tol and not o["fallen"] for o in outs]
        assert rep["contact_sr"] == pytest.approx(sum(hits) / len(outs))
        assert rep["skills"][0]["contact_sr"] == rep["contact_sr"]
        # the existing figures are still there
        assert {"sr", "target_error_mean_m", "target_error_p90_m", "fall_rate"} <= set(rep)
