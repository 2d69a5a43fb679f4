"""Continuing training from a checkpoint (``init_checkpoint_id``), also with skills added.

Real PPO on the real environment: a checkpoint's weights start a new run exactly (the new
policy's actions are the checkpoint's); a run with a skill added gives the old skills the old
actions (actor and critic, skills mapped by id in a reordered list); refusals name the reason
(robot, root, network size, a skill dropped) before anything is written. Through a live
server and a real worker: a continued job with a skill added trains, records what was grown,
and its checkpoints evaluate and replay on all its skills; the enqueue check refuses what the
checkpoint's row already tells.
"""

from __future__ import annotations

import io
from dataclasses import replace

import pytest
import torch
from tensordict import TensorDict

from skills.env.config import EnvConfig
from skills.examples.library import get_example
from skills.goals import GoalRegion
from skills.robots import get_robot
from skills.train.checkpoint import load_checkpoint, load_policy
from skills.train.config import PPOConfig
from skills.train.grow import ONEHOT, InitError, plan
from skills.train.job import run_training
from skills.train.runner import Trainer
from tests.helpers import problem

SMALL = PPOConfig(num_steps_per_env=8, num_learning_epochs=1, num_mini_batches=2,
                  actor_hidden_dims=[32, 32], critic_hidden_dims=[32, 32])
SMALL_PPO = {"num_steps_per_env": 8, "num_learning_epochs": 1, "num_mini_batches": 2,
             "actor_hidden_dims": [32, 32], "critic_hidden_dims": [32, 32]}
HIGH_GOAL = {"offset_mean": [0.0, 0.0, 0.15], "offset_std": [0.05, 0.05, 0.04],
             "cone_deg": 10.0, "time_jitter_s": 0.04}


def _env_cfg(seed: int, root: str = "fixed") -> EnvConfig:
    return EnvConfig(num_envs=8, root=root, action_mode="residual", seed=seed, nthread=1)


@pytest.fixture(scope="module")
def library():
    """Two skills of one forehand motion (ids 101 and 102: a second goal region higher up)."""
    ex = get_example("example-forehand")
    motion = ex.motion()
    low = replace(ex.skill(motion), id=101, name="forehand")
    high = replace(low, id=102, name="forehand-high", goal=GoalRegion.from_dict(HIGH_GOAL))
    return motion, low, high


@pytest.fixture(scope="module")
def base_checkpoint(library, tmp_path_factory):
    """A checkpoint trained two iterations on the first skill alone."""
    motion, low, _ = library
    trainer = Trainer(get_robot("humanoid_racket"), [low], [motion], _env_cfg(3), SMALL)
    try:
        trainer.train(2)
        return trainer.save(tmp_path_factory.mktemp("base") / "base.pt")
    finally:
        trainer.close()


def _critic(ckpt: dict) -> torch.nn.Module:
    """The checkpoint's critic as rsl-rl-lib's MLPModel (what PPO built it as)."""
    from rsl_rl.models import MLPModel

    dim = ckpt["obs_dims"]["critic"]
    obs = TensorDict({"critic": torch.zeros(1, dim)}, batch_size=[1])
    model = MLPModel(obs, {"critic": ["critic"]}, "critic", 1, hidden_dims=[32, 32],
                     activation="elu", obs_normalization=True)
    model.load_state_dict(ckpt["critic_state_dict"])
    return model.eval()


def _offset(layout: list[tuple[str, int]], term: str) -> int:
    """Where a term's block starts in its group."""
    at = 0
    for name, size in layout:
        if name == term:
            return at
        at += size
    raise AssertionError(f"no {term} in {layout}")


def _as_old(new_obs: torch.Tensor, columns: list[int], old_dim: int) -> torch.Tensor:
    """New-layout observations in the checkpoint's layout (new skills' columns dropped)."""
    cols = torch.tensor(columns)
    have = cols >= 0
    out = torch.zeros(new_obs.shape[0], old_dim)
    out[:, cols[have]] = new_obs[:, have]
    return out


def test_same_skills_start_from_the_checkpoints_policy(library, base_checkpoint):
    motion, low, _ = library
    trainer = Trainer(get_robot("humanoid_racket"), [low], [motion], _env_cfg(9), SMALL)
    try:
        obs = trainer.env.get_observations()
        old_policy, _ = load_policy(base_checkpoint)
        expected = old_policy(obs["actor"])
        fresh = trainer.alg.get_policy()(obs, stochastic_output=False).detach()
        assert not torch.allclose(fresh, expected, atol=1e-3)  # a fresh net acts otherwise
        info = trainer.init_from(base_checkpoint, "checkpoint 12", 12)
        assert info == {"init_checkpoint_id": 12, "init_checkpoint_iteration": 2,
                        "grown": False, "skills_added": [], "optimizer": "loaded"}
        assert trainer.iteration == 0
        got = trainer.alg.get_policy()(obs, stochastic_output=False).detach()
        assert torch.allclose(got, expected, atol=1e-6)
        ref = load_checkpoint(base_checkpoint)["optimizer_state_dict"]
        state = trainer.alg.optimizer.state_dict()
        assert torch.equal(state["state"][0]["exp_avg"], ref["state"][0]["exp_avg"])
        trainer.train(1)
        assert trainer.iteration == 1 and trainer.checkpoint()["init"]["init_checkpoint_id"] == 12
    finally:
        trainer.close()


def test_a_skill_added_keeps_the_old_skills_actions(library, base_checkpoint, tmp_path):
    motion, low, high = library
    # reordered: the new skill first, so the old one's one-hot column moves
    trainer = Trainer(get_robot("humanoid_racket"), [high, low], [motion, motion], _env_cfg(4),
                      SMALL)
    try:
        ckpt = load_checkpoint(base_checkpoint)
        info = trainer.init_from(base_checkpoint, "checkpoint 12", 12)
        assert info["grown"] is True and info["optimizer"] == "reset"
        assert info["skills_added"] == [{"id": 102, "name": "forehand-high"}]
        how = plan(ckpt, "checkpoint 12", trainer.env.observation_layout(),
                   [s.to_dict() for s in trainer.skills])
        obs = trainer.env.get_observations().clone()
        # every env on the old skill (new index 1): the one-hot reads [0, 1]
        for group in ("actor", "critic"):
            at = _offset(trainer.env.observation_layout()[group], ONEHOT)
            obs[group][:, at:at + 2] = torch.tensor([0.0, 1.0])
        offset = _offset(trainer.env.observation_layout()["actor"], ONEHOT)
        old_actor, _ = load_policy(base_checkpoint)
        old_obs = _as_old(obs["actor"], how.columns["actor"], ckpt["obs_dims"]["actor"])
        assert old_obs[:, offset].eq(1.0).all()  # the old skill's own column
        want = old_actor(old_obs)
        got = trainer.alg.get_policy()(obs, stochastic_output=False).detach()
        assert torch.allclose(got, want, atol=1e-6)
        old_critic = _critic(ckpt)
        c_old = _as_old(obs["critic"], how.columns["critic"], ckpt["obs_dims"]["critic"])
        with torch.inference_mode():
            v_want = old_critic(TensorDict({"critic": c_old}, batch_size=[c_old.shape[0]]))
        v_got = trainer.alg.critic(obs).detach()
        assert torch.allclose(v_got, v_want, atol=1e-5)
        # the new skill's column starts silent: zero weights in both first layers
        new_col = offset  # index 0 of the one-hot is the new skill
        assert torch.count_nonzero(trainer.alg.get_policy().mlp[0].weight[:, new_col]) == 0
        norm = trainer.alg.get_policy().obs_normalizer
        assert float(norm._mean[0, new_col]) == 0.0 and float(norm._std[0, new_col]) == 1.0
        trainer.train(1)
        grown = trainer.save(tmp_path / "grown.pt")
    finally:
        trainer.close()
    # a checkpoint of the grown run knows its skills and where it started
    saved = load_checkpoint(grown)
    assert [s["id"] for s in saved["skills"]] == [102, 101]
    assert saved["init"]["skills_added"] == [{"id": 102, "name": "forehand-high"}]


def test_refusals_name_the_reason_and_write_nothing(library, base_checkpoint, tmp_path):
    motion, low, high = library
    base = {"robot": "humanoid_racket", "num_envs": 8, "iterations": 1, "seed": 1,
            "root": "fixed", "action_mode": "residual", "nthread": 1, "ppo": SMALL_PPO,
            "init_checkpoint_id": 12}
    kick = get_example("example-kick")
    kick_motion = kick.motion()
    kick_skill = replace(kick.skill(kick_motion), id=201)
    # a checkpoint of both skills, for the dropped-skill case
    two = Trainer(get_robot("humanoid_racket"), [low, high], [motion, motion], _env_cfg(5),
                  SMALL)
    try:
        both = two.save(tmp_path / "both.pt")
    finally:
        two.close()
    cases = [
        ({**base, "robot": "humanoid"}, [kick_skill], [kick_motion], base_checkpoint,
         "checkpoint 12 was trained on robot humanoid_racket; this job trains humanoid"),
        ({**base, "root": "floating"}, [low], [motion], base_checkpoint,
         "checkpoint 12 was trained with root mode 'fixed'; this job uses 'floating'"),
        ({**base, "ppo": {**SMALL_PPO, "actor_hidden_dims": [64, 64]}}, [low], [motion],
         base_checkpoint, "checkpoint 12 has ppo actor_hidden_dims [32, 32]; this job asks "
         "for [64, 64]"),
        (base, [low], [motion], both, "checkpoint 12 was trained on skill(s) 102 "
         "('forehand-high') that this job lacks"),
    ]
    for k, (cfg, skills, motions, ckpt, message) in enumerate(cases):
        workdir = tmp_path / f"job{k}"
        workdir.mkdir()
        with pytest.raises(InitError) as err:
            run_training(skills, motions, cfg, workdir, lambda it, m: True,
                         lambda p, it, m: None, init_from=ckpt)
        assert message in str(err.value)
        assert list(workdir.iterdir()) == []  # no checkpoint, no event file


# --- through the server and a worker ---------------------------------------------------------


def _config(**over):
    cfg = {"robot": "humanoid_racket", "num_envs": 8, "iterations": 2, "seed": 1,
           "root": "fixed", "action_mode": "residual", "checkpoint_interval": 2,
           "nthread": 1, "ppo": SMALL_PPO}
    cfg.update(over)
    return cfg


def _upload_skill(c, example: str, name: str, goal: dict | None = None) -> int:
    ex = get_example(example)
    existing = [s for s in c.get("skills", params={"limit": 200}).json()["items"]
                if s["name"] == name]
    if existing:
        return existing[0]["id"]
    r = c.post("demos", data={"name": name, "robot": ex.robot, "format": "npz"},
               files={"file": (f"{name}.npz", io.BytesIO(ex.motion().to_bytes()),
                               "application/octet-stream")})
    assert r.status_code == 201, r.text
    r = c.post("skills", json={"name": name, "motion_id": r.json()["motion_id"],
                               "interaction": ex.interaction(), "goal": goal or ex.goal})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _submit(c, skill_ids: list[int], config: dict) -> dict:
    r = c.post("jobs", json={"kind": "train", "skill_ids": skill_ids, "config": config})
    assert r.status_code == 202, r.text
    return r.json()


@pytest.mark.slow
def test_continued_job_with_a_skill_added_trains_and_evaluates(sqlite_server, start_worker,
                                                               tmp_path):
    from skills.evaluate import EvalConfig, evaluate, policy_env, rollout
    from skills.motion import Motion

    with sqlite_server.client() as c:
        low = _upload_skill(c, "example-forehand", "continue-forehand")
        high = _upload_skill(c, "example-forehand", "continue-forehand-high", HIGH_GOAL)
        kick = _upload_skill(c, "example-kick", "continue-kick")
        first = _submit(c, [low], _config())
    worker = start_worker(sqlite_server, kinds=["train"])
    done = sqlite_server.wait_job(first["id"], timeout=180)
    assert done["status"] == "succeeded", (done, worker.log()[-3000:])
    with sqlite_server.client() as c:
        base = c.get(f"jobs/{first['id']}/checkpoints").json()["items"][-1]
        # refused at enqueue: what the checkpoint's row tells
        cid = base["id"]
        for skills, cfg, detail in (
                ([low], _config(init_checkpoint_id=987654),
                 "init_checkpoint_id: checkpoint 987654 does not exist"),
                ([kick], _config(robot="humanoid", init_checkpoint_id=cid),
                 f"checkpoint {cid} was trained on robot 'humanoid_racket'; this job trains "
                 "'humanoid'"),
                ([high], _config(init_checkpoint_id=cid),
                 f"checkpoint {cid} was trained on skills [{low}] that this job's skill_ids "
                 "lack")):
            body = problem(c.post("jobs", json={"kind": "train", "skill_ids": skills,
                                                "config": cfg}), 422)
            assert detail in body["detail"], body
        # the new skill first: the mapping is by id
        grown = _submit(c, [high, low], _config(init_checkpoint_id=cid, checkpoint_interval=1,
                                                seed=2))
    done = sqlite_server.wait_job(grown["id"], timeout=180)
    assert done["status"] == "succeeded", (done, worker.log()[-3000:])
    res = done["result"]
    assert res["init_checkpoint_id"] == cid and res["grown"] is True
    assert res["skills_added"] == [{"id": high, "name": "continue-forehand-high"}]
    assert res["optimizer"] == "reset" and res["iterations"] == 2 and res["resumed_from"] == 0
    with sqlite_server.client() as c:
        metrics = c.get(f"jobs/{grown['id']}/metrics").json()["items"]
        assert [m["iteration"] for m in metrics] == [1, 2]  # its own count, under the new job
        cks = c.get(f"jobs/{grown['id']}/checkpoints").json()["items"]
        assert sorted(k["iteration"] for k in cks) == [1, 2]
        last = max(cks, key=lambda k: k["iteration"])
        path = tmp_path / "grown.pt"
        path.write_bytes(c.get(f"checkpoints/{last['id']}/file").content)
        motion_ids = {s["id"]: s["motion_id"] for s in
                      (c.get(f"skills/{i}").json() for i in (low, high))}
        files = {}
        for mid in set(motion_ids.values()):
            files[mid] = tmp_path / f"m{mid}.npz"
            files[mid].write_bytes(c.get(f"motions/{mid}/file").content)
    env, policy, skills = policy_env(path, lambda mid: Motion.load(files[mid]), num_envs=4,
                                     nthread=1)
    try:
        assert [s.id for s in skills] == [high, low]
        rep = evaluate(env, policy, skills, EvalConfig(episodes=2, num_envs=4), wide=False)
        assert [r["skill_id"] for r in rep["skills"]] == [high, low]
        assert all(len(r["outcomes"]) == 2 for r in rep["skills"])
        for k, skill in enumerate(skills):
            replay = rollout(env, policy, k, skill, None)
            assert replay["skill_id"] == skill.id and len(replay["frames"]) > 50
    finally:
        env.close()


@pytest.mark.slow
def test_continued_job_on_the_same_skills_starts_from_the_checkpoint(sqlite_server,
                                                                     start_worker, tmp_path):
    with sqlite_server.client() as c:
        low = _upload_skill(c, "example-forehand", "continue-forehand")
        first = _submit(c, [low], _config(seed=4))
    start_worker(sqlite_server, kinds=["train"])
    assert sqlite_server.wait_job(first["id"], timeout=180)["status"] == "succeeded"
    with sqlite_server.client() as c:
        base = c.get(f"jobs/{first['id']}/checkpoints").json()["items"][-1]
        # a learning rate too small to move the weights: the first iteration's net is the
        # checkpoint's (a fresh net of another seed would be far off)
        slow = {**SMALL_PPO, "learning_rate": 1e-7, "schedule": "fixed"}
        job = _submit(c, [low], _config(init_checkpoint_id=base["id"], iterations=1,
                                        checkpoint_interval=1, seed=8, ppo=slow))
    done = sqlite_server.wait_job(job["id"], timeout=180)
    assert done["status"] == "succeeded", done
    assert done["result"]["optimizer"] == "loaded" and done["result"]["grown"] is False
    with sqlite_server.client() as c:
        (ck,) = c.get(f"jobs/{job['id']}/checkpoints").json()["items"]
        assert ck["iteration"] == 1
        for name, k in (("base.pt", base["id"]), ("new.pt", ck["id"])):
            (tmp_path / name).write_bytes(c.get(f"checkpoints/{k}/file").content)
    old = load_checkpoint(tmp_path / "base.pt")["actor_state_dict"]
    new = load_checkpoint(tmp_path / "new.pt")["actor_state_dict"]
    for key in ("mlp.0.weight", "mlp.2.weight", "mlp.4.weight", "distribution.std_param"):
        assert torch.allclose(new[key], old[key], atol=1e-4), key
