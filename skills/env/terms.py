"""Term declarations: a reward, observation, termination or outcome term is a pure function of
the step context (a dict of batched tensors, ``docs/environment.md``) and its parameters,
declared once in the env configuration with its name (mjlab's manner).

Declarations are data: they travel in checkpoints as ``{"func": "module:name", ...}`` and are
resolved again on load, but only to functions that a ``@term`` decorator marked (a checkpoint
cannot name an arbitrary callable). Bound to an environment they become ``Term`` tuples,
which the compiled step specialises on (names, functions and parameter values are constants).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple, TypeVar

import torch

Context = dict[str, Any]
TermFn = Callable[..., torch.Tensor]
F = TypeVar("F", bound=Callable[..., Any])
_MARK = "__studio_term__"


def term(fn: F) -> F:
    """Mark a function as an env term (a checkpoint may name it)."""
    setattr(fn, _MARK, True)
    return fn


def func_name(fn: TermFn) -> str:
    return f"{fn.__module__}:{fn.__qualname__}"


def resolve(name: str | TermFn) -> TermFn:
    """A term function from its ``module:name`` (or the function itself)."""
    if callable(name):
        if not getattr(name, _MARK, False):
            raise ValueError(f"{func_name(name)} is not declared as an env term (@term)")
        return name
    module, _, attr = str(name).partition(":")
    if not module or not attr:
        raise ValueError(f"term function {name!r} is not of the form 'module:name'")
    try:
        fn = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"term function {name!r} not found ({exc})") from exc
    return resolve(fn)


@dataclass
class TermCfg:
    """One declared term: the function and its keyword parameters (plain numbers)."""

    func: TermFn
    params: dict[str, Any] = field(default_factory=dict)


@dataclass
class RewardTermCfg(TermCfg):
    """A reward term, summed as ``weight * value * step_dt``; penalties have negative weights."""

    weight: float = 1.0


@dataclass
class TerminationTermCfg(TermCfg):
    """An early termination (a fall: the episode ends and counts as failed). ``roots`` are
    the root modes it applies to (a pinned pelvis cannot fall over)."""

    roots: tuple[str, ...] = ("floating", "fixed")


@dataclass
class ObservationTermCfg(TermCfg):
    """One block of an observation group; its size is the width of what it returns."""


@dataclass
class OutcomeTermCfg(TermCfg):
    """A value recorded when a motion ends (a success rule, an error): [N] or [N, k];
    ``kind`` "bool" values are returned as booleans by ``TaskEnv.pop_completed``."""

    kind: str = "float"


class Term(NamedTuple):
    """A declaration bound for the step: hashable, so compiled code specialises on it."""

    name: str
    func: TermFn
    params: tuple[tuple[str, Any], ...]
    weight: float = 0.0
    kind: str = "float"

    def __call__(self, ctx: Context) -> torch.Tensor:
        return self.func(ctx, **dict(self.params))


def bind(name: str, cfg: TermCfg) -> Term:
    weight = float(getattr(cfg, "weight", 0.0))
    # hashable parameters (a list from JSON becomes a tuple): the step specialises on them
    params = tuple(sorted((k, tuple(v) if isinstance(v, list) else v)
                          for k, v in cfg.params.items()))
    return Term(name, resolve(cfg.func), params, weight, getattr(cfg, "kind", "float"))


def term_to_dict(cfg: TermCfg) -> dict[str, Any]:
    out: dict[str, Any] = {"func": func_name(resolve(cfg.func)), "params": dict(cfg.params)}
    for extra in ("weight", "roots", "kind"):
        if hasattr(cfg, extra):
            value = getattr(cfg, extra)
            out[extra] = list(value) if isinstance(value, tuple) else value
    return out


def term_from_dict(cls: type[TermCfg], d: dict[str, Any]) -> TermCfg:
    known = {"func", "params", "weight", "roots", "kind"}
    unknown = set(d) - known
    if unknown:
        raise ValueError(f"unknown {cls.__name__} keys: {sorted(unknown)}")
    kwargs = {k: v for k, v in d.items() if k != "func"}
    if "roots" in kwargs:
        kwargs["roots"] = tuple(kwargs["roots"])
    if "params" in kwargs:
        kwargs["params"] = dict(kwargs["params"])
    return cls(func=resolve(d["func"]), **kwargs)
