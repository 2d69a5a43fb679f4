"""Incoming-ball planner speed: one tracker fix through ``skills.planner.filter.BallFilter``
plus the 2 s predicted flight (target < 0.2 ms; a 240 Hz tracker leaves 4.2 ms), against the
baseline of the textbook filter (dense 6x6 F P F^T + Q and a 3x3 inverse) in the same run; and
one planner step (closest approach and feasibility for each skill of a two-skill library).

    .venv/bin/python benchmarks/bench_planner.py [--fixes 5000] [--out benchmarks/results]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from skills.goals import GoalRegion, confidence_region  # noqa: E402
from skills.planner.ballistics import BallModel, calibrated, predict  # noqa: E402
from skills.planner.filter import BallFilter, FilterConfig  # noqa: E402
from skills.planner.select import Planner, SkillOption  # noqa: E402

BALL = {"kind": "ball", "radius": 0.12, "mass": 0.6, "restitution": 0.8, "friction": 0.8}
RATE = 240.0


class DenseFilter:
    """The baseline: the same model as ``BallFilter`` written with full 6x6 matrices."""

    def __init__(self, model: BallModel, cfg: FilterConfig) -> None:
        self.model, self.cfg = model, cfg
        self.t: float | None = None
        self.x = np.zeros(6)
        self.P = np.eye(6)

    def update(self, t: float, z: np.ndarray) -> None:
        if self.t is None:
            self.t, self.x = t, np.concatenate([z, np.zeros(3)])
            self.P = np.diag([self.cfg.meas_std ** 2] * 3 + [self.cfg.init_vel_std ** 2] * 3)
            return
        dt, q, g = t - self.t, self.cfg.accel_psd, self.model.gravity
        F = np.eye(6)
        F[:3, 3:] = dt * np.eye(3)
        Q = np.zeros((6, 6))
        Q[:3, :3] = q * dt ** 3 / 3 * np.eye(3)
        Q[:3, 3:] = Q[3:, :3] = q * dt ** 2 / 2 * np.eye(3)
        Q[3:, 3:] = q * dt * np.eye(3)
        u = np.array([0, 0, -0.5 * g * dt * dt, 0, 0, -g * dt])
        self.x = F @ self.x + u
        self.P = F @ self.P @ F.T + Q
        H = np.hstack([np.eye(3), np.zeros((3, 3))])
        S = H @ self.P @ H.T + self.cfg.meas_std ** 2 * np.eye(3)
        K = self.P @ H.T @ np.linalg.inv(S)
        self.x = self.x + K @ (z - H @ self.x)
        self.P = (np.eye(6) - K @ H) @ self.P
        self.t = t

    def flight(self, horizon: float):  # type: ignore[no-untyped-def]
        return predict(self.x[:3], self.x[3:], self.t, self.model, horizon)


def fixes(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A 6 m/s throw from 7 m, sampled at 240 Hz with 3 mm noise (repeated flights)."""
    t = np.arange(n) / RATE
    s = t % 1.0
    p = np.stack([7.0 - 6.0 * s, 0.1 * s, 1.5 + 2.0 * s - 4.905 * s * s], 1)
    return t, p + rng.normal(0, 0.003, p.shape)


def per_fix_us(filt, t: np.ndarray, z: np.ndarray, horizon: float) -> float:  # type: ignore[no-untyped-def]
    start = time.perf_counter()
    for i in range(len(t)):
        filt.update(float(t[i]), z[i])
        filt.flight(horizon)
    return (time.perf_counter() - start) / len(t) * 1e6


def planner_step_us(n: int, t: np.ndarray, z: np.ndarray, model: BallModel) -> float:
    region = GoalRegion(offset_std=np.full(3, 0.06))
    opts = [SkillOption(name=k, contact=np.array([0.4, y, 1.0]), lead_s=0.6,
                        region=confidence_region(np.array([0.4, y, 1.0]), region))
            for k, y in (("forehand", -0.5), ("backhand", 0.5))]
    planner = Planner(opts)
    filt = BallFilter(model)
    start = time.perf_counter()
    for i in range(n):
        filt.update(float(t[i]), z[i])
        if i % 240 == 0:
            planner.reset()
        planner.step(filt.flight(2.0), float(t[i]))
    return (time.perf_counter() - start) / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fixes", type=int, default=5000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args()
    model = calibrated(BALL, 0.005)
    t, z = fixes(args.fixes, np.random.default_rng(0))
    best: dict[str, float] = {}
    for _ in range(args.rounds):  # interleaved rounds, the best of each (a noisy machine)
        for name, fn in (("filter", lambda: per_fix_us(BallFilter(model), t, z, 2.0)),
                         ("dense_baseline",
                          lambda: per_fix_us(DenseFilter(model, FilterConfig()), t, z, 2.0)),
                         ("planner_step", lambda: planner_step_us(args.fixes, t, z, model))):
            best[name] = min(best.get(name, float("inf")), fn())
    budget = 1e6 / RATE
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True, cwd=ROOT).stdout.strip()
    result = {"commit": commit, "fixes": args.fixes,
              "filter_update_plus_2s_prediction_us": best["filter"],
              "dense_baseline_us": best["dense_baseline"],
              "speedup_vs_dense": best["dense_baseline"] / best["filter"],
              "planner_step_two_skills_us": best["planner_step"],
              "share_of_240hz_budget": best["planner_step"] / budget}
    print(json.dumps(result, indent=2))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"bench_planner-{commit}.json").write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
