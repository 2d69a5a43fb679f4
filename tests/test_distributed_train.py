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
from pathlib import Path

import pytest
import torch

from skills.evaluate import EvalConfig, evaluate, policy_env
from skills.train.distributed import RankFailed, run_distributed
from skills.train.job import TB_DIR, run_training
from tests.helpers import example_library

CONFIG = {"robot": "humanoid_racket", "num_envs": 8, "seed": 5, "root": "fixed",
          "action_mode": "residual", "nthread": 1, "iterations": 2, "checkpoint_interval": 1,
          "gpus": 2, "ppo": {"num_steps_per_env": 8, "num_learning_epochs": 1,
                             "num_mini_batches": 2, "actor_hidden_dims": [32, 32],
                             "critic_hidden_dims": [32, 32]}}


@pytest.fixture(scope="module")
def library():
    return example_library("example-forehand", skill_id=101, motion_id=7)


@pytest.fixture(scope="module")
def single(library, tmp_path_factory) -> Path:
    """The last checkpoint of the same training in one process (gpus 1)."""
    skills, motions = library
    work = tmp_path_factory.mktemp("single")
    run_training(skills, motions, dict(CONFIG, gpus=1), work, lambda it, m: True,
                 lambda p, it, m: None)
    return work / "checkpoint_000002.pt"


def _evaluate(path: Path, motions: list) -> dict:
    env, policy, skills = policy_env(path, lambda _id: motions[0], num_envs=4, nthread=1)
    try:
        return evaluate(env, policy, skills, EvalConfig(episodes=2, num_envs=4))
    finally:
        env.close()


def test_two_ranks_train_in_step_and_only_rank0_reports(library, single, tmp_path) -> None:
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

    ref = torch.load(single, weights_only=False)
    assert set(ref) == set(last) and ref["env_config"] == last["env_config"]
    assert {k: v.shape for k, v in ref["actor_state_dict"].items()} == {
        k: v.shape for k, v in last["actor_state_dict"].items()}
    dist_rep = _evaluate(saved[1][0], motions)
    single_rep = _evaluate(single, motions)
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


def test_rank0_cancel_stops_every_rank(library, single, tmp_path) -> None:
    """Started from a checkpoint (every rank loads it; rank 0 reports it), stopped by rank 0:
    the decision is broadcast, rank 1 stops at the same iteration."""
    skills, motions = library
    seen: list[tuple[int, float]] = []
    inits: list[dict] = []

    def on_iteration(it: int, m: dict) -> bool:
        seen.append((it, m["dist/actor_param_spread"]))
        return it < 2

    result = run_distributed(skills, motions, dict(CONFIG, iterations=50,
                                                   init_checkpoint_id=9), tmp_path,
                             on_iteration, lambda p, it, m: None, init_from=single,
                             on_init=inits.append)
    assert seen == [(1, 0.0), (2, 0.0)]
    assert result["stop_reason"] == "cancelled" and result["iterations"] == 2
    assert len(inits) == 1 and inits[0]["init_checkpoint_id"] == 9
    assert inits[0]["init_checkpoint_iteration"] == 2 and inits[0]["optimizer"] == "loaded"
    assert result["init_checkpoint_id"] == 9


def test_an_error_in_the_ranks_is_reported_with_its_rank(library, tmp_path) -> None:
    skills, motions = library
    with pytest.raises(RankFailed) as err:
        run_distributed(skills, motions, dict(CONFIG, robot="no_such_robot"), tmp_path,
                        lambda it, m: True, lambda p, it, m: None)
    assert err.value.rank == 0  # every rank fails alike: the lowest one is named
    assert str(err.value).startswith("rank 0: RobotError: "), str(err.value)
    assert "no_such_robot" in str(err.value)


# --- gpus: N in the config, the job's needs and the claim -------------------------------------

T0 = "2026-01-01 00:00:00"


def _needs_gpus_on(url: str) -> None:
    """A database at 0003 with a queued 2-GPU train job, upgraded to head (0004 fills in
    needs_gpus from the config); then jobs enqueued with train's needs: a worker with one GPU
    claims neither 2-GPU job, one with two claims both, oldest first."""
    from alembic import command
    from sqlalchemy import select, text

    from app.db import Database
    from app.jobkinds import discover
    from storage import queue
    from storage.migrate import alembic_config, upgrade
    from storage.models import Job, Worker

    db = Database(url)
    try:
        cfg = alembic_config(url)
        with db.engine.begin() as conn:
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, "0003")
        with db.engine.begin() as conn:
            conn.execute(text("INSERT INTO workers (name, kinds, created_at, last_seen_at) "
                              "VALUES ('w', '[\"train\"]', :t, :t)"), {"t": T0})
            conn.execute(text(
                "INSERT INTO jobs (kind, status, config, skill_ids, progress, attempts, "
                "max_attempts, history, cancel_requested, created_at, updated_at, "
                "needs_device, needs_backend) VALUES ('train', 'queued', :c, '[]', 0, 0, 3, "
                "'[]', false, :t, :t, 'cuda', 'mujoco')"),
                {"c": '{"device": "cuda", "gpus": 2}', "t": T0})
        upgrade(db.engine)
        train = discover()["train"]
        config = train.config_model.model_validate({"device": "cuda", "gpus": 2})
        needs = train.needs(config.model_dump(mode="json"))
        assert needs == queue.Needs("cuda", "mujoco", None, 2)
        one = queue.Resources(gpus=(queue.Gpu("g", 80000),))
        two = queue.Resources(gpus=(queue.Gpu("g", 80000), queue.Gpu("g", 80000)))
        assert not one.can_run(needs) and two.can_run(needs)
        with db.session() as s:
            old = s.execute(select(Job)).scalar_one()
            assert old.needs == {"device": "cuda", "backend": "mujoco",
                                 "min_gpu_memory_mib": None, "gpus": 2}
            new = queue.enqueue(s, "train", config.model_dump(mode="json"), needs=needs)
            wid = s.execute(select(Worker)).scalar_one().id
            s.commit()
            ids = (old.id, new.id)
        with db.session() as s:
            assert queue.claim(s, wid, ["train"], 30.0, one) is None
            got = [queue.claim(s, wid, ["train"], 30.0, two) for _ in range(2)]
            assert [j.id for j in got if j is not None] == list(ids)
        live = [queue.LiveWorker("one", resources=one)]
        assert queue.waiting_reason("train", needs, live) == (
            "needs 2 GPUs on one worker; the most on a live worker is 1")
    finally:
        db.dispose()


def test_needs_gpus_sqlite(tmp_path) -> None:
    _needs_gpus_on(f"sqlite:///{tmp_path / 'gpus.db'}")


def test_needs_gpus_postgres() -> None:
    from tests.helpers import (
        PG_REASON,
        create_pg_database,
        drop_pg_database,
        pg_connect,
        require_or_skip,
    )

    require_or_skip(pg_connect() is not None, PG_REASON)
    name = f"studio_gpus_{os.getpid()}"
    url = create_pg_database(name)
    try:
        _needs_gpus_on(url)
    finally:
        drop_pg_database(name)


def test_gpus_over_one_without_cuda_is_a_422(sqlite_server) -> None:
    from tests.helpers import problem

    with sqlite_server.client("coach") as c:
        p = problem(c.post("jobs", json={"kind": "train", "skill_ids": [1], "config": {
            "gpus": 2}}), 422)
        assert "gpus" in p["detail"] and "cuda" in p["detail"], p
        p = problem(c.post("jobs", json={"kind": "train", "skill_ids": [1], "config": {
            "device": "cuda", "gpus": 0}}), 422)
        assert "gpus" in p["detail"], p


def test_each_rank_gets_its_own_gpu_for_torch_and_for_warp():
    """A rank's env tensors and its MuJoCo Warp physics both go to ``cuda:{rank}``, with its
    own seed; on the CPU path both stay on the CPU."""
    from skills.env.config import EnvConfig
    from skills.train.distributed import rank_env_config

    gpu = EnvConfig(seed=7, device="cuda", backend="mjwarp", warp_device="cuda")
    ranks = [rank_env_config(gpu, r) for r in range(3)]
    assert [(c.seed, c.device, c.warp_device) for c in ranks] == [
        (7, "cuda:0", "cuda:0"), (8, "cuda:1", "cuda:1"), (9, "cuda:2", "cuda:2")]
    cpu = rank_env_config(EnvConfig(seed=7), 1)
    assert (cpu.seed, cpu.device, cpu.warp_device) == (8, "cpu", "cpu")
