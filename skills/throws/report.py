"""What a set of throws says: hit rate, misses by reason, prediction error; the replay's
predicted path."""

from __future__ import annotations

from typing import Any

import numpy as np

from skills.planner.ballistics import calibrated, predict
from skills.planner.filter import BallFilter
from skills.skill import Skill
from skills.throws.config import MISS_REASONS, TTC_BINS


def summarize(outcomes: list[dict[str, Any]], skills: list[Skill]) -> dict[str, Any]:
    """Hit rate, the seed's SR (the link within tolerance of its target), contact error, the
    chosen-skill histogram, prediction error by time to contact, and the misses' reasons."""
    n = max(1, len(outcomes))
    hits = [o for o in outcomes if o["hit"]]
    errs = [o["contact_error_m"] for o in hits if o["contact_error_m"] is not None]
    chosen = {s.name: 0 for s in skills}
    chosen["none"] = 0
    for o in outcomes:
        chosen[o["skill"] or "none"] += 1
    misses = {r: 0 for r in MISS_REASONS}
    for o in outcomes:
        if not o["hit"]:
            misses[o["miss_reason"]] = misses.get(o["miss_reason"], 0) + 1
    pe = [e for o in outcomes for e in o["prediction_errors"]]
    bins = []
    for a, b in zip(TTC_BINS[:-1], TTC_BINS[1:], strict=True):
        sel = [e for t, e in pe if a <= t < b]
        bins.append({"ttc_from_s": a, "ttc_to_s": b, "n": len(sel),
                     "mean_m": float(np.mean(sel)) if sel else None,
                     "p90_m": float(np.percentile(sel, 90)) if sel else None})
    locked = [o for o in outcomes if o["skill"] is not None]
    return {"throws": len(outcomes), "hit_rate": len(hits) / n,
            **aimed_summary(outcomes, skills),
            "sr": float(np.mean([o["target_met"] for o in locked])) if locked else 0.0,
            "fall_rate": float(np.mean([o["fallen"] for o in outcomes])) if outcomes else 0.0,
            "contact_error_mean_m": float(np.mean(errs)) if errs else None,
            "chosen": chosen, "misses": misses, "prediction_error_by_ttc": bins}


def aimed_summary(outcomes: list[dict[str, Any]], skills: list[Skill]) -> dict[str, Any]:
    """Where a library's selection matters: per skill aimed at, how many throws and the hit
    rate, and the share of the locked throws whose chosen skill is the one aimed at (None when
    no throw was aimed at a skill: the launcher drew them by direction)."""
    aimed = [o for o in outcomes if o.get("aimed_skill") is not None]
    by_skill = {}
    for s in skills:
        mine = [o for o in aimed if o["aimed_skill"] == s.name]
        rate = float(np.mean([o["hit"] for o in mine])) if mine else None
        by_skill[s.name] = {"throws": len(mine), "hit_rate": rate}
    locked = [o for o in aimed if o["skill"] is not None]
    return {"by_aimed_skill": by_skill,
            "chose_aimed": float(np.mean([o["skill"] == o["aimed_skill"] for o in locked]))
            if locked else None}


def predicted_path(fixes: list[tuple[float, list[float] | None]], ball: dict[str, Any],
                   timestep: float, until: float, horizon: float = 2.0) -> dict[str, Any]:
    """The filter's estimate over the fixes up to ``until`` and its predicted flight (the
    replay draws them)."""
    f = BallFilter(calibrated(ball, timestep))
    for t, z in fixes:
        if t > until:
            break
        f.update(t, None if z is None else np.asarray(z))
    if not f.ready:
        return {"estimate": None, "path": [], "bounces": []}
    fl = predict(f.x[:3], f.x[3:], f.t, f.model, horizon)
    ts = np.linspace(f.t, f.t + horizon, 60)
    return {"estimate": f.position.tolist(), "path": fl.at(ts).tolist(),
            "bounces": [p.tolist() for _, p in fl.bounces]}
