"""The README's learning tables, regenerated from the result files (never edited by hand).

Reads every ``benchmarks/results/*.json`` whose summary names its task, commit and seed (the
files bench_learning writes; older ones without a commit or seed are skipped, ``--verbose``
lists them) and renders three markdown tables:

- ``learning``: the runs without an ablation setting;
- ``window-ablation``: the runs with ``--reward-window`` (the width, the error at the contact
  time and the SR there);
- ``offset-ablation``: the runs with ``--target-shift`` (the offset, the same contact figures
  and the iterations to converge, ``iterations_to_converge``);
- ``sample-efficiency``: per task, the learning runs with evaluation probes, how many reached
  SR 0.8 and the env-steps and minutes it took, next to DeepMimic's published ~60 M samples
  per skill; the same as a figure, ``results/sample-efficiency.png`` (``--figure``).

Each table replaces what stands between ``<!-- table:NAME -->`` and ``<!-- /table:NAME -->``
in README.md; a table without its markers is not written. ``--print`` prints the tables,
``--check`` exits 1 when the README's tables differ from the result files'.

    python benchmarks/tables.py            # rewrite the marked tables in README.md
    python benchmarks/tables.py --check    # exit 1 if they are stale
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

import bench_learning  # noqa: E402 - the settings' defaults name the non-default ones

TABLES = ("learning", "window-ablation", "offset-ablation", "sample-efficiency")
DEEPMIMIC_SAMPLES = 60e6  # DeepMimic's published samples per skill (Peng et al. 2018)
CONVERGED_TOL_M = 0.1  # a training target error above this at the end: never converged


def iterations_to_converge(history: list[dict[str, Any]], tol: float = CONVERGED_TOL_M,
                           factor: float = 2.0) -> int | None:
    """The first iteration from which the training target error stays under ``factor`` times
    its final value (the median of the last tenth of the iterations); None when that final
    value is ``tol`` (the success tolerance) or more, where the run never converged."""
    its = [(int(h.get("iteration", i + 1)), float(h["target_error_m"]))
           for i, h in enumerate(history)
           if h.get("target_error_m") is not None and math.isfinite(float(h["target_error_m"]))]
    if not its:
        return None
    tail = sorted(e for _, e in its[-max(1, len(its) // 10):])
    final = tail[len(tail) // 2]
    if final >= tol:
        return None
    bound = factor * final
    first = None
    for it, err in its:
        if err >= bound:
            first = None
        elif first is None:
            first = it
    return first


def load_results(results: Path) -> tuple[list[dict[str, Any]], list[tuple[Path, str]]]:
    """The result files with a summary naming task, commit and seed (each as {path, summary,
    history}), and the skipped files with the reason."""
    rows: list[dict[str, Any]] = []
    skipped: list[tuple[Path, str]] = []
    for path in sorted(results.glob("*.json")):
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            skipped.append((path, f"unreadable: {exc}"))
            continue
        s = data.get("summary") if isinstance(data, dict) else None
        if not isinstance(s, dict) or "task" not in s:
            skipped.append((path, "not a learning result (no summary with a task)"))
            continue
        missing = [k for k in ("commit", "seed") if k not in s]
        if missing:
            skipped.append((path, f"written before results recorded {' and '.join(missing)}"))
            continue
        rows.append({"path": path, "summary": s, "history": data.get("history") or []})
    return rows, skipped


def _settings(s: dict[str, Any]) -> dict[str, Any]:
    return dict(s.get("settings") or {})


def _slug(s: dict[str, Any], without: str | None = None) -> str:
    settings = _settings(s)
    if without is not None:
        settings[without] = None
    slug = bench_learning.settings_slug(settings)
    return slug or "defaults"


def _cm(x: Any) -> str:
    return "-" if x is None else f"{100 * float(x):.1f}"


def _f(x: Any, spec: str) -> str:
    return "-" if x is None else format(float(x), spec)


def _commit(s: dict[str, Any]) -> str:
    return str(s["commit"]) + ("-dirty" if s.get("dirty") else "")


Column = tuple[str, Callable[[dict[str, Any]], str]]


def _base(swept: str | None) -> tuple[list[Column], list[Column]]:
    """The columns before and after the ablation's own."""
    head: list[Column] = [
        ("task", lambda r: r["summary"]["task"]),
        ("commit", lambda r: _commit(r["summary"])),
        ("settings", lambda r: _slug(r["summary"], swept)),
        ("seed", lambda r: str(r["summary"]["seed"])),
    ]
    tail: list[Column] = [
        ("iterations", lambda r: str(r["summary"].get("iterations", "-"))),
        ("minutes", lambda r: _f(r["summary"].get("train_minutes",
                                                  r["summary"].get("minutes")), ".1f")),
        ("env-steps/s", lambda r: _f(r["summary"].get("mean_env_steps_per_s"), ".0f")),
        ("eval SR", lambda r: _f(r["summary"].get("eval_sr"), ".2f")),
        ("GSR", lambda r: _f(r["summary"].get("eval_gsr"), ".2f")),
        ("error mean / p90 (cm)",
         lambda r: f"{_cm(r['summary'].get('eval_target_error_mean_m'))} / "
                   f"{_cm(r['summary'].get('eval_target_error_p90_m'))}"),
    ]
    return head, tail


FALLS: Column = ("falls", lambda r: _f(r["summary"].get("eval_fall_rate"), ".2f"))
CONTACT: list[Column] = [
    ("contact error (cm)", lambda r: _cm(r["summary"].get("eval_contact_error_mean_m"))),
    ("contact SR", lambda r: _f(r["summary"].get("eval_contact_sr"), ".2f")),
]


def _width(r: dict[str, Any]) -> str:
    w = _settings(r["summary"]).get("reward_window")
    return "whole" if w == 0 else str(w)


def _converged(r: dict[str, Any]) -> str:
    it = iterations_to_converge(r["history"])
    return "never" if it is None else str(it)


def _to_sr08(r: dict[str, Any]) -> str:
    """Sample efficiency: env-steps (millions) and minutes to the first evaluation probe at
    SR >= 0.8 (bench_learning ``to_success``); "not reached", or "-" for runs without probes."""
    s = r["summary"]
    if "to_sr08_env_steps" not in s:
        return "-"
    if s["to_sr08_env_steps"] is None:
        return "not reached"
    return f"{s['to_sr08_env_steps'] / 1e6:.1f} M / {float(s['to_sr08_minutes']):.1f} min"


def _lr_floor(r: dict[str, Any]) -> str:
    """The share of iterations whose learning rate sat at the adaptive schedule's floor: a
    run stuck there barely learns (the kick before desired_kl 0.05). From the summary (the
    whole run) where it has it, else from the history the file keeps."""
    share = r["summary"].get("lr_at_floor_share")
    if share is None:
        share = bench_learning.lr_at_floor_share(r["history"])
    return "-" if share is None else f"{share:.0%}"


def _rule(r: dict[str, Any]) -> str:
    """An object skill's success rule and its rate in the final evaluation ("-" without)."""
    s = r["summary"]
    rate, rule = s.get("eval_object_success_rate"), s.get("object_rule")
    return "-" if rate is None or rule in (None, "none") else f"{rule} {float(rate):.2f}"


def _best(r: dict[str, Any]) -> str:
    """The best probe's policy (bench_learning keeps it) on the final evaluation's targets:
    its iteration, SR (or the object rule) and falls; "-" where the file has none."""
    b = r["summary"].get("best_probe")
    if not b:
        return "-"
    rule = b.get("eval_object_success_rate")
    lead = f"rule {float(rule):.2f}" if rule is not None else f"SR {float(b['eval_sr']):.2f}"
    err = b.get("eval_target_error_mean_m")
    return (f"it {b['iteration']}: {lead}, {_cm(err)} cm, "
            f"falls {float(b['eval_fall_rate']):.2f}")


def columns(name: str) -> list[Column]:
    """The table's columns (header, cell of a result)."""
    if name == "learning":
        head, tail = _base(None)
        survival: Column = ("survival", lambda r: _f(r["summary"].get("survival_fraction"),
                                                     ".2f"))
        return head + tail + [FALLS, survival, ("object rule", _rule),
                              ("LR at floor", _lr_floor),
                              ("to SR 0.8 (env-steps / wall)", _to_sr08),
                              ("best probe's policy", _best)]
    if name == "window-ablation":
        head, tail = _base("reward_window")
        return head + [("window (frames)", _width)] + tail + CONTACT + [FALLS]
    if name == "offset-ablation":
        head, tail = _base("target_shift")
        offset: Column = ("offset (cm)",
                          lambda r: f"{float(_settings(r['summary'])['target_shift']):g}")
        return head + [offset] + tail + CONTACT + [FALLS, ("converged at", _converged)]
    raise ValueError(f"unknown table {name!r} (known: {list(TABLES)})")


def belongs(name: str, r: dict[str, Any]) -> bool:
    """Which table a result is a row of: the ablations by their setting, the rest learning."""
    st = _settings(r["summary"])
    window, shift = st.get("reward_window"), st.get("target_shift")
    if name == "window-ablation":
        return window is not None
    if name == "offset-ablation":
        return shift is not None
    return window is None and shift is None


def _order(name: str, r: dict[str, Any]) -> tuple:
    s = r["summary"]
    st = _settings(s)
    swept = {"window-ablation": "reward_window", "offset-ablation": "target_shift"}.get(name)
    value = float(st.get(swept) or 0) if swept else 0.0
    if name == "window-ablation" and value == 0:
        value = math.inf  # the whole motion after the widest window
    return (s["task"], _commit(s), _slug(s, swept), value, int(s["seed"]))


def render(name: str, rows: list[dict[str, Any]]) -> str:
    """The markdown table ``name`` of the results that belong to it."""
    if name == "sample-efficiency":
        return render_sample_efficiency(rows)
    cols = columns(name)
    mine = sorted((r for r in rows if belongs(name, r)), key=lambda r: _order(name, r))
    lines = ["| " + " | ".join(h for h, _ in cols) + " |",
             "|" + "|".join("---" for _ in cols) + "|"]
    lines += ["| " + " | ".join(cell(r) for _, cell in cols) + " |" for r in mine]
    return "\n".join(lines)


def probed_runs(rows: list[dict[str, Any]]) -> dict[tuple[str, str], list[dict[str, Any]]]:
    """Per task and settings, the learning runs that probed SR during training (those that
    carry ``to_sr08_env_steps``, reached or not), in the learning table's order."""
    out: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in sorted((r for r in rows if belongs("learning", r)),
                    key=lambda r: _order("learning", r)):
        if "to_sr08_env_steps" in r["summary"]:
            out.setdefault((r["summary"]["task"], _slug(r["summary"])), []).append(r)
    return out


def total_env_steps(s: dict[str, Any]) -> float | None:
    """The env-steps a run took in all (its mean rate over its training time)."""
    rate, minutes = s.get("mean_env_steps_per_s"), s.get("train_minutes")
    if rate is None or minutes is None:
        return None
    return float(rate) * float(minutes) * 60.0


def _median(xs: list[float]) -> float:
    xs = sorted(xs)
    n = len(xs)
    return xs[n // 2] if n % 2 else 0.5 * (xs[n // 2 - 1] + xs[n // 2])


def render_sample_efficiency(rows: list[dict[str, Any]]) -> str:
    """One row per task and settings: runs with probes (their seeds and commits), runs that
    reached SR 0.8, the median and fastest env-steps and the median minutes to it, and the
    median's share of DeepMimic's 60 M."""
    lines = ["| task | settings | runs with probes | reached SR 0.8 | env-steps to SR 0.8, median "
             "(fastest) | wall-clock, median | share of DeepMimic's 60 M |",
             "|---|---|---|---|---|---|---|"]
    for (task, slug), runs in probed_runs(rows).items():
        hit = [r["summary"] for r in runs if r["summary"]["to_sr08_env_steps"] is not None]
        if hit:
            steps = [float(s["to_sr08_env_steps"]) for s in hit]
            med = _median(steps)
            cells = [f"{med / 1e6:.1f} M ({min(steps) / 1e6:.1f} M)",
                     f"{_median([float(s['to_sr08_minutes']) for s in hit]):.1f} min",
                     f"{med / DEEPMIMIC_SAMPLES:.1%}"]
        else:
            cells = ["not reached", "-", "-"]
        lines.append(f"| {task} | {slug} | {len(runs)} | {len(hit)} | " + " | ".join(cells)
                     + " |")
    return "\n".join(lines)


def write_figure(rows: list[dict[str, Any]], path: Path) -> Path:
    """The sample-efficiency figure: per task, each probed run's env-steps (left) and minutes
    (right) to SR 0.8, filled where reached, a hollow marker at the run's whole budget where
    not (a lower bound), with DeepMimic's 60 M samples drawn across the left panel."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs: dict[str, list[dict[str, Any]]] = {}
    for (task, _), rs in probed_runs(rows).items():
        runs.setdefault(task, []).extend(rs)
    tasks = list(runs)
    fig, (ax_s, ax_t) = plt.subplots(1, 2, figsize=(10, 4))
    for i, task in enumerate(tasks):
        for j, r in enumerate(runs[task]):
            s = r["summary"]
            x = i + 0.08 * (j - (len(runs[task]) - 1) / 2)
            if s["to_sr08_env_steps"] is not None:
                ax_s.plot(x, float(s["to_sr08_env_steps"]), "o", color="C0")
                ax_t.plot(x, float(s["to_sr08_minutes"]), "o", color="C0")
            else:
                steps = total_env_steps(s)
                if steps is not None:
                    ax_s.plot(x, steps, "o", mfc="none", color="C3")
                ax_t.plot(x, float(s.get("train_minutes") or 0), "o", mfc="none", color="C3")
    ax_s.axhline(DEEPMIMIC_SAMPLES, color="k", ls="--", lw=1)
    ax_s.text(-0.4, DEEPMIMIC_SAMPLES * 1.15, "DeepMimic, ~60 M samples a skill", fontsize=8)
    ax_s.set_yscale("log")
    ax_s.set_ylabel("env-steps to SR 0.8")
    ax_t.set_ylabel("minutes to SR 0.8 (2 cores)")
    for ax in (ax_s, ax_t):
        ax.set_xticks(range(len(tasks)), tasks)
        ax.set_xlim(-0.6, max(len(tasks), 1) - 0.4)
        ax.grid(alpha=0.3)
    ax_t.plot([], [], "o", color="C0", label="reached (first probe at SR >= 0.8)")
    ax_t.plot([], [], "o", mfc="none", color="C3", label="not reached: the whole run")
    fig.legend(*ax_t.get_legend_handles_labels(), loc="lower center", ncol=2, fontsize=8)
    fig.suptitle("Sample efficiency: the learning runs with evaluation probes")
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90, metadata={"Software": None})
    plt.close(fig)
    return path


def _markers(name: str) -> re.Pattern[str]:
    return re.compile(rf"(<!-- table:{re.escape(name)} -->\n)(.*?)(<!-- /table:"
                      rf"{re.escape(name)} -->)", re.S)


def replace_tables(text: str, tables: dict[str, str]) -> tuple[str, list[str]]:
    """The README with each marked table replaced, and the names that had markers."""
    found = []
    for name, table in tables.items():
        pattern = _markers(name)
        if pattern.search(text):
            found.append(name)
            text = pattern.sub(lambda m, t=table: m.group(1) + t + "\n" + m.group(3), text)
    return text, found


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", default=str(HERE / "results"), help="the result files' folder")
    p.add_argument("--readme", default=str(ROOT / "README.md"))
    p.add_argument("--print", action="store_true", dest="print_",
                   help="print the tables instead of writing the README")
    p.add_argument("--check", action="store_true",
                   help="exit 1 if the README's marked tables are stale")
    p.add_argument("--verbose", action="store_true", help="list the skipped result files")
    p.add_argument("--figure", default=None,
                   help="where the sample-efficiency figure goes when the README is written "
                        "(default: RESULTS/sample-efficiency.png)")
    args = p.parse_args(argv)
    rows, skipped = load_results(Path(args.results))
    if args.verbose:
        for path, why in skipped:
            print(f"skipped {path.name}: {why}", file=sys.stderr)
    tables = {name: render(name, rows) for name in TABLES}
    if args.print_:
        for name, table in tables.items():
            print(f"<!-- table:{name} -->\n{table}\n<!-- /table:{name} -->\n")
        return 0
    readme = Path(args.readme)
    if not readme.exists():
        print(f"{readme} does not exist", file=sys.stderr)
        return 2
    text = readme.read_text()
    new, found = replace_tables(text, tables)
    for name in TABLES:
        if name not in found:
            print(f"{readme.name} has no <!-- table:{name} --> ... <!-- /table:{name} --> "
                  "markers: not written", file=sys.stderr)
    if args.check:
        stale = [n for n in found if _markers(n).search(text).group(2)
                 != _markers(n).search(new).group(2)]
        if stale:
            print(f"stale tables in {readme.name}: {', '.join(stale)} (run "
                  "benchmarks/tables.py)", file=sys.stderr)
            return 1
        print(f"{readme.name}: tables up to date ({', '.join(found) or 'none marked'})")
        return 0
    if new != text:
        readme.write_text(new)
    figure = write_figure(rows, Path(args.figure) if args.figure
                          else Path(args.results) / "sample-efficiency.png")
    print(f"{readme.name}: wrote {', '.join(found) or 'no tables (no markers)'} from "
          f"{len(rows)} result files ({len(skipped)} skipped); figure {figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
