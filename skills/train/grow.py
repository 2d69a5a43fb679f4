"""Start a training run from another run's checkpoint, growing the policy's skill inputs.

A goal-conditioned policy sees its skill as a one-hot block (``skill_onehot``, one column per
skill in the job's order). A new job may train a superset of a checkpoint's skills: each
group's input columns are mapped by term name and, inside the one-hot, by skill id, so a
reordered list works. New skills' columns get zero weights in the first layer of actor and
critic, and normaliser mean 0 / variance 1 (the normaliser's sample count is shared by all
columns and kept), so the grown policy gives exactly the old actions for the old skills.
Anything else that differs (robot, root, action mode, observation terms, network size) is
refused with the reason before training starts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch

ONEHOT = "skill_onehot"
GROUPS = ("actor", "critic")
FIRST_LAYER = "mlp.0.weight"
NORM = ("obs_normalizer._mean", "obs_normalizer._var", "obs_normalizer._std")


class InitError(ValueError):
    """The checkpoint cannot start this job; the message says why."""


@dataclass
class InitPlan:
    """How a checkpoint's inputs map onto the new job's, per observation group.

    ``columns[group][j]`` is the checkpoint's column feeding the new column ``j``, or -1 for
    a column of a new skill."""

    columns: dict[str, list[int]]
    skills_added: list[dict[str, Any]] = field(default_factory=list)

    @property
    def identity(self) -> bool:
        """The inputs are the checkpoint's, in its order (the optimiser state still fits)."""
        return all(cols == list(range(len(cols))) for cols in self.columns.values())

    @property
    def grown(self) -> bool:
        """Some input columns are new (a library without a skill one-hot grows none)."""
        return any(c < 0 for cols in self.columns.values() for c in cols)


def _label(skill: dict[str, Any]) -> str:
    return f"{skill.get('id')} ({skill.get('name')!r})"


def check_compatible(ckpt: dict, label: str, *, robot: str, env_config: dict,
                     ppo_config: dict, skills: list[dict[str, Any]], num_actions: int) -> None:
    """Refuse a checkpoint whose policy cannot be continued by this job (InitError)."""
    if ckpt["robot"] != robot:
        raise InitError(f"{label} was trained on robot {ckpt['robot']}; this job trains {robot}")
    old_env = ckpt["env_config"]
    for key, what in (("root", "root mode"), ("action_mode", "action mode")):
        if old_env.get(key) != env_config.get(key):
            raise InitError(f"{label} was trained with {what} {old_env.get(key)!r}; this job "
                            f"uses {env_config.get(key)!r}")
    old_ppo = ckpt["ppo_config"]
    for key in ("actor_hidden_dims", "critic_hidden_dims", "activation"):
        if old_ppo.get(key) != ppo_config.get(key):
            raise InitError(f"{label} has ppo {key} {old_ppo.get(key)}; this job asks for "
                            f"{ppo_config.get(key)} (the network size must be the same)")
    if int(ckpt["num_actions"]) != int(num_actions):
        raise InitError(f"{label} has {ckpt['num_actions']} actions; robot {robot} now has "
                        f"{num_actions}")
    old = ckpt.get("skills") or []
    if any(s.get("id") is None for s in old + skills):
        raise InitError(f"{label}: skills without ids cannot be matched (skills are mapped by "
                        "id)")
    new_ids = {s["id"] for s in skills}
    missing = [s for s in old if s["id"] not in new_ids]
    if missing:
        raise InitError(f"{label} was trained on skill(s) {', '.join(map(_label, missing))} "
                        "that this job lacks (a continued job keeps every skill of its "
                        "checkpoint)")


def plan(ckpt: dict, label: str, layout: dict[str, list[tuple[str, int]]],
         skills: list[dict[str, Any]]) -> InitPlan:
    """The column map from the checkpoint's observation layout to the job's (InitError where
    a term or a size differs other than the skill one-hot)."""
    old_ids = [s["id"] for s in ckpt.get("skills") or []]
    new_ids = [s["id"] for s in skills]
    columns: dict[str, list[int]] = {}
    for group in GROUPS:
        old = [(str(n), int(k)) for n, k in ckpt["obs_layout"][group]]
        new = [(str(n), int(k)) for n, k in layout[group]]
        if [n for n, _ in old] != [n for n, _ in new]:
            raise InitError(f"{label} has {group} observation terms {[n for n, _ in old]}; "
                            f"this job's are {[n for n, _ in new]}")
        cols: list[int] = []
        start = 0
        for (name, size), (_, new_size) in zip(old, new, strict=True):
            if name == ONEHOT:
                if size != len(old_ids) or new_size != len(new_ids):
                    raise InitError(f"{label}: its {ONEHOT} block does not match its skills")
                cols += [start + old_ids.index(i) if i in old_ids else -1 for i in new_ids]
            elif size != new_size:
                raise InitError(f"{label} has {group} term {name} of size {size}; this job's "
                                f"is {new_size}")
            else:
                cols += list(range(start, start + size))
            start += size
        if start != int(ckpt["obs_dims"][group]):
            raise InitError(f"{label}: its {group} layout does not add up to its inputs")
        columns[group] = cols
    added = [{"id": s["id"], "name": s.get("name")} for s in skills if s["id"] not in old_ids]
    return InitPlan(columns=columns, skills_added=added)


def grow_state(state: dict[str, torch.Tensor], columns: list[int]) -> dict[str, torch.Tensor]:
    """An MLPModel state dict with its inputs remapped: new columns (-1) get zero first-layer
    weights and a mean-0 / variance-1 normaliser; the rest are copied from their source."""
    cols = torch.tensor(columns, dtype=torch.long)
    have = cols >= 0
    out = dict(state)
    w = state[FIRST_LAYER]
    grown = torch.zeros(w.shape[0], len(columns), dtype=w.dtype)
    grown[:, have] = w[:, cols[have]]
    out[FIRST_LAYER] = grown
    for key in NORM:
        if key not in state:
            continue
        old = state[key]
        fill = 0.0 if key.endswith("_mean") else 1.0
        new = torch.full((old.shape[0], len(columns)), fill, dtype=old.dtype)
        new[:, have] = old[:, cols[have]]
        out[key] = new
    return out
