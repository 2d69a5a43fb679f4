"""Which checkpoint of a run is best, by the deterministic probe stored with it
(``skills.train.probe``; a train job's checkpoint meta carries its ``eval/*`` figures).

Torch-free, so the API's services rank checkpoints without loading the training stack."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, TypeVar

T = TypeVar("T")


def probe_rank(meta: dict[str, Any] | None, iteration: int = 0
               ) -> tuple[float, float, float, float, int] | None:
    """A checkpoint's place by its probe (higher is better), None without one: the object
    skills' own success rule first where the probe has it (a pickup lifts the ball), then SR,
    fewer falls, a smaller target error, and the later iteration on a tie. Why: a policy's
    deterministic quality swings between probes while PPO goes on (a floating-base pickup read
    SR 0.94 at iteration 100 and 0.02 at the end), so the last checkpoint is not the one a
    coach wants."""
    meta = meta or {}
    sr = meta.get("eval/success_rate")
    if not isinstance(sr, int | float):
        return None

    def num(key: str, default: float) -> float:
        v = meta.get(key)
        return float(v) if isinstance(v, int | float) else default

    return (num("eval/object_success_rate", float(sr)), float(sr),
            -num("eval/fall_rate", 0.0), -num("eval/target_error_m", 0.0), int(iteration))


def best_by_probe(items: Iterable[tuple[dict[str, Any] | None, int, T]]) -> T | None:
    """The item of the best ``probe_rank`` among ``(meta, iteration, item)``; None where none
    was evaluated."""
    ranked = [(k, i, item) for i, (meta, it, item) in enumerate(items)
              if (k := probe_rank(meta, it)) is not None]
    return max(ranked, key=lambda r: (r[0], r[1]))[2] if ranked else None
