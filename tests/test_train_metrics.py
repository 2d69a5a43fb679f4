"""What the training metrics mean, on real PPO and the real environment.

``reward/<term>`` is the weighted contribution (the terms sum to ``reward/total``, the raw
means stay as ``term/<term>``); ``episode_return`` is the undiscounted return of the episodes
that ended; ``eval/*`` (skills.train.probe) is exactly what ``skills.evaluate`` gives on the
checkpoint saved at that iteration; bad probe settings are refused naming the field.
About 30 s on 2 cores.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from skills.env.config import EnvConfig
from skills.evaluate import EvalConfig, evaluate, policy_env
from skills.robots import get_robot
from skills.train.checkpoint import load_policy
from skills.train.config import PPOConfig
from skills.train.job import run_training
from skills.train.probe import deterministic_policy
from skills.train.runner import Trainer
from tests.helpers import example_library, problem
from tests.test_train_budget import forehand_skill

STEPS = 16
TINY = PPOConfig(num_steps_per_env=STEPS, num_learning_epochs=2, num_mini_batches=2,
                 actor_hidden_dims=[32, 32], critic_hidden_dims=[32, 32])
# the "quick CPU preview" preset of the Train panel, smaller networks, one physics thread
QUICK = {"robot": "humanoid_racket", "num_envs": 8, "seed": 3, "action_mode": "residual",
         "episode_s": 4.0, "nthread": 1, "iterations": 2, "checkpoint_interval": 1,
         "ppo": {"num_steps_per_env": STEPS, "num_learning_epochs": 2, "num_mini_batches": 2,
                 "actor_hidden_dims": [32, 32], "critic_hidden_dims": [32, 32]}}


@pytest.fixture(scope="module")
def library():
    return example_library("example-forehand", skill_id=21, motion_id=4)


@pytest.fixture(scope="module")
def fixed_run(library):
    """Four iterations on a pinned pelvis, episodes exactly two iterations long: nothing
    falls, every env times out on the last step of iterations 2 and 4."""
    skills, motions = library
    cfg = EnvConfig(num_envs=8, root="fixed", action_mode="residual", seed=4, nthread=1)
    cfg.terminations.episode_s = 2 * STEPS * cfg.step_dt
    trainer = Trainer(get_robot("humanoid_racket"), skills, motions, cfg, TINY)
    seen: list[dict[str, float]] = []
    try:
        trainer.train(4, lambda it, m: seen.append(m) is None)
        yield trainer, seen
    finally:
        trainer.close()


def test_weighted_terms_sum_to_the_total_reward(fixed_run) -> None:
    trainer, seen = fixed_run
    env = trainer.env
    weights = dict(zip(env.reward_names, env.reward_weights.tolist(), strict=True))
    assert weights["action_rate"] < 0 < weights["body_pos"]
    for m in seen:
        parts = [m[f"reward/{k}"] for k in env.reward_names]
        assert math.isclose(sum(parts), m["reward/total"], rel_tol=1e-4, abs_tol=1e-6), m
        for k, w in weights.items():  # weighted = weight * step_dt * raw mean
            assert math.isclose(m[f"reward/{k}"], w * m[f"term/{k}"], rel_tol=1e-4,
                                abs_tol=1e-7), k
        assert m["reward/action_rate"] <= 0.0 and m["term/action_rate"] >= 0.0


def test_episode_return_is_the_undiscounted_sum_over_the_episode(fixed_run) -> None:
    _, seen = fixed_run
    # no episode ended in iterations 1 and 3; every env's ended on the last step of 2 and 4,
    # so the mean return is the sum of the per-step mean rewards since the start
    assert "episode_return" not in seen[0] and "episode_return" not in seen[2]
    for a, b in ((0, 1), (2, 3)):
        expected = (seen[a]["reward/total"] + seen[b]["reward/total"]) * STEPS
        assert math.isclose(seen[b]["episode_return"], expected, rel_tol=1e-4, abs_tol=1e-5)
    assert seen[1]["episode_return"] != seen[3]["episode_return"]  # reset on done


def test_termination_shares_say_which_termination_ended_the_episodes(fixed_run) -> None:
    """Pinned, nothing is terminated (every episode times out); floating with the anchor's
    height allowed 0.1 mm off the reference, that termination ends every episode."""
    trainer, seen = fixed_run
    names = trainer.env.termination_names
    assert names and all(seen[1][f"termination/{k}"] == 0.0 for k in names)
    ex_skills, ex_motions = example_library("example-kick", skill_id=22, motion_id=5)
    cfg = EnvConfig(num_envs=8, root="floating", action_mode="residual", seed=5, nthread=1)
    cfg.terminations.terms["anchor_height"].params["threshold"] = 1e-4
    kick = Trainer(get_robot("humanoid"), ex_skills, ex_motions, cfg, TINY)
    try:
        m = kick.iterate()
        assert kick.env.termination_names == ["end_effector_height", "anchor_height",
                                              "anchor_ori"]
        assert m["termination/anchor_height"] == 1.0, m
        assert 0.0 <= m["termination/anchor_ori"] <= 1.0
    finally:
        kick.close()


def test_probe_actor_gives_the_checkpoint_policy_actions(fixed_run, tmp_path) -> None:
    trainer, _ = fixed_run
    path = trainer.save(tmp_path / "now.pt")
    policy, _ = load_policy(path)
    live = deterministic_policy(trainer.alg.get_policy())
    obs = trainer.env.get_observations()["actor"]
    assert torch.equal(live(obs), policy(obs))
    assert trainer.alg.get_policy().training  # the live actor stays in train mode


@pytest.fixture(scope="module")
def probed(library, tmp_path_factory):
    """``run_training`` with the probe at every checkpoint (a loose tolerance, so the
    untrained policy hits some targets and misses others)."""
    skills, motions = library
    work = tmp_path_factory.mktemp("probed")
    seen: dict[int, dict[str, float]] = {}
    saved: dict[int, tuple[Path, dict[str, float]]] = {}
    cfg = {**QUICK, "eval_episodes": 8, "success_tol": 0.5}
    run_training(skills, motions, cfg, work, lambda it, m: seen.__setitem__(it, dict(m)) is None,
                 lambda p, it, m: saved.__setitem__(it, (p, dict(m))))
    return seen, saved, motions


def test_probe_equals_evaluation_of_the_saved_checkpoint(probed) -> None:
    seen, saved, motions = probed
    assert sorted(seen) == sorted(saved) == [1, 2]
    for it in (1, 2):
        m = seen[it]
        assert saved[it][1]["eval/success_rate"] == m["eval/success_rate"]  # checkpoint metrics
        env, policy, skills = policy_env(saved[it][0], lambda _id: motions[0], num_envs=8,
                                         seed=0, nthread=1)
        try:
            rep = evaluate(env, policy, skills,
                           EvalConfig(episodes=8, num_envs=8, seed=0, tolerance_m=0.5),
                           wide=False)
        finally:
            env.close()
        assert m["eval/success_rate"] == rep["sr"]
        assert m["eval/fall_rate"] == rep["fall_rate"]
        assert m["eval/target_error_m"] == pytest.approx(rep["target_error_mean_m"], abs=1e-9)
        assert "eval/object_success_rate" not in m  # the forehand has no object rule
        assert m["eval/seconds"] > 0
    # some targets hit, some missed: the equality is not 0 == 0 or 1 == 1
    assert any(0.0 < seen[it]["eval/success_rate"] < 1.0 for it in (1, 2)), seen


def test_no_probe_with_zero_episodes_or_interval(library, tmp_path) -> None:
    skills, motions = library
    for n, off in enumerate(({"eval_episodes": 0}, {"eval_interval": 0})):
        seen: list[dict[str, float]] = []
        run_training(skills, motions, {**QUICK, "iterations": 1, **off}, tmp_path / str(n),
                     lambda it, m, seen=seen: seen.append(m) is None, lambda p, it, m: None)
        assert len(seen) == 1 and "reward/total" in seen[0]
        assert not [k for k in seen[0] if k.startswith("eval/")], off


def test_probe_interval_and_final_iteration(library, tmp_path) -> None:
    skills, motions = library
    seen: dict[int, dict[str, float]] = {}
    run_training(skills, motions, {**QUICK, "iterations": 3, "checkpoint_interval": 1,
                                   "eval_interval": 2, "eval_episodes": 2},
                 tmp_path, lambda it, m: seen.__setitem__(it, m) is None,
                 lambda p, it, m: None)
    assert [it for it in sorted(seen) if "eval/success_rate" in seen[it]] == [2, 3]


@pytest.mark.parametrize(("field", "value", "says"), [
    ("eval_interval", -1, "greater than or equal to 0"),
    ("eval_interval", 1.5, "integer"),
    ("eval_episodes", 257, "less than or equal to 256"),
    ("eval_episodes", -2, "greater than or equal to 0"),
    ("eval_episodes", "16", "integer"),
])
def test_bad_probe_settings_are_refused_naming_the_field(sqlite_server, field, value, says
                                                         ) -> None:  # type: ignore[no-untyped-def]
    sid = forehand_skill(sqlite_server, "metrics-forehand")
    with sqlite_server.client("coach") as c:
        r = c.post("jobs", json={"kind": "train", "skill_ids": [sid],
                                 "config": {**QUICK, field: value}})
    p = problem(r, 422)
    assert field in p["detail"] and says in p["detail"], p


def test_entropy_bonus_anneals_over_the_iterations_asked(library, tmp_path) -> None:
    """The bonus each update used: linear from entropy_coef to entropy_coef_final over the
    first entropy_anneal_iterations, then held (what a job's ``ppo`` settings ask for)."""
    skills, motions = library
    seen: dict[int, dict[str, float]] = {}
    ppo = {**QUICK["ppo"], "entropy_coef": 0.01, "entropy_coef_final": 0.0,
           "entropy_anneal_iterations": 2}
    run_training(skills, motions, {**QUICK, "iterations": 4, "eval_interval": 0, "ppo": ppo},
                 tmp_path, lambda it, m: seen.__setitem__(it, m) is None,
                 lambda p, it, m: None)
    assert [seen[it]["entropy_coef"] for it in sorted(seen)] == pytest.approx(
        [0.01, 0.005, 0.0, 0.0])
    run_training(skills, motions, {**QUICK, "iterations": 2, "eval_interval": 0},
                 tmp_path / "constant", lambda it, m: seen.__setitem__(it, m) is None,
                 lambda p, it, m: None)
    assert [seen[it]["entropy_coef"] for it in (1, 2)] == pytest.approx([0.005, 0.005])


@pytest.mark.parametrize(("field", "value", "says"), [
    ("entropy_coef_final", -0.1, "greater than or equal to 0"),
    ("entropy_coef_final", 2.0, "less than or equal to 1"),
    ("entropy_anneal_iterations", -5, "greater than or equal to 0"),
])
def test_bad_entropy_anneal_is_refused_naming_the_field(sqlite_server, field, value, says
                                                        ) -> None:  # type: ignore[no-untyped-def]
    sid = forehand_skill(sqlite_server, "anneal-forehand")
    with sqlite_server.client("coach") as c:
        r = c.post("jobs", json={"kind": "train", "skill_ids": [sid],
                                 "config": {**QUICK, "ppo": {**QUICK["ppo"], field: value}}})
    p = problem(r, 422)
    assert field in p["detail"] and says in p["detail"], p
