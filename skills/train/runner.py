"""The training loop: rsl-rl-lib's OnPolicyRunner/PPO on ``TaskEnv``, one iteration at a time.

rsl-rl's ``learn()`` runs all iterations in one call; the studio needs a hook after every
iteration (metrics to the server, checkpoints at an interval, cancellation, resume with the
iteration count carried on), so ``Trainer.iterate`` runs the same rollout/update steps that
``learn()`` does, one iteration per call, on the runner's own algorithm object.

Metrics of an iteration: ``reward/<term>`` is the term's weighted per-step contribution
(``weight * step_dt * raw``, what the env adds into the reward: the terms sum to
``reward/total``), ``term/<term>`` its raw mean; ``episode_return`` the mean undiscounted
return of the episodes that ended in it, ``termination/<term>`` the share of them that each
declared termination ended (why a floating-base policy "falls"); ``success_rate``,
``fall_rate``, ``target_error_m`` are over the last decided training motions (stochastic
actions, randomised, RSI starts).
The deterministic evaluation figures ``eval/*`` come from skills.train.probe.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from skills.env.config import EnvConfig
from skills.env.task import TaskEnv
from skills.motion import Motion
from skills.robots.base import Robot
from skills.skill import Skill
from skills.train.checkpoint import build_checkpoint, load_checkpoint
from skills.train.config import PPOConfig, entropy_at, ppo_to_dict, runner_cfg
from skills.train.export import deployment_data
from skills.train.grow import check_compatible, grow_state, plan
from skills.train.probe import Probe

RECENT_OUTCOMES = 64  # success rate / target error are over the last this many motions


def rule_values(done: dict[str, torch.Tensor], rules: list[str]) -> torch.Tensor:
    """Each completed motion's object success rule (its skill's ``object.success``) as a
    float: 1/0 for a bool rule, the share for ``dribble``; nan where the skill has none."""
    skill = done["skill"]
    out = torch.full(skill.shape, float("nan"))
    for name in set(rules) - {"none"}:
        if name not in done:
            continue
        ids = torch.tensor([k for k, r in enumerate(rules) if r == name])
        mine = torch.isin(skill.cpu(), ids)
        out[mine] = done[name].cpu().float()[mine]
    return out


def trim_recent(batches: list[dict[str, torch.Tensor]], keep: int
                ) -> list[dict[str, torch.Tensor]]:
    """Drop the oldest batches of motion outcomes that the newest ``keep`` do not need; the
    newest batch always stays, however many motions it holds (many envs, short motions)."""
    start = len(batches) - 1
    held = len(batches[start]["success"])
    while start > 0 and held < keep:
        start -= 1
        held += len(batches[start]["success"])
    return batches[start:]


class Trainer:
    """Owns the environment and the PPO runner for one training run."""

    def __init__(self, robot: Robot, skills: list[Skill], motions: list[Motion],
                 env_cfg: EnvConfig, ppo: PPOConfig | None = None, torch_threads: int = 1):
        from skills.train.distributed import StudioRunner, rank_env_config, world

        self.ppo = ppo or PPOConfig()
        self.env_cfg = env_cfg
        # the physics thread pool uses the cores; torch's own threads would spin against it
        # (measured: 10x slower rollouts with 2 torch threads on 2 cores)
        torch.set_num_threads(max(1, int(torch_threads)))
        # a distributed run (skills.train.distributed): each rank its own seed and GPU
        self.rank, self.world_size = world()
        run_cfg = rank_env_config(env_cfg, self.rank) if self.world_size > 1 else env_cfg
        torch.manual_seed(run_cfg.seed)
        self.env = TaskEnv(robot, skills, motions, run_cfg)
        self.robot, self.skills = robot, skills
        self.runner = StudioRunner(self.env, runner_cfg(self.ppo, run_cfg.seed), log_dir=None,
                                   device=run_cfg.device)
        self.alg = self.runner.alg
        self.sync()
        self.iteration = 0  # iterations completed
        self.init_info: dict[str, Any] | None = None  # set by init_from (and resume)
        self._recent: list[dict[str, torch.Tensor]] = []
        self._rules = [s.object.success for s in skills]  # each skill's object success rule
        self._obs = self.env.get_observations()
        # each env's undiscounted return of its current episode (carried across iterations)
        self._ep_return = torch.zeros(self.env.num_envs, device=self.env.device)
        self.alg.train_mode()

    @property
    def distributed(self) -> bool:
        return bool(self.runner.is_distributed)

    def sync(self) -> None:
        """Every rank takes rank 0's weights and normalisers (what rsl-rl's ``learn`` does
        first); after construction, resume and init_from. No-op in a single process."""
        if self.distributed:
            self.alg.broadcast_parameters()

    # --- one iteration ------------------------------------------------------------------------

    def iterate(self) -> dict[str, float]:
        """Collect one rollout and update the policy; returns this iteration's metrics."""
        env, alg = self.env, self.alg
        t0 = time.perf_counter()
        dev = env.device
        term_sums = torch.zeros(len(env.reward_names), device=dev)  # unweighted means
        weighted_sums = torch.zeros(len(env.reward_names), device=dev)  # what the reward adds
        ep_lengths: list[torch.Tensor] = []
        ep_returns: list[torch.Tensor] = []
        ended_by = torch.zeros(len(env.termination_names), device=dev)
        rew_sum = torch.zeros((), device=dev)
        steps = self.ppo.num_steps_per_env
        with torch.inference_mode():
            obs = self._obs
            for _ in range(steps):
                actions = alg.act(obs)
                lengths = env.episode_length_buf.clone()
                obs, rewards, dones, extras = env.step(actions)
                alg.process_env_step(obs, rewards, dones, extras)
                means = env.term_means.to(dev)
                term_sums += means
                weighted_sums += means * env.reward_weights.to(dev)
                rew_sum += rewards.mean()
                ended_by += env.termination_hits.to(dev)
                self._ep_return += rewards.to(dev)
                if bool(dones.any()):
                    ep_lengths.append(lengths[dones] + 1)
                    ep_returns.append(self._ep_return[dones].clone())
                    self._ep_return[dones] = 0.0
            collect = time.perf_counter() - t0
            alg.compute_returns(obs)
        self._obs = obs
        alg.entropy_coef = entropy_at(self.ppo, self.iteration)
        losses = alg.update()
        self.iteration += 1
        elapsed = time.perf_counter() - t0
        # reward/<term>: the weighted per-step contribution (weight * step_dt * raw), so the
        # declared terms sum to reward/total; term/<term>: the raw term, for diagnosis
        metrics: dict[str, float] = {}
        for k, w, raw in zip(env.reward_names, weighted_sums.tolist(), term_sums.tolist(),
                             strict=True):
            metrics[f"reward/{k}"] = w / steps
            metrics[f"term/{k}"] = raw / steps
        metrics["reward/total"] = float(rew_sum) / steps
        if ep_returns:  # the episodes that ended this iteration (reset on done)
            metrics["episode_return"] = float(torch.cat(ep_returns).float().mean())
            # termination/<term>: the share of those episodes that this termination ended
            # (time-outs and motion ends are the rest; several may end one episode)
            ended = float(sum(len(r) for r in ep_returns))
            for k, n in zip(env.termination_names, ended_by.tolist(), strict=True):
                metrics[f"termination/{k}"] = n / ended
        done = env.pop_completed()
        if done is not None:  # training SR: only motions whose outcome was decided
            done = {k: v[done["decided"]] for k, v in done.items()}
        if done is not None and len(done["success"]):
            self._recent.append(done)
            metrics["motions_completed"] = float(len(done["success"]))
        if self._recent:
            # outcomes of the most recent motions (this and the last few iterations)
            self._recent = trim_recent(self._recent, RECENT_OUTCOMES)
            succ = torch.cat([d["success"] for d in self._recent])[-RECENT_OUTCOMES:]
            fell = torch.cat([d["fallen"] for d in self._recent])[-RECENT_OUTCOMES:]
            err = torch.cat([d["target_error"] for d in self._recent])[-RECENT_OUTCOMES:]
            metrics["success_rate"] = float(succ.float().mean())
            metrics["fall_rate"] = float(fell.float().mean())
            rule = torch.cat([rule_values(d, self._rules) for d in self._recent])
            rule = rule[torch.isfinite(rule)][-RECENT_OUTCOMES:]
            if len(rule):  # object skills: the rate of each motion's own success rule
                metrics["object_success_rate"] = float(rule.mean())
            err = err[torch.isfinite(err)]
            if len(err):
                metrics["target_error_m"] = float(err.mean())
        if ep_lengths:
            metrics["episode_length_s"] = float(torch.cat(ep_lengths).float().mean()) * env.step_dt
        metrics["env_steps_per_s"] = steps * env.num_envs / max(collect, 1e-9)
        metrics["iteration_s"] = elapsed
        metrics["action_std"] = float(alg.get_policy().output_std.detach().mean())
        metrics["learning_rate"] = float(alg.learning_rate)
        metrics["entropy_coef"] = float(alg.entropy_coef)
        for k, v in losses.items():
            metrics[f"loss/{k}"] = float(v)
        if self.distributed:  # 0.0: PPO's all-reduce kept the ranks' actors identical
            from skills.train.distributed import param_spread

            metrics["dist/actor_param_spread"] = param_spread(self.alg.get_policy())
            metrics["dist/world_size"] = float(self.world_size)
        return metrics

    def probe(self, probe: Probe) -> dict[str, float]:
        """The ``eval/*`` metrics of the current deterministic actor (skills.train.probe)."""
        return probe.run(self.alg.get_policy())

    def train(self, iterations: int, on_iteration: Callable[[int, dict], bool] | None = None,
              ) -> int:
        """Run until ``iterations`` are completed in total or ``on_iteration`` returns False."""
        while self.iteration < iterations:
            metrics = self.iterate()
            if on_iteration is not None and on_iteration(self.iteration, metrics) is False:
                break
        return self.iteration

    # --- checkpoints --------------------------------------------------------------------------

    def checkpoint(self) -> dict[str, Any]:
        state = self.alg.save()
        return build_checkpoint(
            iteration=self.iteration, actor=state["actor_state_dict"],
            critic=state["critic_state_dict"], optimizer=state["optimizer_state_dict"],
            env_config=self.env_cfg.to_dict(), ppo_config=ppo_to_dict(self.ppo),
            robot=self.robot.name, skills=[s.to_dict() for s in self.skills],
            obs_layout=self.env.observation_layout(), num_actions=self.env.num_actions,
            obs_dims={k: int(v.shape[-1]) for k, v in self._obs.items()},
            deployment=deployment_data(self.robot, self.env_cfg, self.env.action_scale.cpu(),
                                       (self.env.lead_grid.cpu(), self.env.lead_lo.cpu(),
                                        self.env.lead_step.cpu())),
            init=self.init_info)

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        torch.save(self.checkpoint(), path)
        return path

    def resume(self, path: str | Path) -> int:
        """Load weights, normalisers and optimiser state; continue the iteration count."""
        ckpt = load_checkpoint(path)
        self.alg.load({"actor_state_dict": ckpt["actor_state_dict"],
                       "critic_state_dict": ckpt["critic_state_dict"],
                       "optimizer_state_dict": ckpt["optimizer_state_dict"]}, None, True)
        self.iteration = int(ckpt["iteration"])
        self.init_info = ckpt.get("init")
        self.sync()
        return self.iteration

    def init_from(self, path: str | Path, label: str | None = None,
                  checkpoint_id: int | None = None) -> dict[str, Any]:
        """Start this run from another run's checkpoint (skills.train.grow): weights and
        normalisers, grown for skills the checkpoint lacks; the optimiser state only where the
        inputs are the checkpoint's in its order (else a fresh one), at this job's learning
        rate. The iteration count stays 0. ``label`` names the checkpoint in refusals.
        Returns what was done (``init_info``)."""
        ckpt = load_checkpoint(path)
        label = label or f"checkpoint {Path(path).name}"
        skills = [s.to_dict() for s in self.skills]
        check_compatible(ckpt, label, robot=self.robot.name, env_config=self.env_cfg.to_dict(),
                         ppo_config=ppo_to_dict(self.ppo), skills=skills,
                         num_actions=self.env.num_actions)
        how = plan(ckpt, label, self.env.observation_layout(), skills)
        state = {"actor_state_dict": grow_state(ckpt["actor_state_dict"], how.columns["actor"]),
                 "critic_state_dict": grow_state(ckpt["critic_state_dict"],
                                                 how.columns["critic"]),
                 "optimizer_state_dict": ckpt["optimizer_state_dict"]}
        keep_optimizer = how.identity
        self.alg.load(state, {"actor": True, "critic": True, "optimizer": keep_optimizer}, True)
        for group in self.alg.optimizer.param_groups:  # this job's rate, not the adapted one
            group["lr"] = self.ppo.learning_rate
        self.alg.learning_rate = self.ppo.learning_rate
        self.iteration = 0
        self.sync()
        self.init_info = {"init_checkpoint_id": checkpoint_id,
                          "init_checkpoint_iteration": int(ckpt["iteration"]),
                          "grown": how.grown, "skills_added": how.skills_added,
                          "optimizer": "loaded" if keep_optimizer else "reset"}
        return dict(self.init_info)

    def close(self) -> None:
        self.env.close()
