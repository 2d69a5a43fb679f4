"""One train job on several ranks (skills.train.distributed), world size 2 on the CPU path.

Real rank processes, a real gloo process group and rsl-rl-lib's own multi-GPU PPO (parameter
broadcast, gradient and normaliser all-reduce) on the real environment: after every
iteration both ranks hold identical actors, metrics and checkpoints come from rank 0 only, a
checkpoint of the distributed run loads and evaluates like a single-process run's, and a
rank killed mid-run fails the run with that rank's error.
"""

from __future__ import annotations

import os
import signal
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from skills.evaluate import EvalConfig, evaluate, policy_env
from skills.examples.library import get_example
from skills.train.distributed import RankFailed, run_distributed
from skills.train.job import TB_DIR, run_training

CONFIG = {"robot": "humanoid_racket", "num_envs": 8, "seed": 5, "root": "fixed",
          "action_mode": "residual", "nthread": 1, "iterations": 2, "checkpoint_interval": 1,
          "gpus": 2, "ppo": {"num_steps_per_env": 8, "num_learning_epochs": 1,
                             "num_mini_batches": 2, "actor_hidden_dims": [32, 32],
                             "critic_hidden_dims": [32, 32]}}


@pytest.fixture(scope="module")
def library():
    ex = get_example("example-forehand")
    motion = ex.motion()
    return [replace(ex.skill(motion), id=101, motion_id=7)], [motion]


def _evaluate(path: Path, motions: list) -> dict:
    env, policy, skills = policy_env(path, lambda _id: motions[0], num_envs=4, nthread=1)
    try:
        return evaluate(env, policy, skills, EvalConfig(episodes=2, num_envs=4))
    finally:
        env.close()


def test_two_ranks_train_in_step_and_only_rank0_reports(library, tmp_path) -> None:
    skills, motions = library
    metrics: dict[int, list[dict]] = {}
    saved: list[tuple[Path, int]] = []

    def on_iteration(it: int, m: dict) -> bool:
        metrics.setdefault(it, []).append(m)
        return True

    def on_checkpoint(path: Path, it: int, m: dict) -> None:
        saved.append((path, it))

    work = tmp_path / "dist"
    result = run_distributed(skills, motions, CONFIG, work, on_iteration, on_checkpoint)
    assert result["iterations"] == 2 and result["stop_reason"] == "iterations"
    assert sorted(metrics) == [1, 2] and all(len(v) == 1 for v in metrics.values())
    for (m,) in metrics.values():  # the actors (weights and normalisers) are identical
        assert m["dist/world_size"] == 2.0
        assert m["dist/actor_param_spread"] == 0.0
    assert [it for _, it in saved] == [1, 2]
    assert sorted(p.name for p in work.glob("checkpoint_*.pt")) == [
        "checkpoint_000001.pt", "checkpoint_000002.pt"]
    assert len(list((work / TB_DIR).glob("events.out.tfevents.*"))) == 1  # rank 0's writer
    assert not list((work / ".ranks").glob("*.error.json"))
    first = torch.load(saved[0][0], weights_only=False)
    last = torch.load(saved[1][0], weights_only=False)
    assert any(not torch.equal(first["actor_state_dict"][k], v)
               for k, v in last["actor_state_dict"].items())  # it trained

    single = tmp_path / "single"
    single.mkdir()
    one = dict(CONFIG, gpus=1)
    run_training(skills, motions, one, single, lambda it, m: True, lambda p, it, m: None)
    ref = torch.load(single / "checkpoint_000002.pt", weights_only=False)
    assert set(ref) == set(last) and ref["env_config"] == last["env_config"]
    assert {k: v.shape for k, v in ref["actor_state_dict"].items()} == {
        k: v.shape for k, v in last["actor_state_dict"].items()}
    dist_rep = _evaluate(saved[1][0], motions)
    single_rep = _evaluate(single / "checkpoint_000002.pt", motions)
    assert set(dist_rep) == set(single_rep)
    assert [s["skill_id"] for s in dist_rep["skills"]] == [101]
    assert [s["skill_id"] for s in single_rep["skills"]] == [101]
    for rep in (dist_rep, single_rep):
        assert 0.0 <= rep["sr"] <= 1.0 and rep["episodes_per_skill"] == 2


def test_a_rank_that_dies_fails_the_run_with_its_error(library, tmp_path) -> None:
    skills, motions = library
    pids: list[int] = []

    def on_iteration(it: int, m: dict) -> bool:
        if it == 1:
            os.kill(pids[1], signal.SIGKILL)
        return True

    with pytest.raises(RankFailed) as err:
        run_distributed(skills, motions, dict(CONFIG, iterations=6), tmp_path, on_iteration,
                        lambda p, it, m: None, on_start=pids.extend)
    assert err.value.rank == 1
    assert str(err.value) == "rank 1: killed by signal SIGKILL"
    for pid in pids:  # no rank is left behind
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
