"""PPO training on the real environment: a few iterations, checkpoints, resume, ONNX export.

Small networks and few envs keep it to about 15 s on 2 cores.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from skills.env.config import EnvConfig
from skills.examples.library import get_example
from skills.robots import get_robot
from skills.train.checkpoint import CheckpointError, export_onnx, load_checkpoint, load_policy
from skills.train.config import PPOConfig
from skills.train.runner import Trainer, trim_recent

SMALL = PPOConfig(num_steps_per_env=48, num_learning_epochs=2, num_mini_batches=2,
                  actor_hidden_dims=[64, 64], critic_hidden_dims=[64, 64])


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    ex = get_example("example-forehand")
    motion = ex.motion()
    skill = ex.skill(motion)
    cfg = EnvConfig(num_envs=16, root="fixed", action_mode="residual", seed=7, nthread=2)
    trainer = Trainer(get_robot(ex.robot), [skill], [motion], cfg, SMALL)
    seen: list[tuple[int, dict]] = []
    trainer.train(3, lambda it, m: seen.append((it, m)) is None)
    path = trainer.save(tmp_path_factory.mktemp("ckpt") / "policy.pt")
    yield trainer, seen, path, (skill, motion)
    trainer.close()


def test_iterations_report_metrics(trained):
    trainer, seen, _, _ = trained
    assert [it for it, _ in seen] == [1, 2, 3]
    for _, m in seen:
        for key in ("reward/total", "reward/body_pos", "reward/target_pos", "reward/action_rate",
                    "env_steps_per_s", "loss/value", "action_std"):
            assert key in m and np.isfinite(m[key]), key
        assert m["env_steps_per_s"] > 0
    # 3 x 48 steps outlast a 2.4 s motion: envs that started before the window are decided
    assert any("success_rate" in m for _, m in seen)


def test_checkpoint_loads_weights_only_and_policy_matches(trained):
    trainer, _, path, _ = trained
    raw = torch.load(path, weights_only=True)
    assert raw["iteration"] == 3 and raw["robot"] == "humanoid_racket"
    assert any("obs_normalizer" in k for k in raw["actor_state_dict"])
    assert [n for n, _ in raw["obs_layout"]["actor"]][0] == "joint_pos_rel"
    policy, env_cfg = load_policy(path)
    assert env_cfg.root == "fixed" and env_cfg.action_mode == "residual"
    obs = trainer.env.get_observations()["actor"]
    expected = trainer.alg.get_policy()(trainer.env.get_observations(), stochastic_output=False)
    assert torch.allclose(policy(obs), expected.detach(), atol=1e-5)


def test_onnx_export_gives_the_same_actions(trained, tmp_path):
    import onnxruntime as ort

    _, _, path, _ = trained
    policy, _ = load_policy(path)
    out = export_onnx(path, tmp_path / "policy.onnx")
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    dim = load_checkpoint(path)["obs_dims"]["actor"]
    obs = torch.randn(5, dim)
    onnx_actions = sess.run(["actions"], {"obs": obs.numpy()})[0]
    assert np.allclose(onnx_actions, policy(obs).numpy(), atol=1e-4)


def test_resume_continues_the_iteration_count(trained):
    _, _, path, (skill, motion) = trained
    cfg = EnvConfig(num_envs=16, root="fixed", action_mode="residual", seed=8, nthread=2)
    again = Trainer(get_robot("humanoid_racket"), [skill], [motion], cfg, SMALL)
    try:
        assert again.resume(path) == 3
        its: list[int] = []
        again.train(4, lambda it, m: its.append(it) is None)
        assert its == [4]
        ckpt = again.checkpoint()
        ref = load_checkpoint(path)
        # resumed from the stored weights, then updated once
        assert ckpt["iteration"] == 4
        k = next(iter(ref["actor_state_dict"]))
        assert ckpt["actor_state_dict"][k].shape == ref["actor_state_dict"][k].shape
    finally:
        again.close()


def test_bad_checkpoint_files_are_refused(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(bad)
    torch.save({"format": "other"}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not a studio checkpoint"):
        load_checkpoint(tmp_path / "other.pt")


def test_recent_outcomes_keep_the_newest_batch_whatever_its_size():
    """256 envs with short motions finish more motions in one iteration than the success-rate
    window holds; the window must still hold them (it once trimmed itself empty and crashed)."""
    def batch(n: int) -> dict[str, torch.Tensor]:
        return {"success": torch.ones(n, dtype=torch.bool)}

    assert [len(b["success"]) for b in trim_recent([batch(10), batch(300)], 64)] == [300]
    kept = trim_recent([batch(50), batch(40), batch(30), batch(20)], 64)
    assert [len(b["success"]) for b in kept] == [40, 30, 20]  # 30 + 20 < 64 <= 40 + 30 + 20
    assert [len(b["success"]) for b in trim_recent([batch(5)], 64)] == [5]
