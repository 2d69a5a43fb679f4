"""Terms as data: a reward, observation, termination or outcome is one function and one
declaration; declarations survive a checkpoint; the compile cache key follows every source
the step reaches.

Real MuJoCo on the bundled forehand (pinned pelvis, residual actions); about 10 s.
"""

from __future__ import annotations

import json
import shutil

import pytest
import torch

from skills.env.compiled import source_key, step_modules, step_roots
from skills.env.config import (
    EnvConfig,
    RandomizationConfig,
    apply_reward_overrides,
    reward_setting_names,
)
from skills.env.task import TaskEnv
from skills.env.terms import (
    ObservationTermCfg,
    OutcomeTermCfg,
    RewardTermCfg,
    TerminationTermCfg,
    resolve,
    term,
)
from skills.examples.library import get_example
from skills.robots import get_robot

NO_RANDOM = RandomizationConfig(push_vel=0.0, com_offset=0.0, encoder_bias=0.0,
                                foot_friction=(1.0, 1.0))


# --- terms a contributor adds: one function each ---------------------------------------------


@term
def link_height(ctx, height: float, std: float):  # noqa: ANN001, ANN201 - a term as in README
    """exp(-(z - height)^2 / std^2) of the interaction link."""
    return torch.exp(-((ctx["link_pos"][:, 2] - height) ** 2) / std**2)


@term
def link_height_obs(ctx):  # noqa: ANN001, ANN201
    """The first interaction site's height (world z), [N, 1]."""
    return ctx["site_pos"][:, 0, 2:3]


@term
def link_high(ctx, height: float):  # noqa: ANN001, ANN201
    """A success rule: the link above ``height`` at the motion's end, without a fall."""
    return (ctx["link_pos"][:, 2] > height) & ~ctx["bad"]


@term
def link_below(ctx, height: float):  # noqa: ANN001, ANN201
    return ctx["link_pos"][:, 2] < height


@term
def link_top(ctx):  # noqa: ANN001, ANN201
    return ctx["link_pos"][:, 2]


def not_a_term(ctx):  # noqa: ANN001, ANN201
    return ctx["link_pos"][:, 2]


@pytest.fixture(scope="module")
def forehand():
    ex = get_example("example-forehand")
    motion = ex.motion()
    return get_robot(ex.robot), ex.skill(motion), motion


def _cfg(**kw) -> EnvConfig:  # noqa: ANN003
    return EnvConfig(num_envs=4, root="fixed", action_mode="residual", seed=0,
                     randomization=NO_RANDOM, nthread=1, **kw)


def test_an_added_reward_term_is_paid_logged_and_overridable(forehand):
    robot, skill, motion = forehand
    cfg = _cfg()
    cfg.rewards["link_height"] = RewardTermCfg(link_height, {"height": 1.2, "std": 0.2},
                                               weight=0.5)
    # the train config's flat overrides reach it by name, unknown names are refused
    assert {"link_height_weight", "link_height_height", "link_height_std"} <= set(
        reward_setting_names(cfg.rewards))
    apply_reward_overrides(cfg.rewards, {"link_height_weight": 2.0})
    with pytest.raises(ValueError, match="link_height_weight"):
        apply_reward_overrides(cfg.rewards, {"link_hieght_weight": 1.0})
    env = TaskEnv(robot, [skill], [motion], cfg)
    try:
        assert env.reward_names[-1] == "link_height"
        for _ in range(5):
            _, reward, _, _ = env.step(torch.zeros(4, env.num_actions))
            z = env.link_state()[0][:, 2]
            expected = torch.exp(-((z - 1.2) ** 2) / 0.04)
            assert torch.allclose(env.term_values["link_height"], expected, atol=1e-5)
            # the reward is the declared weights times the terms, per second of policy step
            weights = torch.tensor([t.weight for t in cfg.rewards.values()]) * env.step_dt
            total = (torch.stack(list(env.term_values.values())) * weights[:, None]).sum(0)
            assert torch.allclose(reward, total, atol=1e-5)
        assert env.reward_weights[-1] == pytest.approx(2.0 * env.step_dt)
    finally:
        env.close()


def test_added_observation_termination_and_outcome_terms(forehand):
    robot, skill, motion = forehand
    cfg = _cfg()
    cfg.observations["actor"]["link_height"] = ObservationTermCfg(link_height_obs)
    # a termination that no pinned-pelvis motion can escape, and its outcome
    cfg.terminations.terms["link_below"] = TerminationTermCfg(link_below, {"height": 10.0})
    cfg.outcomes["link_top"] = OutcomeTermCfg(link_top)
    cfg.outcomes["link_high"] = OutcomeTermCfg(link_high, {"height": -1.0}, kind="bool")
    env = TaskEnv(robot, [skill], [motion], cfg)
    try:
        layout = env.observation_layout()
        assert layout["actor"][-1] == ("link_height", 1)
        assert [n for n, _ in layout["critic"]] == list(EnvConfig().observations["critic"])
        obs = env.get_observations()
        assert obs["actor"].shape[1] == sum(w for _, w in layout["actor"])
        assert torch.allclose(obs["actor"][:, -1], env.site_pos[:, 0, 2], atol=1e-6)
        _, _, dones, _ = env.step(torch.zeros(4, env.num_actions))
        assert bool(dones.all()), "the declared termination ends every episode"
        done = env.pop_completed()
        assert done is not None and bool(done["fallen"].all())
        assert done["link_top"].shape == (4,) and torch.all(done["link_top"] < 10.0)
        # the link is above -1 m, but a motion that fell does not succeed
        assert done["link_high"].dtype == torch.bool and not bool(done["link_high"].any())
    finally:
        env.close()
    # in a floating-only declaration it does not apply to a pinned pelvis
    cfg.terminations.terms["link_below"].roots = ("floating",)
    env = TaskEnv(robot, [skill], [motion], cfg)
    try:
        _, _, dones, _ = env.step(torch.zeros(4, env.num_actions))
        assert not bool(dones.any())
    finally:
        env.close()


def test_declarations_round_trip_through_a_checkpoint_and_refuse_unmarked_functions():
    cfg = EnvConfig()
    cfg.rewards["link_height"] = RewardTermCfg(link_height, {"height": 1.0, "std": 0.1}, 0.3)
    cfg.outcomes["link_top"] = OutcomeTermCfg(link_top)
    d = json.loads(json.dumps(cfg.to_dict()))  # plain data
    assert d["rewards"]["link_height"]["func"] == f"{__name__}:link_height"
    back = EnvConfig.from_dict(d)
    assert back.rewards["link_height"].func is link_height
    assert back.rewards["link_height"].weight == 0.3
    assert json.loads(json.dumps(back.to_dict())) == d
    d["rewards"]["link_height"]["func"] = f"{__name__}:not_a_term"
    with pytest.raises(ValueError, match="not declared as an env term"):
        EnvConfig.from_dict(d)
    d["rewards"]["link_height"]["func"] = "os:system"
    with pytest.raises(ValueError, match="not declared as an env term"):
        EnvConfig.from_dict(d)
    with pytest.raises(ValueError, match="module:name"):
        resolve("no_colon")


def test_the_velocity_lead_is_on_for_new_configs_and_off_for_earlier_checkpoints():
    """A checkpoint trained before the lead existed replays the servos it was trained with."""
    assert EnvConfig().velocity_feedforward is True
    d = json.loads(json.dumps(EnvConfig(velocity_feedforward=True).to_dict()))
    assert EnvConfig.from_dict(d).velocity_feedforward is True
    del d["velocity_feedforward"]
    assert EnvConfig.from_dict(d).velocity_feedforward is False


def test_the_flat_reward_config_of_earlier_checkpoints_lands_in_the_terms():
    old = EnvConfig().to_dict()
    old["rewards"] = {"target_pos_weight": 40.0, "body_pos_std": 0.25,
                      "soft_joint_limit": 0.9}
    old["terminations"] = {"anchor_height": 0.3, "anchor_ori": 0.8,
                           "end_effector_height": 0.25, "episode_s": 8.0}
    old["commands"] = {**old["commands"], "success_tol": 0.05}
    del old["observations"], old["outcomes"]
    cfg = EnvConfig.from_dict(old)
    assert cfg.rewards["target_pos"].weight == 40.0
    assert cfg.rewards["body_pos"].params["std"] == 0.25
    assert cfg.rewards["joint_limit"].params["soft"] == 0.9
    assert cfg.terminations.terms["anchor_height"].params["threshold"] == 0.3
    assert cfg.terminations.episode_s == 8.0
    assert cfg.outcomes["success"].params["tol"] == 0.05


def test_the_compile_cache_key_follows_every_source_the_step_reaches(forehand, tmp_path):
    import skills

    robot, skill, motion = forehand
    cfg = _cfg()
    cfg.rewards["link_height"] = RewardTermCfg(link_height, {"height": 1.2, "std": 0.2})
    env = TaskEnv(robot, [skill], [motion], cfg)
    try:
        roots = step_roots(env._consts)
    finally:
        env.close()
    modules = step_modules(roots)
    # the whole env package, what it imports (skill, goals, ...) and the test's own term
    assert {"skills.env.rewards", "skills.env.kernels", "skills.env.schema", "skills.skill",
            __name__} <= set(modules)
    installed = source_key(modules, hashed=False)
    src = tmp_path / "src"
    shutil.copytree(next(iter(skills.__path__)), src / "skills")
    shutil.copytree(modules[__name__].parent, src / "tests")
    assert source_key(step_modules(roots, root=src), hashed=False) == installed
    # a term's source changed in the copy: a different key
    rewards = src / "skills" / "env" / "rewards.py"
    rewards.write_text(rewards.read_text().replace("return kernel(sq_error(ctx[\"anchor_pos\"]",
                                                   "return 0.5 * kernel(sq_error(ctx[\"anchor"
                                                   "_pos\"]"))
    edited = source_key(step_modules(roots, root=src), hashed=False)
    assert edited != installed
    # so does a helper module a term reaches (skills.env.math), and a term outside skills/
    math_py = src / "skills" / "env" / "math.py"
    math_py.write_text(math_py.read_text() + "\n# edited\n")
    helper = source_key(step_modules(roots, root=src), hashed=False)
    assert helper not in (installed, edited)
    mine = src / "tests" / "test_env_terms.py"
    mine.write_text(mine.read_text() + "\n# edited\n")
    assert source_key(step_modules(roots, root=src), hashed=False) not in (installed, edited,
                                                                           helper)


@term
def reads_a_missing_key(ctx):  # noqa: ANN001, ANN201
    return ctx["ball_pos"][:, 2]


@term
def one_value_for_all(ctx):  # noqa: ANN001, ANN201
    return ctx["link_pos"][:, 2].sum()


def test_a_bad_declaration_fails_when_the_env_is_built_and_names_the_term(forehand):
    robot, skill, motion = forehand
    for table, cfg_term, message in (
            ("rewards", RewardTermCfg(reads_a_missing_key), "reward term 'bad'.*'ball_pos'"),
            ("rewards", RewardTermCfg(one_value_for_all), "reward term 'bad'.*one value per"),
            ("rewards", RewardTermCfg(link_height, {"height": 1.0}), "reward term 'bad'.*std"),
            ("outcomes", OutcomeTermCfg(reads_a_missing_key), "outcome term 'bad'")):
        cfg = _cfg()
        getattr(cfg, table)["bad"] = cfg_term
        with pytest.raises(ValueError, match=message):
            TaskEnv(robot, [skill], [motion], cfg).close()
