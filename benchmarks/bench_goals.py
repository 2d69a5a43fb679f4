"""Goal sampling speed: skills.goals.sample_truncated_offsets (whitened-ball rejection at
confidence >= 0.3, inverse-CDF radius below) against the baseline of naive rejection sampling
(numpy multivariate_normal draws, Mahalanobis test, redraw the rest) at the same confidence, in
the same run. Also workspace_coverage timing.

    .venv/bin/python benchmarks/bench_goals.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from skills.goals import (  # noqa: E402
    GoalRegion,
    confidence_region,
    sample_truncated_offsets,
    workspace_coverage,
)


def rejection(region: GoalRegion, n: int, rng: np.random.Generator) -> np.ndarray:
    cov = region.cov
    inv = np.linalg.inv(cov)
    k2 = region.chi2_radius2
    out = np.empty((0, 3))
    while len(out) < n:
        x = rng.multivariate_normal(np.zeros(3), cov, size=n)
        keep = np.einsum("ij,jk,ik->i", x, inv, x) <= k2
        out = np.concatenate([out, x[keep]])
    return region.offset_mean + out[:n]


def bench(fn, *args, repeat: int = 5) -> float:  # type: ignore[no-untyped-def]
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn(*args)
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    rng = np.random.default_rng(0)
    print("| confidence | n | studio (ms) | naive rejection (ms) | speed-up |")
    print("|---|---|---|---|---|")
    for conf in (0.1, 0.5, 0.95, 0.99):
        region = GoalRegion(offset_std=[0.1, 0.2, 0.05], confidence=conf)
        for n in (4096, 262144):
            a = bench(sample_truncated_offsets, region, n, rng)
            b = bench(rejection, region, n, rng)
            print(f"| {conf} | {n} | {a * 1e3:.2f} | {b * 1e3:.2f} | {b / a:.2f}x |")
    regions = [confidence_region([x, 0, 1], GoalRegion()) for x in np.linspace(-1, 1, 8)]
    t = bench(workspace_coverage, regions, [[-1.2, -0.4, 0.6], [1.2, 0.4, 1.4]], 64)
    print(f"\nworkspace_coverage, 8 regions, 64^3 grid: {t * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
