"""TaskNPoint's two ablations (section 6), each a sequence of bench_learning runs.

``--study window``: the target reward spread over 1, 3, 9, 27 frames and the whole motion (0)
around the contact frame (``bench_learning --reward-window``), with the paper's per-frame
target kernel by default (``--target-reward per-frame``; ``closest`` sweeps the project's
closest-approach terms instead). The paper: one frame converges, more frames degrade the
targeting, many collapse to pure imitation.

``--study offset``: the goal region's mean moved 0, 5, 10, 20, 40 cm from the nominal contact
along the link's horizontal direction of travel (``bench_learning --target-shift``), training
and evaluation both on the shifted region. The paper: tolerated up to some offset, then
training stops converging.

Every run is evaluated at the demonstrated contact time (``contact_error_mean_m``,
``contact_sr``), the same measure for every width. Runs go one after another (a subprocess
each), with the shared settings passed through; a run whose result file exists already is
skipped, so an interrupted study resumes. Then ``<study>-ablation-<commit>.png`` (contact
error and SR against the swept value; for the offset also the iterations to converge,
``tables.iterations_to_converge``) and ``<study>-ablation-<commit>.json`` are written to --out.

    python benchmarks/bench_ablation.py --study window --task forehand --iterations 300
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import bench_learning  # noqa: E402 - the sibling benchmark, found through HERE
import tables  # noqa: E402

STUDIES: dict[str, dict[str, Any]] = {
    "window": {"flag": "--reward-window", "values": [1, 3, 9, 27, 0], "type": int,
               "target_reward": "per-frame", "label": "window (frames, 0 = whole motion)"},
    "offset": {"flag": "--target-shift", "values": [0, 5, 10, 20, 40], "type": float,
               "target_reward": "closest", "label": "goal mean offset (cm)"},
}
# the learning settings that converge on each task (benchmarks/RESULTS-train.md); a task
# without an entry runs bench_learning's defaults
PRESETS: dict[str, dict[str, Any]] = {
    "forehand": {"init_std": 0.3, "num_envs": 128, "hidden": [256, 128, 64],
                 "residual_scale": 0.2, "desired_kl": 0.05, "compile": True,
                 "solver": [10, 20]},
}
PASSED = ("init_std", "num_envs", "hidden", "residual_scale", "desired_kl", "solver",
          "eval_episodes", "steps_per_env")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--study", choices=sorted(STUDIES), required=True)
    p.add_argument("--task", choices=sorted(bench_learning.TASKS), default="forehand")
    p.add_argument("--values", type=float, nargs="+", default=None,
                   help="the swept values (default: the study's)")
    p.add_argument("--iterations", type=int, default=None)
    p.add_argument("--minutes", type=float, default=None)
    p.add_argument("--seed", type=int, nargs="+", default=[0], help="one run per seed")
    p.add_argument("--target-reward", choices=["closest", "per-frame"], default=None,
                   help="default: per-frame for the window study, closest for the offset")
    p.add_argument("--init-std", type=float, default=None)
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--hidden", type=int, nargs="+", default=None)
    p.add_argument("--residual-scale", type=float, default=None)
    p.add_argument("--desired-kl", type=float, default=None)
    p.add_argument("--solver", type=int, nargs=2, default=None)
    p.add_argument("--compile", action=argparse.BooleanOptionalAction, default=None)
    p.add_argument("--eval-episodes", type=int, default=None)
    p.add_argument("--steps-per-env", type=int, default=None)
    p.add_argument("--no-preset", action="store_true",
                   help="bench_learning's defaults instead of the task's PRESETS")
    p.add_argument("--out", default=str(HERE / "results"))
    p.add_argument("--dry-run", action="store_true", help="print the runs, run nothing")
    return p


def _arg(flag: str, value: Any) -> list[str]:
    if isinstance(value, bool):
        return [flag] if value else []
    if isinstance(value, list | tuple):
        return [flag, *(str(v) for v in value)]
    return [flag, str(value)]


def run_args(args: argparse.Namespace, value: float, seed: int) -> list[str]:
    """The bench_learning arguments of one run of the study."""
    study = STUDIES[args.study]
    preset = {} if args.no_preset else dict(PRESETS.get(args.task, {}))
    argv = ["--task", args.task, "--seed", str(seed), "--out", args.out]
    for key in ("iterations", "minutes"):
        if getattr(args, key) is not None:
            argv += _arg(f"--{key}", getattr(args, key))
    for key in PASSED:
        v = getattr(args, key)
        v = preset.get(key) if v is None else v
        if v is not None:
            argv += _arg("--" + key.replace("_", "-"), v)
    compile_ = preset.get("compile", False) if args.compile is None else args.compile
    argv += _arg("--compile", compile_)
    argv += ["--target-reward", args.target_reward or study["target_reward"]]
    argv += [study["flag"], f"{study['type'](value):g}"]
    return argv


def result_path(argv: list[str]) -> Path:
    """Where bench_learning writes this run's result at the checkout's current commit."""
    ns = bench_learning.build_parser().parse_args(argv)
    return Path(ns.out) / f"{bench_learning.run_stem(ns)}.json"


def run_study(args: argparse.Namespace) -> dict[str, Any]:
    """Run (or reuse) every value and seed; returns the study's summary rows."""
    study = STUDIES[args.study]
    values = args.values if args.values is not None else study["values"]
    rows: list[dict[str, Any]] = []
    for value in values:
        for seed in args.seed:
            argv = run_args(args, value, seed)
            path = result_path(argv)
            cmd = [sys.executable, str(HERE / "bench_learning.py"), *argv]
            if args.dry_run:
                print(("skip (exists) " if path.exists() else "") + " ".join(cmd))
                continue
            if path.exists():
                print(f"{args.study} {value:g} seed {seed}: {path.name} exists, skipped",
                      flush=True)
            else:
                print(f"{args.study} {value:g} seed {seed}: running -> {path.name}", flush=True)
                proc = subprocess.run(cmd, capture_output=True, text=True)
                if proc.returncode != 0:
                    sys.stderr.write(proc.stdout[-4000:] + proc.stderr[-4000:])
                    raise SystemExit(f"bench_learning failed ({proc.returncode}): "
                                     + " ".join(cmd))
                written = [line[len("result: "):] for line in proc.stdout.splitlines()
                           if line.startswith("result: ")]
                if written:  # the commit may have moved during the run
                    path = Path(written[-1])
            rows.append(row_of(path, args.study, value, seed))
    return {"study": args.study, "task": args.task, "label": study["label"],
            "values": [float(v) for v in values], "seeds": list(args.seed), "rows": rows}


def row_of(path: Path, study: str, value: float, seed: int) -> dict[str, Any]:
    """One run's figures for the study's summary."""
    data = json.loads(path.read_text())
    s = data["summary"]
    return {"value": float(value), "seed": seed, "file": path.name, "commit": s.get("commit"),
            "dirty": bool(s.get("dirty", False)), "iterations": s.get("iterations"),
            "contact_error_mean_m": s.get("eval_contact_error_mean_m"),
            "contact_sr": s.get("eval_contact_sr"), "sr": s.get("eval_sr"),
            "gsr": s.get("eval_gsr"), "target_error_mean_m": s.get("eval_target_error_mean_m"),
            "fall_rate": s.get("eval_fall_rate"),
            "iterations_to_converge": tables.iterations_to_converge(data.get("history", []))}


def _num(x: Any) -> float:
    return float("nan") if x is None else float(x)


def plot(summary: dict[str, Any], path: Path) -> None:
    """Contact error and contact SR (and the window's own SR) against the swept value; for the
    offset also the iterations to converge. The whole window (0) is drawn last, at the right."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = summary["rows"]
    values = summary["values"]
    whole = summary["study"] == "window"
    # the x positions: the values in order, the whole motion (0) after the widest window
    order = sorted(values, key=lambda v: (whole and v == 0, v))
    pos = {v: i for i, v in enumerate(order)}
    names = [("whole" if whole and v == 0 else f"{v:g}") for v in order]
    panels = 3 if summary["study"] == "offset" else 2
    fig, ax = plt.subplots(1, panels, figsize=(5 * panels, 4))
    for r in rows:
        x = pos[r["value"]]
        ax[0].plot(x, 100 * _num(r["contact_error_mean_m"]), "o", color="C0")
        ax[1].plot(x, _num(r["contact_sr"]), "o", color="C0")
        ax[1].plot(x, _num(r["sr"]), "x", color="C1")
        if panels == 3:
            ax[2].plot(x, _num(r["iterations_to_converge"]), "o", color="C0")
    for v in order:  # the means over seeds
        sel = [r for r in rows if r["value"] == v]
        if sel:
            ax[0].plot(pos[v], 100 * _mean([r["contact_error_mean_m"] for r in sel]), "_",
                       ms=20, color="k")
            ax[1].plot(pos[v], _mean([r["contact_sr"] for r in sel]), "_", ms=20, color="k")
    ax[0].set_ylabel("error at the contact time (cm)")
    ax[1].set_ylabel("success rate")
    ax[1].plot([], [], "o", color="C0", label="at the contact time")
    ax[1].plot([], [], "x", color="C1", label="closest in the window")
    ax[1].legend()
    ax[1].set_ylim(-0.05, 1.05)
    if panels == 3:
        ax[2].set_ylabel("iterations to converge (missing: never)")
    for a in ax:
        a.set_xticks(range(len(order)), names)
        a.set_xlabel(summary["label"])
    fig.suptitle(f"{summary['task']} {summary['study']} ablation at {summary['commit']}")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _mean(xs: list[Any]) -> float:
    v = [float(x) for x in xs if x is not None and math.isfinite(float(x))]
    return sum(v) / len(v) if v else float("nan")


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.iterations is None and args.minutes is None and not args.dry_run:
        raise SystemExit("give a budget: --iterations N (comparable whatever the machine's "
                         "load) and/or --minutes M")
    Path(args.out).mkdir(parents=True, exist_ok=True)
    summary = run_study(args)
    if args.dry_run:
        return 0
    commits = [r["commit"] + ("-dirty" if r["dirty"] else "") for r in summary["rows"]]
    if len(set(commits)) > 1:
        print(f"warning: the runs span commits {sorted(set(commits))}", file=sys.stderr)
    # named by the commit of the newest run (the one the study finished at)
    summary["commit"] = commits[-1] if commits else bench_learning.git_commit()[0]
    out = Path(args.out)
    stem = f"{args.study}-ablation-{summary['commit']}"
    (out / f"{stem}.json").write_text(json.dumps(summary, indent=1))
    plot(summary, out / f"{stem}.png")
    print(json.dumps({k: v for k, v in summary.items() if k != "rows"}))
    for r in summary["rows"]:
        print(f"{r['value']:>6g} seed {r['seed']}: contact err "
              f"{100 * _num(r['contact_error_mean_m']):.1f} cm, contact SR "
              f"{_num(r['contact_sr']):.2f}, SR {_num(r['sr']):.2f}, converged at "
              f"{r['iterations_to_converge']}")
    print(f"wrote {out / stem}.json and .png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
