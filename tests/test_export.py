"""ONNX export: the exported file acts as the torch policy on a recorded rollout, and carries
the deployment metadata (joint order, gains, action mapping, observation layout, normaliser,
control rate, skills and goal encoding). A tiny real PPO run on CPU: about 10 s.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from skills.env.config import EnvConfig
from skills.examples.library import get_example
from skills.robots import get_robot
from skills.train.checkpoint import load_checkpoint, load_policy
from skills.train.config import PPOConfig
from skills.train.export import FORMAT, export_onnx, read_metadata
from skills.train.runner import Trainer

TINY = PPOConfig(num_steps_per_env=16, num_learning_epochs=1, num_mini_batches=1,
                 actor_hidden_dims=[32, 32], critic_hidden_dims=[32])


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    ex = get_example("example-forehand")
    motion = ex.motion()
    skill = ex.skill(motion)
    skill.id = 41
    cfg = EnvConfig(num_envs=4, root="fixed", action_mode="default", seed=3, nthread=1)
    trainer = Trainer(get_robot(ex.robot), [skill], [motion], cfg, TINY)
    trainer.train(2)
    folder = tmp_path_factory.mktemp("export")
    path = trainer.save(folder / "policy.pt")
    yield trainer, path, folder
    trainer.close()


def _floats(text: str) -> np.ndarray:
    return np.array([float(x) for x in text.split(",")])


def test_onnx_actions_match_torch_on_a_recorded_rollout(run) -> None:
    import onnxruntime as ort

    trainer, path, folder = run
    policy, _ = load_policy(path)
    env = trainer.env
    obs = env.get_observations()["actor"]
    recorded = []
    for _ in range(30):  # a real rollout of the exported policy's torch twin
        recorded.append(obs.clone())
        obs, *_ = env.step(policy(obs))
        obs = obs["actor"]
    batch = torch.cat(recorded)
    out = export_onnx(path, folder / "policy.onnx")
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == ["obs"]
    got = sess.run(["actions"], {"obs": batch.numpy()})[0]
    want = policy(batch).numpy()
    assert got.shape == (len(batch), len(trainer.robot.joint_names))
    assert np.abs(want).max() > 0  # a policy that answers zeros would pass trivially
    assert np.allclose(got, want, atol=1e-5), np.abs(got - want).max()


def test_metadata_describes_the_deployment(run) -> None:
    trainer, path, folder = run
    meta = read_metadata(export_onnx(path, folder / "meta.onnx"))
    robot, cfg = trainer.robot, trainer.env_cfg
    assert meta["format"] == FORMAT and meta["robot"] == robot.name
    assert meta["iteration"] == "2"
    assert meta["joint_names"].split(",") == list(robot.joint_names)
    assert np.allclose(_floats(meta["default_joint_pos"]), robot.default_joint_pos)
    assert np.allclose(_floats(meta["joint_stiffness"]), robot.kp)
    assert np.allclose(_floats(meta["joint_damping"]), robot.kd)
    assert np.allclose(_floats(meta["action_scale"]), trainer.env.action_scale.numpy())
    assert meta["action_mode"] == "default" and "default_joint_pos" in meta["action_formula"]
    assert float(meta["control_rate_hz"]) == pytest.approx(1.0 / cfg.step_dt)
    assert float(meta["step_dt"]) == pytest.approx(cfg.step_dt)
    layout = trainer.env.observation_layout()["actor"]
    assert meta["observation_names"].split(",") == [n for n, _ in layout]
    assert [int(x) for x in meta["observation_sizes"].split(",")] == [s for _, s in layout]
    dim = sum(s for _, s in layout)
    assert int(meta["observation_dim"]) == dim
    norm = trainer.alg.get_policy().obs_normalizer
    assert np.allclose(_floats(meta["obs_mean"]), norm.mean.numpy(), atol=1e-7)
    assert np.allclose(_floats(meta["obs_std"]), norm.std.numpy(), atol=1e-7)
    assert meta["obs_mean"].count(",") == dim - 1
    assert meta["skill_ids"] == "41" and meta["skill_names"] == trainer.skills[0].name
    goal = json.loads(meta["goal_encoding"])
    names = [n for n, _ in layout]
    start = sum(s for n, s in layout[:names.index("skill_onehot")])
    assert goal["skill_onehot"] == {"offset": start, "size": 1, "order": [41],
                                    "meaning": goal["skill_onehot"]["meaning"]}
    assert goal["target_pos_anchor"]["size"] == 3
    assert "metadata_note" not in meta


def test_an_old_checkpoint_exports_with_a_note(run) -> None:
    trainer, path, folder = run
    ckpt = load_checkpoint(path)
    del ckpt["deployment"]  # as written before checkpoints stored it
    old = folder / "old.pt"
    torch.save(ckpt, old)
    meta = read_metadata(export_onnx(old, folder / "old.onnx"))
    assert "predates" in meta["metadata_note"]
    assert meta["joint_names"].split(",") == list(trainer.robot.joint_names)
    assert np.allclose(_floats(meta["action_scale"]), trainer.env.action_scale.numpy())
