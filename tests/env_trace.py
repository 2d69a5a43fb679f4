"""A fixed-seed trace of the training environment: per-term rewards, observations,
terminations and motion outcomes over 300 steps under fixed actions.

``tests/fixtures/env_equivalence.npz`` holds the trace of the environment as it was before
the term tables (commit 12d59ce); ``tests/test_env_equivalence.py`` replays it on the current
code. Re-record (only when a change of numbers is intended and explained) with
``python -m tests.env_trace``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

FIXTURE = Path(__file__).parent / "fixtures" / "env_equivalence.npz"
CHECKPOINT = Path(__file__).parent / "fixtures" / "checkpoint_12d59ce.pt"
STEPS = 300
NUM_ENVS = 4
# observations of every OBS_EVERY-th step (all steps' rewards, dones and outcomes)
OBS_EVERY = 5
SETTINGS = ("humanoid-fixed", "humanoid-floating", "g1-fixed", "g1-floating")
OUTCOME_KEYS = ("env", "skill", "target_error", "dist_at_contact_time", "fallen", "success",
                "target", "decided")


def g1_swing() -> tuple[Any, Any, Any]:
    """A G1 right-arm swing made with MuJoCo kinematics (no data file needed)."""
    from skills.kinematics import motion_from_qpos
    from skills.robots import get_robot
    from skills.skill import build_skill

    robot = get_robot("g1")
    fps, frames = 50.0, 100
    t = np.arange(frames) / fps
    jp = np.tile(robot.default_joint_pos, (frames, 1))
    for i, name in enumerate(robot.joint_names):
        if name == "right_shoulder_pitch_joint":
            jp[:, i] += 0.8 * np.sin(2 * np.pi * t / 2.0)
        if name == "right_elbow_joint":
            jp[:, i] += 0.4 * np.sin(2 * np.pi * t / 2.0)
    motion = motion_from_qpos(robot, fps, np.tile([0.0, 0.0, robot.default_root_height],
                                                  (frames, 1)),
                              np.tile([1.0, 0.0, 0.0, 0.0], (frames, 1)), jp)
    skill = build_skill("g1-swing", robot, motion,
                        {"link": "right_hand", "contact_frame": 50, "window": [45, 55]})
    return robot, skill, motion


def setting_env(setting: str, compile: bool = False) -> Any:
    from skills.env.config import EnvConfig, RandomizationConfig
    from skills.env.task import TaskEnv
    from skills.examples.library import get_example
    from skills.robots import get_robot

    robot_name, root = setting.split("-")
    if robot_name == "g1":
        robot, skill, motion = g1_swing()
    else:
        ex = get_example("example-forehand" if root == "fixed" else "example-kick")
        motion = ex.motion()
        robot, skill = get_robot(ex.robot), ex.skill(motion)
    extra: dict[str, Any] = {}
    if root == "fixed":  # residual targets as 12d59ce made them: the pose, no velocity lead
        extra = dict(action_mode="residual", velocity_feedforward=False)
    else:  # frequent pushes, so that resets and falls are exercised
        extra = dict(randomization=RandomizationConfig(push_interval_s=(0.2, 0.6)))
    cfg = EnvConfig(num_envs=NUM_ENVS, seed=3, nthread=1, root=root, compile=compile, **extra)
    # 12d59ce's termination measured the link against its reference height alone
    cfg.terminations.terms["end_effector_height"].params["follow_target"] = False
    return TaskEnv(robot, [skill], [motion], cfg)


def actions(num_actions: int) -> torch.Tensor:
    """[STEPS, N, J] smooth fixed actions: sinusoids with per-env, per-joint phases."""
    g = torch.Generator().manual_seed(11)
    phase = torch.rand(NUM_ENVS, num_actions, generator=g) * 6.283
    amp = 0.3 + 0.5 * torch.rand(NUM_ENVS, num_actions, generator=g)
    t = torch.arange(STEPS, dtype=torch.float32)[:, None, None] * 0.08
    return amp * torch.sin(t + phase)


def trace(setting: str, compile: bool = False) -> dict[str, np.ndarray]:
    """Run one setting; every array the fixture holds, keyed ``<setting>/<name>``."""
    env = setting_env(setting, compile)
    try:
        acts = actions(env.num_actions)
        names = list(env.term_values)
        terms, rewards, dones, time_outs, actor, critic = [], [], [], [], [], []
        outcomes: dict[str, list[np.ndarray]] = {k: [] for k in OUTCOME_KEYS}
        outcome_step: list[np.ndarray] = []
        obs0 = env.get_observations()
        actor.append(obs0["actor"].numpy().copy())
        critic.append(obs0["critic"].numpy().copy())
        for i in range(STEPS):
            obs, rew, done, extras = env.step(acts[i])
            tv = env.term_values
            terms.append(np.stack([tv[k].numpy() for k in names]))
            rewards.append(rew.numpy().copy())
            dones.append(done.numpy().copy())
            time_outs.append(extras["time_outs"].numpy().copy())
            if (i + 1) % OBS_EVERY == 0:
                actor.append(obs["actor"].numpy().copy())
                critic.append(obs["critic"].numpy().copy())
            done_rec = env.pop_completed()
            if done_rec is not None:
                for k in OUTCOME_KEYS:
                    outcomes[k].append(done_rec[k].numpy().astype(np.float32).reshape(
                        len(done_rec["env"]), -1))
                outcome_step.append(np.full(len(done_rec["env"]), i))
        p = f"{setting}/"
        out = {p + "term_names": np.array(names), p + "terms": np.stack(terms),
               p + "reward": np.stack(rewards), p + "dones": np.stack(dones),
               p + "time_outs": np.stack(time_outs), p + "actor": np.stack(actor),
               p + "critic": np.stack(critic),
               p + "outcome_step": np.concatenate(outcome_step) if outcome_step
               else np.zeros(0, dtype=np.int64)}
        for k in OUTCOME_KEYS:
            out[p + "outcome_" + k] = (np.concatenate(outcomes[k]) if outcomes[k]
                                       else np.zeros((0, 1), np.float32))
        return out
    finally:
        env.close()


def checkpoint_trace(path: Path = CHECKPOINT, steps: int = 50) -> dict[str, np.ndarray]:
    """The checkpoint's deterministic policy run in the environment it describes (as
    evaluation builds it): actions and rewards per step."""
    from skills.evaluate import actor_obs, policy_env
    from skills.examples.library import get_example

    ex = get_example("example-forehand")
    env, policy, _ = policy_env(path, lambda _id: ex.motion(), num_envs=2, nthread=1)
    try:
        acts, rews = [], []
        obs = env.get_observations()
        with torch.inference_mode():
            for _ in range(steps):
                a = policy(actor_obs(obs))
                obs, rew, _, _ = env.step(a)
                acts.append(a.numpy().copy())
                rews.append(rew.numpy().copy())
        return {"checkpoint/actions": np.stack(acts), "checkpoint/reward": np.stack(rews)}
    finally:
        env.close()


def record() -> None:
    data: dict[str, np.ndarray] = {}
    for s in SETTINGS:
        data.update(trace(s))
    data.update(checkpoint_trace())
    FIXTURE.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(FIXTURE, **data)




def record_checkpoint() -> None:
    """A one-iteration checkpoint of the bundled forehand with tiny networks and a reward
    override, as the code of commit 12d59ce wrote it (its env config in the flat
    ``*_weight`` / ``*_std`` form)."""
    from dataclasses import replace

    from skills.env.config import EnvConfig, RewardConfig
    from skills.examples.library import get_example
    from skills.robots import get_robot
    from skills.train.config import PPOConfig
    from skills.train.runner import Trainer

    ex = get_example("example-forehand")
    motion = ex.motion()
    cfg = EnvConfig(num_envs=4, root="fixed", action_mode="residual", seed=1, nthread=1)
    cfg.rewards = replace(RewardConfig(), target_pos_weight=40.0, body_pos_std=0.25)
    ppo = PPOConfig(num_steps_per_env=8, num_learning_epochs=1, num_mini_batches=1,
                    actor_hidden_dims=[16, 16], critic_hidden_dims=[16, 16])
    trainer = Trainer(get_robot(ex.robot), [ex.skill(motion, motion_id=1)], [motion], cfg, ppo)
    try:
        trainer.train(1)
        trainer.save(CHECKPOINT)
    finally:
        trainer.close()


if __name__ == "__main__":
    record_checkpoint()
    record()
