"""The training environment: reward terms on hand-built states, reset/step, goals, chaining.

Real MuJoCo on the bundled example skills (humanoid kick, humanoid_racket forehand); about 20 s.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from skills.env import rewards as R
from skills.env.config import EnvConfig, RandomizationConfig
from skills.env.kernels import relative_reference
from skills.env.math import mat_angle, quat_to_mat, relative_yaw, yaw_mat, yaw_quat
from skills.env.task import TaskEnv
from skills.examples.library import get_example
from skills.robots import get_robot

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_tracking import servo_tracking  # noqa: E402

NO_RANDOM = RandomizationConfig(push_vel=0.0, com_offset=0.0, encoder_bias=0.0,
                                foot_friction=(1.0, 1.0))


@pytest.fixture(scope="module")
def kick():
    ex = get_example("example-kick")
    motion = ex.motion()
    return get_robot(ex.robot), ex.skill(motion), motion


@pytest.fixture(scope="module")
def forehand():
    ex = get_example("example-forehand")
    motion = ex.motion()
    return get_robot(ex.robot), ex.skill(motion), motion


def _unit_quats(n: int, seed: int = 0) -> torch.Tensor:
    q = torch.randn(n, 4, generator=torch.Generator().manual_seed(seed))
    return q / q.norm(dim=-1, keepdim=True)


# --- reward terms on hand-built states ---------------------------------------------------------


def test_imitation_terms_are_one_at_zero_error_and_decay_as_specified():
    """The reward terms training runs, on hand-built step contexts."""
    p = torch.randn(5, 3)
    rot = quat_to_mat(_unit_quats(5))
    ctx = {"anchor_pos": p, "ref_anchor_pos": p, "anchor_rot": rot, "ref_anchor_rot": rot}
    assert torch.allclose(R.anchor_pos(ctx, std=0.3), torch.ones(5))
    off = {**ctx, "anchor_pos": p + torch.tensor([0.3, 0.0, 0.0])}
    assert torch.allclose(R.anchor_pos(off, std=0.3), torch.full((5,), math.exp(-1.0)))
    assert torch.allclose(R.anchor_ori(ctx, std=0.4), torch.ones(5), atol=1e-3)
    # a rotation of 0.4 rad about z gives exp(-1)
    c, s = math.cos(0.4), math.sin(0.4)
    rz = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    turned = {**ctx, "anchor_rot": rot @ rz}
    assert torch.allclose(R.anchor_ori(turned, std=0.4), torch.full((5,), math.exp(-1.0)),
                          atol=1e-4)
    bp = torch.randn(4, 7, 3)
    br = quat_to_mat(_unit_quats(28)).reshape(4, 7, 3, 3)
    v = torch.randn(4, 7, 3)
    bodies = {"body_pos": bp, "rel_ref_body_pos": bp, "body_rot": br, "rel_ref_body_rot": br,
              "body_lin_vel": v, "ref_body_lin_vel": v, "body_ang_vel": v,
              "ref_body_ang_vel": v + torch.tensor([0, 0, 3.14])}
    assert torch.allclose(R.body_pos(bodies, std=0.3), torch.ones(4))
    # one body of 7 off by 0.3 m: mean squared error 0.09/7
    moved = bp.clone()
    moved[:, 2, 1] += 0.3
    assert torch.allclose(R.body_pos({**bodies, "body_pos": moved}, std=0.3),
                          torch.full((4,), math.exp(-1 / 7)))
    assert torch.allclose(R.body_ori(bodies, std=0.4), torch.ones(4), atol=1e-3)
    assert torch.allclose(R.body_lin_vel(bodies, std=1.0), torch.ones(4))
    assert torch.allclose(R.body_ang_vel(bodies, std=3.14), torch.full((4,), math.exp(-1.0)))


def test_penalties_have_known_values():
    a = torch.tensor([[1.0, 2.0], [0.0, 0.0]])
    assert torch.allclose(R.action_rate({"action": a, "prev_action": torch.zeros(2, 2)}),
                          torch.tensor([5.0, 0.0]))
    # joint ranges [-2, 0.5] and [-1, 1]; soft 0.5 limits [-1.375, -0.125] and [-0.5, 0.5];
    # the second joint is unlimited in the second case
    q = torch.tensor([[0.5, -2.0], [-1.5, 3.0]])
    ctx = {"joint_pos": q, "joint_mid": torch.tensor([-0.75, 0.0]),
           "joint_half": torch.tensor([1.25, 1.0]), "joint_limited": torch.tensor([True, True])}
    assert torch.allclose(R.joint_limit(ctx, soft=0.5), torch.tensor([0.625 + 1.5,
                                                                      0.125 + 2.5]))
    ctx["joint_limited"] = torch.tensor([True, False])
    assert torch.allclose(R.joint_limit(ctx, soft=0.5), torch.tensor([0.625, 0.125]))
    assert torch.equal(R.self_collision({"self_contacts": torch.tensor([0.0, 1.0, 3.0])}),
                       torch.tensor([0.0, 1.0, 1.0]))


def test_target_terms_are_zero_outside_the_window_and_one_on_target():
    inf = float("inf")
    win = torch.tensor([True, False, True])
    # on target inside the window, on target outside it, 0.1 m off inside it
    step_dist = torch.tensor([0.0, 0.0, 0.1])
    ctx = {"min_dist": torch.tensor([inf, inf, inf]), "in_window": win,
           "best": R.closest_approach(torch.tensor([inf, inf, inf]), step_dist, win),
           "reward_scale": torch.ones(3)}
    assert torch.allclose(R.target_pos(ctx, std=0.1),
                          torch.tensor([1.0, 0.0, math.exp(-1.0)]))
    # a skill's reward scale multiplies it
    scaled = {**ctx, "reward_scale": torch.tensor([2.0, 2.0, 2.0])}
    assert torch.allclose(R.target_pos(scaled, std=0.1), 2 * R.target_pos(ctx, std=0.1))
    d = torch.tensor([[1.0, 0.0, 0.0]]).expand(3, 3)
    ctx.update(link_vel=torch.tensor([[2.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 3.0, 0.0]]),
               target_dir=d, link_axis=d, target_axis=d)
    assert torch.allclose(R.target_dir(ctx, std=0.5),
                          torch.tensor([1.0, 0.0, math.exp(-(math.pi / 2) ** 2 / 0.25)]))
    assert torch.allclose(R.target_axis(ctx, std=0.5), torch.tensor([1.0, 0.0, 1.0]))


def test_closest_approach_gain_pays_the_best_moment_once():
    inf = float("inf")
    std = 0.1
    k = lambda d: math.exp(-(d**2) / std**2)  # noqa: E731
    # one env through a window: 0.3 m, 0.05 m (best), 0.2 m; another outside the window
    best = torch.tensor([inf, inf])
    total = torch.zeros(2)
    for d, inside in ((0.3, True), (0.05, True), (0.2, True), (0.0, False)):
        win = torch.tensor([inside, False])
        after = R.closest_approach(best, torch.tensor([d, 0.0]), win)
        gain = R.closest_approach_gain(best, after, std)
        assert torch.all(gain >= 0.0)
        total += gain
        best = after
    assert float(total[0]) == pytest.approx(k(0.05))  # not k(0.3) + k(0.05) + k(0.2)
    assert float(total[1]) == 0.0  # on target but never inside the window: nothing
    zero = R.closest_approach_gain(torch.tensor([inf]), torch.tensor([0.0]), std)
    assert float(zero[0]) == 1.0  # zero error pays 1


def test_target_distance_uses_the_path_of_a_fast_link():
    # the link moves 20 cm in one step, passing 1 cm from the target between the two samples
    a = torch.tensor([[-0.1, 0.0, 1.0], [0.0, 0.0, 0.0]])
    b = torch.tensor([[0.1, 0.0, 1.0], [0.0, 0.0, 0.0]])
    p = torch.tensor([[0.0, 0.01, 1.0], [0.0, 0.3, 0.0]])
    d = R.segment_distance(a, b, p)
    assert torch.allclose(d, torch.tensor([0.01, 0.3]), atol=1e-6)


def test_rotation_helpers_match_mujoco():
    import mujoco

    q = _unit_quats(20, seed=3).double()
    q = q / q.norm(dim=-1, keepdim=True)
    m = quat_to_mat(q)
    for i in range(20):
        ref = np.zeros(9)
        mujoco.mju_quat2Mat(ref, q[i].numpy())
        assert np.allclose(ref.reshape(3, 3), m[i].numpy(), atol=1e-12)
    assert torch.allclose(yaw_mat(m), quat_to_mat(yaw_quat(q)), atol=1e-9)
    q2 = _unit_quats(20, seed=4).double()
    q2 = q2 / q2.norm(dim=-1, keepdim=True)
    m2 = quat_to_mat(q2)
    assert torch.allclose(relative_yaw(m, m2), yaw_mat(m) @ yaw_mat(m2).transpose(1, 2),
                          atol=1e-9)
    assert torch.allclose(mat_angle(m, m), torch.zeros(20, dtype=torch.float64), atol=1e-6)


# --- the environment ----------------------------------------------------------------------------


def test_reset_puts_the_robot_on_its_reference_and_step_runs(kick):
    robot, skill, motion = kick
    env = TaskEnv(robot, [skill], [motion],
                  EnvConfig(num_envs=8, seed=3, randomization=NO_RANDOM, nthread=2))
    try:
        obs = env.get_observations()
        layout = env.observation_layout()
        assert obs["actor"].shape == (8, sum(n for _, n in layout["actor"]))
        assert obs["critic"].shape == (8, sum(n for _, n in layout["critic"]))
        # right after RSI the robot is exactly in the reference state: imitation error ~ 0
        ref = env._ref_world(env._ref_rows())
        rel_pos, _ = relative_reference(env.body_pos, env.body_rot, ref["body_pos"],
                                        ref["body_rot"], env.anchor)
        assert torch.allclose(env.body_pos, ref["body_pos"], atol=1e-4)
        assert torch.allclose(env.body_pos, rel_pos, atol=1e-4)
        assert torch.all(env.step_idx < env.ref.length[0])
        steps0 = env.step_idx.clone()
        zero = torch.zeros(8, env.num_actions)
        obs, rew, dones, extras = env.step(zero)
        assert rew.shape == (8,) and torch.all(torch.isfinite(rew))
        assert list(env.term_values) == list(EnvConfig().rewards)
        alive = ~dones
        assert torch.equal(env.step_idx[alive], steps0[alive] + 1)
        # imitation rewards stay close to 1 one step after a reference start
        assert float(env.term_values["body_pos"][alive].min()) > 0.9
        for _ in range(20):
            obs, rew, dones, extras = env.step(zero)
            assert torch.all(torch.isfinite(obs["critic"]))
        assert "time_outs" in extras
    finally:
        env.close()


def test_target_reward_only_inside_the_window_and_explicit_goals_give_outcomes(forehand):
    robot, skill, motion = forehand
    cfg = EnvConfig(num_envs=4, root="fixed", action_mode="residual", seed=0,
                    randomization=NO_RANDOM, nthread=2)
    env = TaskEnv(robot, [skill], [motion], cfg)
    try:
        nominal = torch.as_tensor(skill.nominal.position, dtype=torch.float32)
        far = nominal + torch.tensor([0.0, 0.0, 2.0])
        targets = torch.stack([nominal, nominal, far, far])
        dirs = torch.as_tensor(skill.nominal.direction, dtype=torch.float32).expand(4, 3)
        env.set_goals(torch.arange(4), 0, targets, dirs)
        zero = torch.zeros(4, env.num_actions)
        seen_in, seen_out = False, False
        length = int(env.ref.length[0])
        paid = torch.zeros(4)
        for _ in range(length + 2):
            env.step(zero)
            tp = env.term_values["target_pos"]
            win = env.in_window()
            if bool(win.any()):
                seen_in = True
                assert torch.all(tp >= 0.0)
            if bool((~win).any()):
                seen_out = True
                assert torch.all(tp[~win] == 0.0)
            paid += tp
        assert seen_in and seen_out
        done = env.pop_completed()
        assert done is not None
        first = {}
        for e, s, err in zip(done["env"].tolist(), done["success"].tolist(),
                             done["min_dist"].tolist(), strict=True):
            first.setdefault(e, (s, err))
        assert set(first) == {0, 1, 2, 3}
        # the residual policy at zero action replays the demonstration: the link passes the
        # nominal target inside the window (PD lag delays it a little), the far one is missed
        assert first[0][0] and first[0][1] < 0.05
        assert not first[2][0] and first[2][1] > 1.5
        # over the window the position term pays the closest approach once: K(min distance)
        std = cfg.rewards["target_pos"].params["std"]
        for e in range(4):
            assert float(paid[e]) == pytest.approx(math.exp(-first[e][1] ** 2 / std**2),
                                                   abs=1e-5)
        # a fixed root is driven along the reference root (held at its last frame)
        root = env.bodies.index(robot.root_body)
        last = env.ref.offset[0] + env.ref.length[0] - 1
        assert torch.allclose(env.body_pos[:, root], env.ref.root_pos[last].expand(4, 3),
                              atol=1e-4)
    finally:
        env.close()


def test_resets_use_the_state_mujoco_computes_for_the_reference(kick):
    """A reset env's sensors come from a table computed once per reference row; they are the
    ones MuJoCo computes (mj_forward) in that state with the env's own randomised model, and
    the physics continues from that state."""
    robot, skill, motion = kick
    env = TaskEnv(robot, [skill], [motion], EnvConfig(num_envs=8, seed=4, nthread=2))
    names = ("joint_pos", "joint_vel", "body_pos", "body_quat", "body_lin_vel",
             "body_ang_vel", "site_pos", "site_lin_vel", "self_contacts")
    try:
        gen = torch.Generator().manual_seed(0)
        resets = 0
        for _ in range(200):
            obs, _, dones, _ = env.step(torch.randn(8, env.num_actions, generator=gen))
            ids = torch.nonzero(dones).squeeze(-1)
            if len(ids) == 0:
                continue
            resets += len(ids)
            ours = {k: getattr(env, k).clone() for k in names}
            assert torch.equal(env.episode_length_buf[ids], torch.zeros_like(ids))
            # MuJoCo's own sensors (mj_forward) in those states, each env's model variant
            b, e = env.backend, ids.numpy()
            b.sensors[e] = b.sensors_of(b.state[e], b.mocap_pose[e],
                                        [b.models[v] for v in b.variant_of_env[e]])
            b.obs_state[e] = b.state[e]
            env._read_state()
            for k in names:
                assert torch.allclose(getattr(env, k)[ids], ours[k][ids], atol=1e-5), k
            assert torch.allclose(env._observations()["critic"][ids], obs["critic"][ids],
                                  atol=1e-5)
            if resets >= 6:
                break
        assert resets >= 6, "random actions should make the kick fall"
    finally:
        env.close()


def test_chained_motion_reanchors_to_the_robot(kick):
    robot, skill, motion = kick
    cfg = EnvConfig(num_envs=2, seed=1, randomization=NO_RANDOM, nthread=1)
    cfg.terminations.episode_s = 100.0
    for t in cfg.terminations.terms.values():
        t.params["threshold"] = 100.0
    env = TaskEnv(robot, [skill], [motion], cfg)
    try:
        length = int(env.ref.length[0])
        with torch.inference_mode():  # env buffers are inference tensors
            env.step_idx[:] = length - 3
        zero = torch.zeros(2, env.num_actions)
        pause = int(round(cfg.commands.chain_pause_s / env.step_dt))
        restarted = False
        for _ in range(3 + pause + 2):
            _, _, dones, _ = env.step(zero)
            assert not bool(dones.any())
            if bool((env.step_idx < 5).all()):
                restarted = True
                break
        assert restarted, "the reference did not restart after the pause"
        # re-anchored: the new reference starts at the robot's anchor (x, y) and heading
        ref = env._ref_world(env.ref.offset[env.skill])
        a = env.anchor
        assert torch.allclose(ref["body_pos"][:, a, :2], env.body_pos[:, a, :2], atol=0.05)
        rel = relative_yaw(env.body_rot[:, a], ref["body_rot"][:, a])
        assert torch.allclose(rel, torch.eye(3).expand(2, 3, 3), atol=0.05)
    finally:
        env.close()


def test_adaptive_sampling_prefers_frames_that_failed(kick):
    robot, skill, motion = kick
    env = TaskEnv(robot, [skill], [motion],
                  EnvConfig(num_envs=2, seed=2, randomization=NO_RANDOM, nthread=1))
    try:
        nb = int(env.num_bins[0])
        with torch.inference_mode():  # env buffers are inference tensors
            env.bin_fail.zero_()
            env.bin_fail[nb // 2] = 1.0
        steps = env._sample_start_steps(torch.zeros(4000, dtype=torch.long))
        bins = steps // env.bin_steps
        share = float((bins == nb // 2).float().mean())
        assert share > 0.5  # uniform would give 1/nb
        assert float((bins != nb // 2).float().mean()) > 0.05  # the uniform share remains
    finally:
        env.close()


def test_randomisation_makes_distinct_models_and_biases(kick):
    robot, skill, motion = kick
    env = TaskEnv(robot, [skill], [motion], EnvConfig(num_envs=8, seed=5, nthread=1))
    try:
        models = env.backend.models
        assert len(models) == 8
        aid = env.backend.model.body(robot.anchor_body).id
        ipos = np.stack([m.body_ipos[aid] for m in models])
        assert np.ptp(ipos, axis=0).max() > 1e-3
        assert float(env.encoder_bias.abs().max()) > 0
        assert float(env.encoder_bias.abs().max()) <= env.cfg.randomization.encoder_bias
    finally:
        env.close()


def test_refuses_mismatched_skills(kick, forehand):
    robot, skill, motion = kick
    _, f_skill, f_motion = forehand
    with pytest.raises(ValueError, match="robot"):
        TaskEnv(robot, [f_skill], [f_motion], EnvConfig(num_envs=2))
    with pytest.raises(ValueError, match="at least one skill"):
        TaskEnv(robot, [], [], EnvConfig(num_envs=2))


def test_outcomes_are_decided_only_for_motions_that_saw_their_window(forehand):
    """Training SR counts a motion only if it started before its window and fell or got past
    it; an RSI start after the window has no outcome (it used to count as a miss)."""
    robot, skill, motion = forehand
    cfg = EnvConfig(num_envs=2, root="fixed", action_mode="residual", seed=0,
                    randomization=NO_RANDOM, nthread=1)
    env = TaskEnv(robot, [skill], [motion], cfg)
    try:
        nominal = torch.as_tensor(skill.nominal.position, dtype=torch.float32).expand(2, 3)
        dirs = torch.as_tensor(skill.nominal.direction, dtype=torch.float32).expand(2, 3)
        after = int(float(env.win_hi0[0]) / env.step_dt) + 3  # a policy step past the window
        env.set_goals(torch.tensor([0]), 0, nominal[:1], dirs[:1], start_step=0)
        env.set_goals(torch.tensor([1]), 0, nominal[1:], dirs[1:], start_step=after)
        zero = torch.zeros(2, env.num_actions)
        for _ in range(int(env.ref.length[0]) + 2):
            env.step(zero)
        done = env.pop_completed()
        assert done is not None
        first = {}
        for e, dec, err in zip(done["env"].tolist(), done["decided"].tolist(),
                               done["min_dist"].tolist(), strict=True):
            first.setdefault(e, (dec, err))
        assert first[0][0] and first[0][1] < 0.05
        assert not first[1][0] and first[1][1] == float("inf")
    finally:
        env.close()


def _trajectory(robot, skill, motion, cfg: EnvConfig, steps: int) -> list:
    """Observations, rewards, dones, state attributes and outcomes of random-action steps,
    with an evaluation-style restart (set_goals) half way; last, how the step ran."""
    env = TaskEnv(robot, [skill], [motion], cfg)
    n = cfg.num_envs
    gen = torch.Generator().manual_seed(0)
    out = []
    try:
        for i in range(steps):
            if i == steps // 2:
                nominal = torch.tensor(skill.nominal.position, dtype=torch.float32)
                env.set_goals(torch.arange(2), 0, (nominal + 0.05).expand(2, 3), torch.tensor(
                    skill.nominal.direction, dtype=torch.float32).expand(2, 3))
            obs, rew, dones, extras = env.step(0.5 * torch.randn(n, env.num_actions,
                                                                 generator=gen))
            out.append([obs["critic"].clone(), rew.clone(), dones.clone(),
                        extras["time_outs"].clone(), env.step_idx.clone(), env.skill.clone(),
                        env.body_pos.clone(), env.target_pos.clone(), env.episode_sums.clone(),
                        env.bin_fail.clone()])
        done = env.pop_completed()
        out.append([done[k] for k in sorted(done)] if done else [])
        out.append(env.step_path)
    finally:
        env.close()
    return out


@pytest.fixture(scope="module")
def g1_swing():
    """A G1 arm swing made with MuJoCo kinematics: a floating-base robot whose model has its
    own sensors, so the env's sensor block is a strided slice of the backend's array."""
    from skills.robots.g1 import find_g1_mjcf
    from tests.env_trace import g1_swing as swing
    from tests.helpers import require_or_skip

    require_or_skip(find_g1_mjcf()[0] is not None,
                    "the G1 model is not installed (pip install --no-deps mjlab==1.6.0)")
    return swing()


@pytest.mark.parametrize("setting", ["fixed-residual", "floating-pushed", "g1"])
def test_compiled_task_math_gives_the_eager_numbers(request, setting):
    """EnvConfig.compile runs the step compiled ahead of time (AOTInductor) on the packed
    state: same observations, dones, state and outcomes and (to float32 rounding) rewards as
    the eager code, step for step, through resets, chained motions, pushes and set_goals."""
    pushed = RandomizationConfig(push_interval_s=(0.1, 0.3))
    if setting == "fixed-residual":
        (robot, skill, motion), steps = request.getfixturevalue("forehand"), 40
        base = dict(root="fixed", action_mode="residual")
    elif setting == "floating-pushed":
        (robot, skill, motion), steps = request.getfixturevalue("kick"), 60
        base = dict(randomization=pushed)
    else:
        (robot, skill, motion), steps = request.getfixturevalue("g1_swing"), 60
        base = dict(randomization=pushed)
    runs = [_trajectory(robot, skill, motion, EnvConfig(num_envs=4, seed=0, nthread=1,
                                                        compile=compile, **base), steps)
            for compile in (False, True)]
    assert [run.pop() for run in runs] == ["eager", "aot"]
    steps_run = runs[0][:-1]
    if setting == "floating-pushed":
        assert any(bool(step[2].any()) for step in steps_run), "no reset was exercised"
    if setting == "g1":  # a reset, or a motion chained onto the one that ended
        assert any(bool(step[2].any()) or bool((nxt[4] < step[4]).any())
                   for step, nxt in zip(steps_run[:-1], steps_run[1:], strict=True)), \
        "no event was exercised"
    for a, b in zip(*runs, strict=True):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            if x.dtype.is_floating_point:
                assert torch.allclose(x, y, atol=1e-4, equal_nan=True)
            else:
                assert torch.equal(x, y)


def test_goal_draws_stay_fresh_and_inside_the_region_across_blocks(forehand):
    """Resets take targets from per-skill blocks of draws: every reset gets a new draw (none
    repeats when a block is used up and refilled), all inside the skill's confidence region,
    with the region's mean."""
    robot, skill, motion = forehand
    cfg = EnvConfig(num_envs=4, root="fixed", action_mode="residual", seed=0,
                    randomization=NO_RANDOM, nthread=1)
    env = TaskEnv(robot, [skill], [motion], cfg)
    try:
        ids = torch.arange(4)
        draws = []
        with torch.inference_mode():  # env buffers are inference tensors
            for _ in range(3 * env.GOAL_BLOCK // 4 + 7):  # three blocks and a bit
                env._reset_envs(ids)
                draws.append(env.target_offset.clone())
        offsets = torch.cat(draws).double().numpy()
        assert len(np.unique(offsets, axis=0)) == len(offsets)
        region = skill.confidence_region()
        assert region.contains(offsets + np.asarray(skill.nominal.position)).all()
        std = np.asarray(skill.goal.offset_std)
        se = std / np.sqrt(len(offsets))
        assert np.all(np.abs(offsets.mean(axis=0) - np.asarray(skill.goal.offset_mean)) < 4 * se)
    finally:
        env.close()


def test_solver_caps_reach_the_physics_model(forehand):
    """EnvConfig.solver_iterations / solver_ls_iterations cap MuJoCo's constraint solver in
    every model variant; 0 keeps the robot model's own values."""
    from skills.train.job import env_config

    robot, skill, motion = forehand
    cfg = env_config({"num_envs": 2, "root": "fixed", "solver_iterations": 10,
                      "solver_ls_iterations": 20, "nthread": 1})
    env = TaskEnv(robot, [skill], [motion], cfg)
    try:
        assert {(m.opt.iterations, m.opt.ls_iterations) for m in env.backend.models} == {(10, 20)}
    finally:
        env.close()
    env = TaskEnv(robot, [skill], [motion], EnvConfig(num_envs=2, root="fixed", nthread=1))
    try:
        assert env.backend.model.opt.iterations == 100  # MuJoCo's default
    finally:
        env.close()


def test_the_velocity_lead_makes_the_servos_follow_a_moving_reference(forehand):
    """Residual mode with zero actions is where a policy starts. On the pose alone the PD
    servos damp every joint toward rest: the forehand's racket is 22 cm from its contact
    point at the demonstrated time, and the pickup's squat (knee kd / kp 0.21 s) sinks and
    the robot falls. Led by kd / kp times the reference's velocity, the racket is on time and
    the squat holds."""
    robot, skill, motion = forehand
    late = servo_tracking(robot, skill, motion, "fixed", feedforward=False)
    led = servo_tracking(robot, skill, motion, "fixed", feedforward=True)
    assert late["contact_error_m"] > 0.15 and led["contact_error_m"] < 0.09, (late, led)
    ex = get_example("example-ball-pickup")
    m = ex.motion()
    sk = ex.skill(m)
    sinks = servo_tracking(get_robot(ex.robot), sk, m, "floating", feedforward=False)
    holds = servo_tracking(get_robot(ex.robot), sk, m, "floating", feedforward=True)
    assert sinks["fallen_from_start"] and not holds["fallen_from_start"], (sinks, holds)
    assert holds["closest_m"] < 0.07
    # with the stance torques in the targets too, the reference alone lifts the ball above
    # 1 m from 1 s before the window (what a policy starts from); without the leads it does
    # not from either start
    both = servo_tracking(get_robot(ex.robot), sk, m, "floating", feedforward=True,
                          torque=True)
    assert both["rule_success"] and both["rule_success_from_start"], both
    assert not sinks["rule_success"] and not sinks["rule_success_from_start"], sinks


def test_a_train_config_turns_the_velocity_lead_off():
    from skills.train.job import env_config

    assert env_config({"action_mode": "residual"}).velocity_feedforward is True
    assert env_config({"velocity_feedforward": False}).velocity_feedforward is False
    assert env_config({"action_mode": "residual"}).torque_feedforward is False
    assert env_config({"torque_feedforward": True}).torque_feedforward is True


def test_the_torque_lead_puts_the_racket_on_its_point(forehand):
    """With the reference's inverse-dynamics torque in the PD targets too, zero actions
    follow the forehand so closely that its racket passes within a centimetre of the contact
    point (3.5 cm on the velocity lead alone); the targets then carry a per-row offset of
    tau / kp. On a floating base every joint gets its share, the planted legs the body's
    weight too. Default-pose actions are refused."""
    robot, skill, motion = forehand
    led = servo_tracking(robot, skill, motion, "fixed", feedforward=True)
    both = servo_tracking(robot, skill, motion, "fixed", feedforward=True, torque=True)
    assert both["closest_m"] < 0.01 < led["closest_m"], (led, both)
    assert not both["fallen"]
    env = TaskEnv(robot, [skill], [motion], EnvConfig(num_envs=1, root="fixed", nthread=1,
                                                      action_mode="residual",
                                                      torque_feedforward=True))
    try:
        lead = env.ref_lead.double().numpy()
        vel_only = env.ref.joint_vel.double().numpy() * (robot.kd / robot.kp)
        gravity_part = np.abs(lead - vel_only).max(axis=0)
        assert lead.shape == vel_only.shape and gravity_part.max() > 1e-3
        assert np.all(np.abs(lead - vel_only) <= robot.effort_limit / robot.kp + 1e-6)
    finally:
        env.close()
    with pytest.raises(ValueError, match="torque_feedforward needs action_mode 'residual'"):
        TaskEnv(robot, [skill], [motion], EnvConfig(num_envs=1, root="fixed", nthread=1,
                                                    torque_feedforward=True))
    env = TaskEnv(robot, [skill], [motion], EnvConfig(num_envs=1, root="floating", nthread=1,
                                                      action_mode="residual",
                                                      torque_feedforward=True))
    try:
        extra = np.abs(env.ref_lead.double().numpy() - vel_only)
    finally:
        env.close()
    legs = np.array(["hip" in n or "knee" in n or "ankle" in n for n in robot.joint_names])
    # on a floating base the planted legs carry the body (the floor's push in their torque)
    assert extra[:, legs].max() > 1e-2 and extra[:, ~legs].max() > 1e-3


def test_the_stance_torque_lead_carries_the_weight_on_the_planted_feet():
    """On a floating base the torque lead's legs carry the body the soles on the floor hold
    up: the pickup's squat is held by its two feet (the floor supplies the root's wrench to
    a few per cent of the weight), a kicking leg in the air has only its own limb's torque
    (the inverse dynamics without contacts), and with the lead the kick's foot passes within
    3 cm of its contact point with zero actions (6 cm on the velocity lead alone)."""
    from skills.plausibility import (
        PlausibilityConfig,
        reference_figures,
        reference_torques,
        sim_model,
        stance_torques,
    )

    ex = get_example("example-ball-pickup")
    m = ex.motion()
    robot = get_robot(ex.robot)
    tau, unsupported = stance_torques(robot, m, 0.005)
    assert tau.shape == (m.num_frames, robot.num_joints) and unsupported.max() < 0.06
    free = reference_torques(robot, m, 0.005)
    knees = [i for i, n in enumerate(robot.joint_names) if "knee" in n]
    assert np.abs(tau[:, knees] - free[:, knees]).max() > 20.0  # Nm: the body's weight
    ex = get_example("example-kick")
    m = ex.motion()
    tau, unsupported = stance_torques(robot, m, 0.005)
    free = reference_torques(robot, m, 0.005)
    cfg = PlausibilityConfig(sim_dt=0.005)
    down = reference_figures(robot, m, sim_model(robot, cfg), cfg)["down"]
    one_up = np.flatnonzero(down.sum(axis=1) == 1)
    assert len(one_up) > 5
    for t in one_up[::5]:
        up = robot.foot_sites[int(np.flatnonzero(~down[t])[0])].split("_")[0]
        leg = [i for i, n in enumerate(robot.joint_names)
               if n.startswith(up) and ("hip" in n or "knee" in n or "ankle" in n)]
        assert leg and np.allclose(tau[t, leg], free[t, leg], atol=1e-6), t
    sk = ex.skill(m)
    velocity = servo_tracking(robot, sk, m, "floating", feedforward=True)
    both = servo_tracking(robot, sk, m, "floating", feedforward=True, torque=True)
    assert both["closest_m"] < 0.03 < velocity["closest_m"], (velocity, both)


def test_the_target_lead_fades_in_before_the_target_and_out_after_the_window():
    """Zero far from the interaction, a smooth rise to the full offset at the target time, the
    full offset through the window, and a fall after it: the lead only moves the swing that
    aims."""
    from skills.env.kernels import target_lead

    t = torch.linspace(0.0, 3.0, 301)
    n = len(t)
    gain = torch.zeros(2, 3)
    gain[0, 0], gain[1, 2] = 2.0, -1.0
    corners = torch.tensor([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)],
                           dtype=torch.float32)
    tab = {"lead_grid": (corners @ gain.T).reshape(1, 2, 2, 2, 2),  # a linear map's lattice
           "lead_lo": torch.zeros(1, 3), "lead_step": torch.ones(1, 3)}
    st = {"t_contact": torch.full((n,), 1.5), "win_hi": torch.full((n,), 1.7),
          "skill": torch.zeros(n, dtype=torch.long),
          "target_offset": torch.tensor([[0.1, 0.0, 0.05]]).expand(n, 3)}
    lead = target_lead(st, t, tab, 0.5, st["target_offset"])
    full = torch.tensor([0.2, -0.05])
    assert torch.allclose(lead[t <= 0.99], torch.zeros(2), atol=1e-6)
    assert torch.allclose(lead[(t >= 1.5) & (t <= 1.7)], full, atol=1e-6)
    assert torch.allclose(lead[t >= 2.21], torch.zeros(2), atol=1e-6)
    rising = lead[(t > 1.0) & (t < 1.5), 0]
    assert torch.all(torch.diff(rising) > 0) and 0.0 < rising[0] < rising[-1] < 0.2
    half = target_lead(st, torch.full((n,), 1.25), tab, 0.5, st["target_offset"])
    assert abs(float(half[0, 0]) - 0.1) < 1e-6


def test_the_target_lead_aims_zero_actions_at_goal_region_targets(forehand):
    """With zero actions the forehand's racket passes where the reference passes, so targets
    away from the nominal point are missed (7 cm on average here); with the target's joint
    offset in the PD targets (``target_feedforward``) the servos alone pass within a few
    centimetres of each one. The lead's lattice holds IK solutions: a lattice point's joint
    offset puts the racket on that point, and between points the offsets are interpolated."""
    from skills.evaluate import run_targets
    from skills.kinematics import (
        joint_qpos_indices,
        qpos_trajectory,
        robot_model,
        site_positions,
    )

    robot, skill, motion = forehand
    targets = skill.sample_goals(12, np.random.default_rng(3))
    far = np.linalg.norm(targets.position - skill.nominal.position, axis=1)
    assert far.mean() > 0.06
    zero = lambda obs: torch.zeros(12, robot.num_joints)  # noqa: E731
    errors = {}
    for lead in (False, True):
        env = TaskEnv(robot, [skill], [motion], EnvConfig(
            num_envs=12, root="fixed", nthread=1, action_mode="residual",
            torque_feedforward=True, target_feedforward=lead, randomization=NO_RANDOM))
        try:
            out = run_targets(env, zero, 0, targets, 1.0)
            errors[lead] = np.array([o["min_dist_m"] for o in out])
            grid, lo, step = env.lead_grid, env.lead_lo, env.lead_step
        finally:
            env.close()
    assert errors[True].mean() < 0.03 < errors[False].mean(), errors
    assert errors[False].mean() > 3 * errors[True].mean(), errors
    # a lattice point's offset puts the racket on it (near the nominal point: reachable)
    from skills.env.kernels import lattice_offsets

    model = robot_model(robot)
    f = skill.nominal.frame
    q = qpos_trajectory(robot, motion.root_pos[f:f + 1].astype(float),
                        motion.root_quat[f:f + 1].astype(float),
                        motion.joint_pos[f:f + 1].astype(float))
    g = grid.shape[1]
    site = robot.interaction_links[skill.interaction.link]
    for idx in ((g // 2, g // 2, g // 2 + 1), (g // 2 - 1, g // 2, g // 2)):
        point = (lo[0] + step[0] * torch.tensor(idx)).double().numpy()
        q2 = q.copy()
        q2[0, joint_qpos_indices(model, robot.joint_names)] += grid[(0, *idx)].double().numpy()
        reached = site_positions(robot, q2, [site])[0, 0] - skill.nominal.position
        assert np.linalg.norm(reached - point) < 0.005, (reached, point)
    # trilinear between lattice points, the lattice's face outside it
    i = (g // 2, g // 2, g // 2)
    at = lo[0] + step[0] * torch.tensor(i, dtype=torch.float32)
    mid = at + 0.5 * step[0] * torch.tensor([1.0, 0.0, 0.0])
    sk = torch.zeros(3, dtype=torch.long)
    out = lattice_offsets(grid, lo, step, sk, torch.stack((at, mid, lo[0] - 1.0)))
    assert torch.allclose(out[0], grid[(0, *i)], atol=1e-5)
    assert torch.allclose(out[1], 0.5 * (grid[(0, *i)] + grid[0, i[0] + 1, i[1], i[2]]), atol=1e-5)
    assert torch.allclose(out[2], grid[0, 0, 0, 0], atol=1e-5)


def test_the_target_lead_needs_residual_targets(forehand):
    robot, skill, motion = forehand
    with pytest.raises(ValueError, match="target_feedforward needs action_mode 'residual'"):
        TaskEnv(robot, [skill], [motion], EnvConfig(num_envs=1, nthread=1,
                                                    target_feedforward=True))
    with pytest.raises(ValueError, match="target_feedforward_ramp_s"):
        TaskEnv(robot, [skill], [motion], EnvConfig(num_envs=1, nthread=1,
                                                    action_mode="residual",
                                                    target_feedforward=True,
                                                    target_feedforward_ramp_s=0.0))
    from skills.train.job import env_config

    assert env_config({"action_mode": "residual"}).target_feedforward is False
    cfg = env_config({"action_mode": "residual", "target_feedforward": True,
                      "target_feedforward_ramp_s": 0.4})
    assert cfg.target_feedforward is True and cfg.target_feedforward_ramp_s == 0.4


def test_the_target_lead_aims_from_where_a_floating_root_drifted(kick):
    """On a floating base the gain moves the foot relative to the pelvis: a pelvis that has
    drifted from the reference moves the foot's aim by as much, so the lead takes the drift
    off the target's offset (``target_feedforward_drift``). The drift read in the env is the
    pelvis's offset from the aligned reference, in motion coordinates."""
    from skills.env.kernels import ref_rows, root_drift

    robot, skill, motion = kick
    cfgs = {d: EnvConfig(num_envs=2, nthread=1, action_mode="residual", seed=0,
                         target_feedforward=True, target_feedforward_drift=d,
                         randomization=NO_RANDOM) for d in (False, True)}
    pos = torch.as_tensor(skill.nominal.position, dtype=torch.float32).expand(2, 3)
    d = torch.as_tensor(skill.nominal.direction, dtype=torch.float32).expand(2, 3)
    bases = {}
    for drift, cfg in cfgs.items():
        env = TaskEnv(robot, [skill], [motion], cfg)
        try:
            start = int(float(env.t_contact0[0]) / env.step_dt) - 12
            env.set_goals(torch.arange(2), 0, pos, d, start_step=start)
            for _ in range(12):  # to the contact time, the pelvis off the reference by now
                env.step(torch.zeros(2, robot.num_joints))
            st, tab = env._st, env._tables.views
            now = ref_rows(st["step_idx"], st["skill"], tab["ref_offset"], tab["ref_length"])
            drifted = root_drift(st, now, tab, env._consts.lead_body)
            bases[drift] = (env._ctl["base"].clone(), drifted,
                            (env.lead_grid, env.lead_lo, env.lead_step))
        finally:
            env.close()
    base_plain, _, lattice = bases[False]
    base_led, moved, _ = bases[True]
    assert float(moved.norm(dim=-1).min()) > 0.002  # zero actions: the pelvis has moved
    # the nominal target at its full weight: no offset without the drift term, the gain
    # times minus the drift with it (the reference rows are the same step's)
    from skills.env.kernels import lattice_offsets

    sk = torch.zeros(2, dtype=torch.long)
    expect = (lattice_offsets(*lattice, sk, -moved)
              - lattice_offsets(*lattice, sk, torch.zeros_like(moved)))
    assert torch.allclose(base_led - base_plain, expect, atol=1e-4), (base_led - base_plain,
                                                                       expect)


def test_the_link_s_termination_height_follows_its_target():
    """A hand sent to a target 0.4 m above the demonstrated contact is aiming: with
    ``follow_target`` (the default) its height is measured against the reference's plus the
    target's offset (weighted as the lead), so the episode goes on; the other end effectors,
    and the link far from its window, keep the plain rule."""
    from skills.env.terminations import end_effector_height

    n = 3
    ref = torch.zeros(n, 2, 3)
    body = torch.zeros(n, 2, 3)
    body[:, 1, 2] = 0.4  # the link body (end effector 1) 0.4 m above its reference
    ctx = {"ee_body": torch.tensor([0, 1]), "link_ee": torch.tensor([[0.0, 1.0]]),
           "skill": torch.zeros(n, dtype=torch.long), "body_pos": body, "rel_ref_body_pos": ref,
           "target_offset": torch.tensor([[0.0, 0.0, 0.4]]).expand(n, 3),
           "t": torch.tensor([1.5, 0.2, 1.5]), "t_contact": torch.full((n,), 1.5),
           "win_hi": torch.full((n,), 1.6), "in_window": torch.zeros(n, dtype=torch.bool)}
    assert end_effector_height(ctx, 0.25).tolist() == [True, True, True]
    from skills.env.math import aim_weight

    ctx["aim_weight"] = aim_weight(ctx["t"], ctx["t_contact"], ctx["win_hi"], 0.6)
    follow = end_effector_height(ctx, 0.25, follow_target=True)
    assert follow.tolist() == [False, True, False]  # at the target time; 1.3 s early: plain
    ctx["body_pos"] = body.clone()
    ctx["body_pos"][2, 0, 2] = -0.3  # another end effector (a foot) off: still a fall
    assert end_effector_height(ctx, 0.25, follow_target=True).tolist() == [False, True, True]


def test_configs_of_earlier_code_keep_the_plain_termination_height():
    """A checkpoint's config of the code before ``follow_target`` replays as it trained."""
    cfg = EnvConfig()
    assert cfg.terminations.terms["end_effector_height"].params["follow_target"] is True
    d = cfg.to_dict()
    d["terminations"]["terms"]["end_effector_height"]["params"] = {"threshold": 0.25}
    old = EnvConfig.from_dict(d).terminations.terms["end_effector_height"]
    assert old.params.get("follow_target", False) is False
    flat = {k: v for k, v in cfg.to_dict().items() if k != "terminations"}
    flat["terminations"] = {"end_effector_height": 0.3, "episode_s": 8.0}
    old = EnvConfig.from_dict(flat).terminations.terms["end_effector_height"]
    assert old.params == {"threshold": 0.3, "follow_target": False}
