"""mj_step/s of the studio humanoid against the Unitree G1 (the baseline), both standing at the
default pose under their own PD control on a floor, one thread, timestep 0.005 s.

Run: .venv/bin/python benchmarks/bench_robots.py [--seconds 20]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import mujoco

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from skills.robots import get_robot  # noqa: E402
from skills.robots.scene import build_scene_model  # noqa: E402


def stand_once(robot, model, data, seconds: float) -> dict:
    steps = int(seconds / model.opt.timestep)
    early = int(0.8 / model.opt.timestep)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    data.ctrl[:] = robot.default_joint_pos
    mujoco.mj_forward(model, data)
    z0 = float(data.qpos[2])
    fell_at, ncon, early_rate = None, 0, 0.0
    t0 = time.perf_counter()
    for i in range(steps):
        mujoco.mj_step(model, data)
        ncon += data.ncon
        if i + 1 == early:
            early_rate = early / (time.perf_counter() - t0)
        if fell_at is None and data.qpos[2] < z0 - 0.1:
            fell_at = (i + 1) * model.opt.timestep
    return {"steps_per_s": steps / (time.perf_counter() - t0), "early_steps_per_s": early_rate,
            "pelvis_drop_m": z0 - float(data.qpos[2]), "fell_at_s": fell_at,
            "contacts": ncon / steps, "nv": model.nv,
            "realtime_x": steps / (time.perf_counter() - t0) * model.opt.timestep}


def stand_all(names: list[str], seconds: float, repeats: int) -> list[dict]:
    """Interleaved repeats (robot A, robot B, A, B, ...), best rate per robot: on a shared
    machine the load changes between runs, interleaving keeps the ratio fair."""
    setups = {}
    for n in names:
        robot = get_robot(n)
        model = build_scene_model(robot)
        setups[n] = (robot, model, mujoco.MjData(model))
    best: dict[str, dict] = {}
    for _ in range(repeats):
        for n in names:
            r = stand_once(*setups[n], seconds)
            b = best.setdefault(n, dict(r, robot=n))
            b["steps_per_s"] = max(b["steps_per_s"], r["steps_per_s"])
            b["early_steps_per_s"] = max(b["early_steps_per_s"], r["early_steps_per_s"])
            b["realtime_x"] = max(b["realtime_x"], r["realtime_x"])
    return [best[n] for n in names]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    rows = stand_all(["humanoid", "g1"], args.seconds, args.repeats)
    base, base_early = rows[1]["steps_per_s"], rows[1]["early_steps_per_s"]
    print(f"{'robot':10s} {'nv':>4s} {'mj_step/s':>10s} {'vs g1':>6s} {'first 0.8 s':>11s} "
          f"{'vs g1':>6s} {'x realtime':>10s} {'contacts':>8s} {'pelvis drop m':>13s} "
          f"{'fell at s':>9s}")
    for r in rows:
        fell = "-" if r["fell_at_s"] is None else f"{r['fell_at_s']:.2f}"
        print(f"{r['robot']:10s} {r['nv']:4d} {r['steps_per_s']:10.0f} "
              f"{r['steps_per_s'] / base:6.2f} {r['early_steps_per_s']:11.0f} "
              f"{r['early_steps_per_s'] / base_early:6.2f} {r['realtime_x']:10.1f} "
              f"{r['contacts']:8.1f} {r['pelvis_drop_m']:13.3f} {fell:>9s}")


if __name__ == "__main__":
    main()
