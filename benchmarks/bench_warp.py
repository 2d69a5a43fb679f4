"""Physics speed of the ``mjwarp`` backend on warp's CPU device next to the C backend, same run.

Both backends step the same floating humanoid scene (the training model of
``skills.env.backend.build_model``: PD servos, the task's sensors) with ``--envs`` envs from the
same start under the same PD targets; one env-step is one control step (decimation 4 physics
steps of 5 ms). The C backend uses MuJoCo's rollout thread pool on all cores; the warp backend
runs warp's CPU device, which launches every kernel over the worlds one after another: it
exists to check the warp backend's correctness without a GPU, and is expected to be far
slower (on a CUDA device the same code runs the substeps as one CUDA graph). Rates are the best
of ``--repeats`` alternating runs; the first warp step (kernel load, or compile when the cache
is cold) is timed apart.

    python benchmarks/bench_warp.py [--envs 16] [--steps 20] [--repeats 3]

Writes ``benchmarks/results/bench_warp-<commit>.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _commit() -> str:
    out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                         capture_output=True, text=True)
    return out.stdout.strip() or "unknown"


def _backends(n: int):
    from skills.env.backend import MujocoBackend, build_model
    from skills.env.warp_backend import WarpBackend
    from skills.robots import get_robot
    from skills.robots.scene import build_scene_spec

    robot = get_robot("humanoid")
    spec = build_scene_spec(robot, None, timestep=0.005)
    objects = {"body": list(robot.body_names),
               "site": [next(iter(robot.interaction_links.values()))],
               "self_contacts": [(robot.root_body, robot.root_body)]}
    model, layout = build_model(robot, spec, objects)
    var = np.zeros(n, dtype=int)
    c = MujocoBackend([model], var, layout, robot, 4, nthread=os.cpu_count() or 1)
    t0 = time.perf_counter()
    w = WarpBackend([model], var, layout, robot, 4)
    init_s = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    jp = robot.default_joint_pos + rng.uniform(-0.02, 0.02, (n, robot.num_joints))
    rp = np.tile([0.0, 0.0, robot.default_root_height + 0.02], (n, 1))
    rq = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    st, mo = c.make_states(jp, np.zeros_like(jp), rp, rq, np.zeros((n, 3)), np.zeros((n, 3)))
    rows = (st, c.sensors_of(st, mo), mo)
    amp = rng.uniform(-0.1, 0.1, (n, robot.num_joints))
    return robot, c, w, rows, amp, init_s


def _rate(backend, robot, rows, amp, steps: int) -> float:
    n = len(amp)
    backend.set_rows(np.arange(n), *rows)
    t0 = time.perf_counter()
    for k in range(steps):
        backend.step((robot.default_joint_pos + amp * np.sin(0.2 * k)).astype(np.float32))
    return n * steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--steps", type=int, default=20, help="control steps per warp run (the C "
                    "backend runs 10x as many, for a stable clock)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    robot, c, w, rows, amp, init_s = _backends(args.envs)
    t0 = time.perf_counter()
    _rate(w, robot, rows, amp, 1)
    first_s = time.perf_counter() - t0
    c_rates, w_rates = [], []
    for _ in range(args.repeats):
        c_rates.append(_rate(c, robot, rows, amp, 10 * args.steps))
        w_rates.append(_rate(w, robot, rows, amp, args.steps))
    out = {
        "commit": _commit(), "robot": robot.name, "envs": args.envs, "steps": args.steps,
        "repeats": args.repeats, "cpus": os.cpu_count(),
        "c_env_steps_per_s": max(c_rates), "warp_cpu_env_steps_per_s": max(w_rates),
        "ratio_warp_to_c": max(w_rates) / max(c_rates),
        "warp_init_s": init_s, "warp_first_step_s": first_s,
        "c_rates": c_rates, "warp_rates": w_rates,
    }
    c.close()
    w.close()
    path = ROOT / "benchmarks" / "results" / f"bench_warp-{out['commit']}.json"
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps({k: v for k, v in out.items() if not k.endswith("_rates")}, indent=2))
    print(f"wrote {path.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
