"""Train: choose skills and a preset, launch; the job list with progress; live plots; cancel.

A launch is ``app.services.jobs.create_job`` (the same validation as POST /jobs); progress and
metrics are read back from the service layer by the studio's poller, so jobs started through
the REST API show up here too.

The plots answer "does training work?" first: a verdict and the training-progress curves
(return, success, target error, falls; training next to the evaluation probe), then the
weighted reward terms and the optimiser's diagnostics in folders folded away by default.
The pure parts (presets, plot layout, verdict) sit above the panel class so tests read them
on real metric dicts.
"""

from __future__ import annotations

import io
import math
import zipfile
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.services import jobs as jobs_service
from app.services.filenames import base_name, newest_per_name
from app.viewer import data
from app.viewer.plausibility import floating_warning
from skills.train.config import LR_FLOOR


@dataclass(frozen=True)
class Preset:
    """A launch preset: its name (the dropdown's label, also what tests and coaches call
    it), the train config it sends, and what a coach should expect from it."""

    name: str
    config: dict[str, Any]
    hint: str


BALL_PRESET = "CPU 30 min, ball skill (floating base)"
PRESET_LIST: tuple[Preset, ...] = (
    Preset("quick CPU preview",
           {"iterations": 3, "num_envs": 8, "action_mode": "residual", "checkpoint_interval": 1,
            "episode_s": 4.0,
            "ppo": {"num_steps_per_env": 16, "num_learning_epochs": 2, "num_mini_batches": 2}},
           "About a minute on CPU. Learns nothing useful: it checks the path from skill to "
           "checkpoint (launch, metrics, checkpoints, replay)."),
    # the settings of the forehand learning benchmark
    Preset("CPU 15 min, upper body (pinned pelvis)",
           {"iterations": 1000, "num_envs": 128, "root": "fixed", "action_mode": "residual",
            "residual_action_scale": 0.2, "compile": True, "checkpoint_interval": 100,
            "ppo": {"init_noise_std": 0.3, "desired_kl": 0.05,
                    "actor_hidden_dims": [256, 128, 64], "critic_hidden_dims": [256, 128, 64]}},
           "About 15 min on 2 CPU cores; upper body only (the pelvis is pinned). Measured on "
           "the forehand (3 seeds, 8d5fd78): evaluation SR 0.93-0.97, target error 3.5-4.5 "
           "cm. Residual targets now lead the reference (velocity_feedforward): on a day at "
           "half speed (588 iterations) SR 0.75, 6.7 cm, as without the lead at 500."),
    # the G1 throw's benchmark settings (benchmarks/RESULTS-train.md, "What the servos can
    # reach, and the target lead")
    Preset("CPU 20 min, upper body, soft servos (G1)",
           {"iterations": 100_000, "max_minutes": 20.0, "num_envs": 128, "root": "fixed",
            "action_mode": "residual", "residual_action_scale": 0.2, "compile": True,
            "torque_feedforward": True, "target_feedforward": True,
            "solver_iterations": 10, "solver_ls_iterations": 20, "checkpoint_interval": 100,
            "ppo": {"init_noise_std": 0.3, "desired_kl": 0.05,
                    "actor_hidden_dims": [256, 128, 64], "critic_hidden_dims": [256, 128, 64]}},
           "20 min on 2 CPU cores; upper body (the pelvis is pinned), for soft servos such as "
           "the G1's arms: the PD targets also carry the torque the reference needs and the "
           "joint offset that puts the link on its target (torque and target leads). Measured "
           "on the shared G1 throw, its release retimed 2.5x slower (3 seeds, e1f8153 and "
           "b5afe97): evaluation SR 1.00, target error 1.5-2.3 cm, GSR 0.72-0.77; SR 0.8 "
           "after 2 minutes."),
    # the settings of the floating-base kick benchmark (benchmarks/RESULTS-train.md, "The
    # kick with the target lead")
    Preset("CPU 60 min, whole body (floating base)",
           {"iterations": 100_000, "max_minutes": 60.0, "num_envs": 128, "root": "floating",
            "action_mode": "residual", "residual_action_scale": 0.2, "compile": True,
            "target_feedforward": True,
            "solver_iterations": 10, "solver_ls_iterations": 20, "checkpoint_interval": 250,
            "ppo": {"init_noise_std": 0.3, "desired_kl": 0.05,
                    "actor_hidden_dims": [256, 128, 64], "critic_hidden_dims": [256, 128, 64]}},
           "60 min on 2 CPU cores (the time budget; 4000-5600 iterations), whole body on a "
           "floating base, the PD targets led to the target (target lead). Measured on the "
           "kick (1 seed, bab7282, 4336 iterations): 100 % of the motion survived, from 1 s "
           "before the window SR 0.78, target error 6.5 cm, 9 % falls (without the target "
           "lead: SR 0.39, 11.5 cm)."),
    # the settings of the bundled pickup's learning benchmark (benchmarks/RESULTS-train.md,
    # "The pickup: the entropy bonus widened the noise until the policy forgot")
    Preset(BALL_PRESET,
           {"iterations": 100_000, "max_minutes": 30.0, "num_envs": 128, "root": "floating",
            "reward_mode": "additive", "action_mode": "residual",
            "residual_action_scale": 0.2, "compile": True, "torque_feedforward": True,
            "target_feedforward": True, "checkpoint_interval": 100,
            "ppo": {"init_noise_std": 0.3, "desired_kl": 0.05, "entropy_coef": 0.0,
                    "actor_hidden_dims": [256, 128, 64], "critic_hidden_dims": [256, 128, 64]}},
           "30 min on 2 CPU cores (the time budget; about 1000 iterations), for a skill with "
           "a ball: whole body on a floating base, the PD targets carry the reference's "
           "torque and lead to the target (torque and target leads), no entropy bonus (the "
           "action noise shrinks, so the policy keeps what it learned). Measured on the "
           "bundled pickup (1 seed, 1061bb2): pickup rule 0.56, SR 0.72, target error 5.7 "
           "cm, 25 % falls. Pick the job's Best checkpoint to replay or evaluate."),
    Preset("full",
           {"iterations": 3000, "num_envs": 64, "action_mode": "default",
            "checkpoint_interval": 100},
           "The paper's run (3000 iterations, whole body): sized for a GPU, far too long for "
           "a CPU."),
)
# what that preset sets that a skill with an object measurably needed (RESULTS-train.md: a
# pinned pelvis lifts the ball faster than the palms hold it, the leads put the hands on the
# ball from the first iteration, the entropy bonus made the pickup forget)
BALL_NEEDS = {"root": "a floating base", "torque_feedforward": "the torque lead",
              "target_feedforward": "the target lead"}
LONG_RUN_ITERATIONS = 500  # shorter runs (the quick preview) check the path: not warned


def object_preset_warning(config: dict[str, Any], skills: list[dict[str, Any]]) -> str | None:
    """Why a long run of ``config`` on skills with an object may be wasted, or None: it lacks
    settings the ball-skill preset has (a setting left out has the train config's default)."""
    from app.jobkinds.train import Config, PPOSettings

    if int(config.get("iterations", 100)) < LONG_RUN_ITERATIONS and "max_minutes" not in config:
        return None
    kinds = [(sk["name"], (sk.get("object") or {}).get("kind", "none")) for sk in skills]
    named = [f"{name} ({kind})" for name, kind in kinds if kind != "none"]  # stored: "none"
    if not named:
        return None
    ball = next(p.config for p in PRESET_LIST if p.name == BALL_PRESET)
    lacks = [text for key, text in BALL_NEEDS.items()
             if config.get(key, Config.model_fields[key].default) != ball[key]]
    differs = ["lacks " + ", ".join(lacks)] if lacks else []
    entropy = float((config.get("ppo") or {}).get(
        "entropy_coef", PPOSettings.model_fields["entropy_coef"].default))
    if entropy != ball["ppo"]["entropy_coef"]:
        differs.append(f"pays an entropy bonus of {entropy:g}")
    if not differs:
        return None
    return (", ".join(named) + f": skills with an object learned with the preset '{BALL_PRESET}'"
            " (the bundled pickup: rule 0.56 in 30 min); this one " + " and ".join(differs)
            + ". Choose that preset, or launch again to train anyway")


PRESETS: dict[str, dict[str, Any]] = {p.name: p.config for p in PRESET_LIST}
PRESET_HINTS: dict[str, str] = {p.name: p.hint for p in PRESET_LIST}
NONE = "(none)"
MAX_BUDGET_MIN = 7 * 24 * 60.0  # what the train config accepts (a week)

# --- plot layout and verdict (pure: metric rows in, plot specs and text out) -------------------

PROGRESS, REWARDS, DIAGNOSTICS = "Training progress", "Reward terms", "Diagnostics"
TRAIN_LABEL = "training (stochastic, randomised)"
EVAL_LABEL = "evaluation (deterministic, as Evaluate)"
LR_WINDOW = 100  # iterations the learning-rate warning looks back over
SR_GAP = 0.2  # training SR this far below the evaluation SR gets explained
FALLS_WARN = 0.3  # a training fall rate this high gets the termination that ends most episodes
# what each declared termination (skills.env.config.default_terminations) means to a coach
TERMINATION_TEXT = {
    "end_effector_height": "a foot or the interaction link strays too far above or below "
                           "its reference height (the link's follows its target's height "
                           "while it aims)",
    "anchor_height": "the torso's height leaves the reference's (the robot sinks or falls)",
    "anchor_ori": "the torso tilts away from the reference's tilt (the robot topples)",
}


@dataclass(frozen=True)
class Line:
    """One plotted series: a metric key, its legend label and a display scale (m -> cm).
    ``sparse`` lines (the evaluation probe) exist only every N iterations: drawn as dots
    joined across the iterations between them."""

    key: str
    label: str
    scale: float = 1.0
    sparse: bool = False


@dataclass(frozen=True)
class Plot:
    title: str
    section: str  # PROGRESS, REWARDS or DIAGNOSTICS
    lines: tuple[Line, ...]
    rate: bool = False  # a fraction of episodes: the y axis spans 0..1


PROGRESS_PLOTS: tuple[tuple[str, tuple[Line, ...]], ...] = (
    ("Episode return (training)", (Line("episode_return", TRAIN_LABEL),)),
    ("Success rate: training vs evaluation",
     (Line("success_rate", TRAIN_LABEL),
      Line("object_success_rate", "training, the object's own success rule"),
      Line("eval/success_rate", EVAL_LABEL, sparse=True),
      Line("eval/object_success_rate", "evaluation, the object's own success rule",
           sparse=True))),
    ("Target error (cm): training vs evaluation",
     (Line("target_error_m", TRAIN_LABEL, 100.0),
      Line("eval/target_error_m", EVAL_LABEL, 100.0, sparse=True))),
    ("Falls (fraction of episodes): training vs evaluation",
     (Line("fall_rate", TRAIN_LABEL), Line("eval/fall_rate", EVAL_LABEL, sparse=True))),
)
PROGRESS_KEYS = frozenset(line.key for _, lines in PROGRESS_PLOTS for line in lines)
REWARD_TITLE = "Reward terms, largest first, and reward/total"
REWARD_NOTE = ("Each `reward/<term>` as the job stored it: newer jobs store the term's weighted "
               "contribution (sign included, penalties negative; the terms sum to "
               "`reward/total`), older jobs the raw term value.")
DIAGNOSTIC_FIRST = ("learning_rate", "action_std", "loss", "env_steps_per_s", "term")
RECENT = 50  # iterations a reward term's magnitude is averaged over


def metric_keys(metrics: list[dict[str, Any]]) -> list[str]:
    """Every metric name any row carries, sorted."""
    return sorted({k for m in metrics for k in m["values"]})


def reward_order(metrics: list[dict[str, Any]]) -> list[str]:
    """The ``reward/<term>`` keys, largest mean magnitude over the last ``RECENT`` iterations
    first (a term absent there counts as 0); ``reward/total`` is not a term and is left out."""
    keys = [k for k in metric_keys(metrics) if k.startswith("reward/") and k != "reward/total"]
    recent = metrics[-RECENT:]

    def size(k: str) -> float:
        vals = [abs(float(m["values"][k])) for m in recent if k in m["values"]]
        return float(np.mean(vals)) if vals else 0.0

    return sorted(keys, key=lambda k: (-size(k), k))


def _diagnostic_group(key: str) -> str:
    return key.split("/", 1)[0] if "/" in key else key


def plot_layout(metrics: list[dict[str, Any]]) -> list[Plot]:
    """The plots for these metric rows, in display order: the progress plots that have data,
    the reward terms (``reward/total`` first, then the terms by magnitude), then one
    diagnostics plot per remaining metric or ``prefix/`` family (losses, terminations...)."""
    keys = set(metric_keys(metrics))
    plots = [Plot(title, PROGRESS, tuple(ln for ln in lines if ln.key in keys),
                  rate=title.startswith(("Success", "Falls")))
             for title, lines in PROGRESS_PLOTS if any(ln.key in keys for ln in lines)]
    terms = reward_order(metrics)
    reward_lines = ((Line("reward/total", "reward/total"),) if "reward/total" in keys else ())
    reward_lines += tuple(Line(k, k) for k in terms)
    if reward_lines:
        plots.append(Plot(REWARD_TITLE, REWARDS, reward_lines))
    rest = sorted(k for k in keys if k not in PROGRESS_KEYS and not k.startswith("reward/"))
    groups: dict[str, list[str]] = {}
    for k in rest:
        groups.setdefault(_diagnostic_group(k), []).append(k)
    rank = {name: i for i, name in enumerate(DIAGNOSTIC_FIRST)}
    for name in sorted(groups, key=lambda g: (rank.get(g, len(rank)), g)):
        ks = groups[name]
        title = name if ks == [name] else f"{name}/*"
        plots.append(Plot(title, DIAGNOSTICS,
                          tuple(Line(k, k, sparse=k.startswith("eval/")) for k in ks)))
    return plots


def plot_data(metrics: list[dict[str, Any]], plot: Plot) -> tuple[np.ndarray, ...]:
    """(iterations, one array per line): scaled values, NaN where a row lacks the key."""
    x = np.array([m["iteration"] for m in metrics], dtype=np.float64)
    ys = tuple(np.array([float(m["values"].get(ln.key, np.nan)) * ln.scale for m in metrics],
                        dtype=np.float64) for ln in plot.lines)
    return (x, *ys)


def y_range(plot: Plot, values: tuple[np.ndarray, ...]) -> tuple[float, float]:
    """The y axis's fixed bounds. uPlot's auto-range turns NaN (an iteration without the
    metric, e.g. between evaluation probes) into an empty chart, so the bounds are computed
    here: 0..1 for rates, else the finite data widened to round steps (the bounds, and so
    the chart's options, change only when the data crosses a step)."""
    if plot.rate:
        return (-0.02, 1.02)
    ys = np.concatenate([np.asarray(y, dtype=np.float64) for y in values[1:]] or [np.zeros(0)])
    ys = ys[np.isfinite(ys)]
    if not len(ys):
        return (0.0, 1.0)
    lo, hi = float(ys.min()), float(ys.max())
    span = hi - lo if hi > lo else (abs(hi) * 0.1 or 1.0)
    step = 10.0 ** math.floor(math.log10(span))
    lo, hi = math.floor(lo / step - 0.05) * step, math.ceil(hi / step + 0.05) * step
    return (round(lo, 12), round(hi, 12))


PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf",
           "#bcbd22", "#7f7f7f", "#aec7e8", "#ffbb78", "#98df8a", "#c5b0d5", "#c49c94")
TRAIN_COLOUR, EVAL_COLOUR, EVAL_OTHER_COLOUR = "#1f77b4", "#d62728", "#7b1fa2"
TOTAL_COLOUR = "#222222"


def plot_series(plot: Plot) -> tuple[dict[str, Any], ...]:
    """uPlot series for ``plot``: the x series, then one per line. Evaluation lines are red,
    dotted at every probe and joined across the iterations between probes (``spanGaps``);
    ``reward/total`` is black and thicker than its terms."""
    out: list[dict[str, Any]] = [{"label": "iteration"}]
    for i, ln in enumerate(plot.lines):
        if ln.sparse:
            colour = EVAL_COLOUR if ln.label == EVAL_LABEL else EVAL_OTHER_COLOUR
            out.append({"label": ln.label, "stroke": colour, "width": 2, "spanGaps": True,
                        "points": {"show": True, "size": 7, "fill": colour}})
        elif ln.key == "reward/total":
            out.append({"label": ln.label, "stroke": TOTAL_COLOUR, "width": 3})
        elif plot.section == PROGRESS and i == 0:
            out.append({"label": ln.label, "stroke": TRAIN_COLOUR, "width": 2})
        else:
            out.append({"label": ln.label, "stroke": PALETTE[i % len(PALETTE)], "width": 2})
    return tuple(out)


def preset_text(name: str) -> str:
    """The line under the preset dropdown: what the chosen preset costs and learns."""
    return f"*{PRESET_HINTS[name]}*" if name in PRESET_HINTS else ""


def latest(metrics: list[dict[str, Any]], key: str) -> tuple[int, float] | None:
    """(iteration, value) of the newest row that has ``key``."""
    for m in reversed(metrics):
        if key in m["values"]:
            return int(m["iteration"]), float(m["values"][key])
    return None


def lr_at_floor(metrics: list[dict[str, Any]], window: int = LR_WINDOW) -> tuple[int, int]:
    """(iterations at the learning-rate floor, iterations with a learning rate) over the last
    ``window`` rows."""
    lrs = [float(m["values"]["learning_rate"]) for m in metrics[-window:]
           if "learning_rate" in m["values"]]
    return sum(lr <= LR_FLOOR for lr in lrs), len(lrs)


def top_termination(metrics: list[dict[str, Any]], window: int = RECENT
                    ) -> tuple[str, float, int] | None:
    """(termination, its mean share of the ended episodes, rows averaged) of the
    ``termination/<term>`` metric with the largest mean over the last ``window`` rows."""
    rows = [m["values"] for m in metrics[-window:]]
    keys = sorted({k for v in rows for k in v if k.startswith("termination/")})
    best = None
    for k in keys:
        vals = [float(v[k]) for v in rows if k in v]
        share = sum(vals) / len(vals)
        if best is None or share > best[1]:
            best = (k.split("/", 1)[1], share, len(vals))
    return best


def _outcome(metrics: list[dict[str, Any]], prefix: str, it: int) -> str:
    """"SR 0.95 · target error 3.8 cm · falls 0%" from the row of iteration ``it``."""
    row = next(m["values"] for m in reversed(metrics) if m["iteration"] == it)
    parts = []
    if f"{prefix}success_rate" in row:
        parts.append(f"SR **{float(row[f'{prefix}success_rate']):.2f}**")
    if f"{prefix}target_error_m" in row:
        parts.append(f"target error **{100 * float(row[f'{prefix}target_error_m']):.1f} cm**")
    if f"{prefix}object_success_rate" in row:
        parts.append(f"object rule SR {float(row[f'{prefix}object_success_rate']):.2f}")
    if f"{prefix}fall_rate" in row:
        parts.append(f"falls {100 * float(row[f'{prefix}fall_rate']):.0f}%")
    if not prefix and "episode_return" in row:
        parts.append(f"episode return {float(row['episode_return']):.3g}")
    return " · ".join(parts)


def verdict(metrics: list[dict[str, Any]]) -> str:
    """A few markdown lines on whether training works: the newest evaluation probe and
    training figures, then warnings a coach can act on."""
    if not metrics:
        return "No metrics yet: the plots appear after the first iteration."
    lines = [f"**Iteration {int(metrics[-1]['iteration'])}**"]
    ev = latest(metrics, "eval/success_rate") or latest(metrics, "eval/target_error_m")
    if ev is not None:
        lines.append(f"Evaluation (deterministic, as Evaluate) at iteration {ev[0]}: "
                     f"{_outcome(metrics, 'eval/', ev[0])}")
    else:
        lines.append("Evaluation (deterministic, as Evaluate): no probe yet; it runs at "
                     "checkpoints.")
    tr = next((m for m in reversed(metrics)
               if {"success_rate", "target_error_m", "episode_return"} & set(m["values"])), None)
    if tr is not None:
        lines.append(f"Training (stochastic, randomised episodes) at iteration "
                     f"{int(tr['iteration'])}: {_outcome(metrics, '', int(tr['iteration']))}")
    floor, n = lr_at_floor(metrics)
    if n and 2 * floor > n:
        lines.append(f"⚠ **The policy is barely learning**: the adaptive learning rate sat at "
                     f"its floor (1e-5) in {floor} of the last {n} iterations. Raise "
                     "`ppo.desired_kl` (0.05 with `init_noise_std` 0.3).")
    falls, top = latest(metrics, "fall_rate"), top_termination(metrics)
    if falls is not None and falls[1] >= FALLS_WARN and top is not None and top[1] > 0:
        name, share, n = top
        why = TERMINATION_TEXT.get(name, "its condition holds")
        lines.append(f"⚠ **{100 * falls[1]:.0f} % of training motions fall.** Most episodes "
                     f"end by `{name}` ({100 * share:.0f} % of those that ended, last {n} "
                     f"iterations): {why}. On a floating base, check the motion's "
                     "plausibility in Scrub first.")
    ev_sr, tr_sr = latest(metrics, "eval/success_rate"), latest(metrics, "success_rate")
    if ev_sr is not None and tr_sr is not None and ev_sr[1] - tr_sr[1] >= SR_GAP:
        lines.append(f"⚠ Training SR {tr_sr[1]:.2f} is far below the evaluation SR "
                     f"{ev_sr[1]:.2f}: the training curve counts stochastic, randomised "
                     "episodes; the evaluation is what to trust.")
    return "\n\n".join(lines)


def job_label(j: dict[str, Any]) -> str:
    return f"#{j['id']} {j['kind']} · {j['status']}"


def _cell(text: str) -> str:
    """Text safe inside a markdown table cell."""
    return text.replace("|", "\\|").replace("\n", " ")


def status_cell(j: dict[str, Any]) -> str:
    """The status, and for a queued job no live worker can run, why it waits."""
    if j.get("waiting_reason"):
        return _cell(f"{j['status']}: waiting, {j['waiting_reason']}")
    return j["status"]


def worker_cell(j: dict[str, Any]) -> str:
    """The name of the worker that runs (or ran) the job; a dash before any claimed it."""
    return _cell(str(j["worker"])) if j.get("worker") is not None else "—"


def jobs_table(jobs: list[dict[str, Any]], checkpoints: dict[int, list[Any]],
               rows: int = 12) -> str:
    """The job table: the newest ``rows`` jobs, each with its worker and why it waits."""
    if not jobs:
        return "No jobs yet."
    lines = ["| job | kind | status | worker | progress | skills | checkpoints |",
             "|---|---|---|---|---|---|---|"]
    for j in jobs[:rows]:
        n_ck = len(checkpoints.get(j["id"], []))
        lines.append(f"| #{j['id']} | {j['kind']} | {status_cell(j)} | {worker_cell(j)} | "
                     f"{100 * float(j['progress'] or 0):.0f}% | {j['skill_ids']} | {n_ck} |")
    return "\n".join(lines)


def tensorboard_logs(session: Any, job_id: int) -> list[dict[str, Any]]:
    """The newest ``tensorboard`` artifact of each file name of the job (a file uploaded
    again at a later checkpoint supersedes the earlier upload), as ``studio tensorboard``."""
    return newest_per_name(data.job_artifacts(session, job_id, kind="tensorboard"))


def zip_logs(job_id: int, files: list[tuple[str, bytes]]) -> bytes:
    """Event files in a zip under ``job-<id>/``, the layout ``studio tensorboard`` writes."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, content in files:
            zf.writestr(f"job-{job_id}/{base_name(name) or 'events'}", content)
    return buf.getvalue()


def launch_config(preset: str, robot: str | None, budget_min: float,
                  start: dict[str, Any] | None) -> dict[str, Any]:
    """The train config a launch sends: the preset, the skills' robot, the wall-clock budget
    (``max_minutes``; 0 keeps the preset's iteration count alone) and the checkpoint to
    continue (``init_checkpoint_id``)."""
    config = dict(PRESETS[preset])
    if robot:
        config["robot"] = robot
    if budget_min > 0:
        config["max_minutes"] = float(budget_min)
    if start is not None:
        config["init_checkpoint_id"] = int(start["id"])
    return config


class TrainPanel:
    def __init__(self, view: Any) -> None:
        self.view = view
        gui = view.client.gui
        g = view.guard
        self.skills_folder = gui.add_folder("Skills to train")
        self._checks: dict[int, Any] = {}
        with self.skills_folder:
            self._empty = gui.add_markdown("No skills yet: create one in the Library.")
        self.preset = gui.add_dropdown("Preset", options=tuple(PRESETS),
                                       hint="what each preset costs and learns: the line below")
        self.preset_md = gui.add_markdown(preset_text(self.preset.value))
        self.preset.on_update(g(lambda _e: self._show_preset()))
        self.budget = gui.add_number("Time budget (min)", initial_value=0.0, min=0.0,
                                     max=MAX_BUDGET_MIN, step=1.0,
                                     hint="0: the preset's own iterations and budget")
        self.start_from = gui.add_dropdown("Start from checkpoint", options=(NONE,))
        self._starts: dict[str, dict[str, Any]] = {}
        self._warned: tuple[Any, ...] | None = None  # the launch a warning was shown for
        self.launch = gui.add_button("Launch training")
        self.launch.on_click(g(self._launch))
        self.jobs_md = gui.add_markdown("No jobs yet.")
        self.job = gui.add_dropdown("Job", options=(NONE,))
        self.job.on_update(g(lambda _e: self._select_job()))
        self.progress = gui.add_progress_bar(0.0, animated=False)
        self.job_info = gui.add_markdown("")
        self.cancel = gui.add_button("Cancel job", color="red")
        self.cancel.on_click(g(self._cancel))
        self.tb_md = gui.add_markdown("")
        self.tb_download = gui.add_button("Download TensorBoard logs")
        self.tb_download.on_click(g(self._download_logs))
        self.last_logs: tuple[str, int] | None = None  # (file name, bytes) last sent
        # the verdict and progress curves first; the long legends folded away below
        self.plots_folder = gui.add_folder(PROGRESS)
        with self.plots_folder:
            self.verdict_md = gui.add_markdown("", order=0.0)
        self.rewards_folder = gui.add_folder(REWARDS, expand_by_default=False, visible=False)
        with self.rewards_folder:
            gui.add_markdown(REWARD_NOTE, order=0.0)
        self.diag_folder = gui.add_folder(DIAGNOSTICS, expand_by_default=False, visible=False)
        self._folders = {PROGRESS: self.plots_folder, REWARDS: self.rewards_folder,
                         DIAGNOSTICS: self.diag_folder}
        self._plots: dict[str, Any] = {}
        self._plot_lines: dict[str, tuple[Line, ...]] = {}
        self._plot_section: dict[str, str] = {}
        self._sorted_at: dict[str, int] = {}  # rows when a plot's line order was last set
        self._jobs: dict[str, dict[str, Any]] = {}
        self._metrics_job: int | None = None
        self._metrics: list[dict[str, Any]] = []

    # --- skills and launch -------------------------------------------------------------------

    def _show_preset(self) -> None:
        self.preset_md.content = preset_text(self.preset.value)

    def _sync_skill_checks(self, skills: list[dict[str, Any]]) -> None:
        gui = self.view.client.gui
        ids = {d["id"] for d in skills}
        for sid in list(self._checks):
            if sid not in ids:
                self._checks.pop(sid).remove()
        with self.skills_folder:
            for d in skills:
                text = f"#{d['id']} {d['name']}"
                box = self._checks.get(d["id"])
                if box is None:
                    self._checks[d["id"]] = gui.add_checkbox(text, initial_value=False)
                elif box.label != text:  # renamed
                    box.label = text
        self._empty.visible = not skills

    def selected_skills(self) -> list[int]:
        return [sid for sid, box in self._checks.items() if box.value]

    def _launch(self, _e: Any) -> None:
        v = self.view
        who = v.authorize("launching training")
        ids = self.selected_skills()
        if not ids:
            raise ValueError("tick at least one skill to train")
        skills = {d["id"]: d for d in v.studio.snapshot.skills}
        robots = {skills[i]["robot"] for i in ids if i in skills}
        if len(robots) > 1:
            raise ValueError(f"the chosen skills are for different robots: {sorted(robots)}")
        config = launch_config(self.preset.value, robots.pop() if robots else None,
                               float(self.budget.value), self._starts.get(self.start_from.value))
        motions = {m["id"]: m for m in v.studio.snapshot.motions}
        chosen = [skills[i] for i in ids if i in skills]
        warnings = [w for w in (floating_warning(config, chosen, motions),
                                object_preset_warning(config, chosen)) if w]
        warning = ". Also: ".join(warnings) if warnings else None
        key = (tuple(ids), self.preset.value)
        if warning and self._warned != key:  # a second click launches anyway
            self._warned = key
            v.notify("Launch again to train anyway", warning, color="yellow")
            return
        self._warned = None
        with v.studio.session() as s:
            job = jobs_service.create_job(s, v.studio.kinds(), "train", ids, config,
                                          v.studio.max_attempts, created_by=who)
            out = jobs_service.job_dict(s, job)
        v.studio.refresh()
        self.job.value = job_label(out)
        start = config.get("init_checkpoint_id")
        v.notify("Training queued", f"job #{out['id']} ({self.preset.value}) on skills {ids}"
                 + (f", from checkpoint #{start}" if start else ""), color="green")

    # --- jobs --------------------------------------------------------------------------------

    def on_snapshot(self, snap: Any) -> None:
        self._sync_skill_checks(snap.skills)
        jobs = snap.jobs
        current = self._jobs.get(self.job.value)
        self._jobs = {job_label(j): j for j in jobs}
        self.job.options = tuple(self._jobs) or (NONE,)
        if current is not None:
            for lbl, j in self._jobs.items():
                if j["id"] == current["id"]:
                    self.job.value = lbl
        self.jobs_md.content = jobs_table(jobs, snap.checkpoints)
        self._fill_starts(snap)
        self._select_job()

    def _fill_starts(self, snap: Any) -> None:
        """Every checkpoint of a train job, newest first: a new job may continue any of them
        (the worker grows the policy's inputs for skills added since)."""
        cur = self.start_from.value
        self._starts = {}
        for job_id in sorted(snap.checkpoints, reverse=True):
            for c in sorted(snap.checkpoints[job_id], key=lambda c: -c["iteration"]):
                self._starts[f"#{c['id']} job #{job_id} iteration {c['iteration']}"] = c
        self.start_from.options = (NONE, *self._starts)
        self.start_from.value = cur if cur in self._starts else NONE

    def selected_job(self) -> dict[str, Any] | None:
        return self._jobs.get(self.job.value)

    def _select_job(self) -> None:
        j = self.selected_job()
        if j is None:
            self.job_info.content = ""
            self.progress.value = 0.0
            return
        self.progress.value = 100.0 * float(j["progress"] or 0.0)
        n_ck = len(self.view.studio.snapshot.checkpoints.get(j["id"], []))
        text = (f"Job **#{j['id']}** ({j['kind']}) is **{j['status']}**, "
                f"{100 * float(j['progress'] or 0):.0f}% · attempts {j['attempts']} · "
                f"{n_ck} checkpoint(s)")
        if j.get("worker") is not None:
            text += f" · worker {j['worker']}"
        if j.get("message"):
            text += f" · {j['message']}"
        if j.get("waiting_reason"):
            text += f"\n\n**Waiting:** {j['waiting_reason']}"
        if j.get("error"):
            text += f"\n\n**Error:** {j['error']}"
        self.job_info.content = text
        self.tb_md.content = self._logs_text(j)

    def _logs_text(self, j: dict[str, Any]) -> str:
        """The job's TensorBoard event files (what the worker uploaded so far)."""
        if j["kind"] != "train":
            return ""
        with self.view.studio.session() as s:
            logs = tensorboard_logs(s, j["id"])
        if not logs:
            return "TensorBoard: no event files yet."
        size = sum(int(a["size"]) for a in logs)
        return (f"TensorBoard: {len(logs)} event file(s), {size / 1024:.0f} KiB · "
                f"`studio tensorboard {j['id']}` opens them")

    def _download_logs(self, _e: Any) -> None:
        """The selected job's event files as one zip, offered to the browser (a read: every
        role, as GET /artifacts/{id}/file)."""
        j = self.selected_job()
        if j is None:
            raise ValueError("choose a job first")
        v = self.view
        with v.studio.session() as s:
            logs = tensorboard_logs(s, j["id"])
            if not logs:
                raise ValueError(f"job #{j['id']} has no TensorBoard event files yet")
            files = [(a["name"], data.artifact_bytes(s, v.studio.settings, a["id"]))
                     for a in logs]
        name = f"job-{j['id']}-tensorboard.zip"
        content = zip_logs(j["id"], files)
        v.client.send_file_download(name, content, save_immediately=True)
        self.last_logs = (name, len(content))
        v.notify("TensorBoard logs", f"{name}: {len(files)} event file(s); unzip and run "
                 "`tensorboard --logdir` on the folder")

    def _cancel(self, _e: Any) -> None:
        self.view.authorize("cancelling a job")
        j = self.selected_job()
        if j is None:
            raise ValueError("choose a job first")
        with self.view.studio.session() as s:
            jobs_service.cancel_job(s, j["id"])
        self.view.studio.refresh()
        self.view.notify("Cancel requested", f"job #{j['id']}")

    # --- live plots --------------------------------------------------------------------------

    def on_tick(self) -> None:
        j = self.selected_job()
        if j is None:
            return
        if self._metrics_job != j["id"]:
            self._metrics_job, self._metrics = j["id"], []
            self._clear_plots()
        after = self._metrics[-1]["iteration"] if self._metrics else None
        with self.view.studio.session() as s:
            new = jobs_service.list_metrics(s, j["id"], after=after)
        if not new and self._plots:
            return
        self._metrics.extend(new)
        self._draw_plots()

    def _clear_plots(self) -> None:
        for h in self._plots.values():
            h.remove()
        self._plots, self._plot_lines, self._plot_section, self._sorted_at = {}, {}, {}, {}
        self.verdict_md.content = ""
        self.rewards_folder.visible = self.diag_folder.visible = False

    def _draw_plots(self) -> None:
        if not self._metrics:
            j = self.selected_job()
            text = verdict([]) if j is not None and j["kind"] == "train" else ""
            if self.verdict_md.content != text:
                self.verdict_md.content = text
            return
        gui = self.view.client.gui
        n = len(self._metrics)
        self.verdict_md.content = verdict(self._metrics)
        counters = {PROGRESS: 1.0, REWARDS: 1.0, DIAGNOSTICS: 0.0}  # after verdict and note
        for plot in plot_layout(self._metrics):
            order = counters[plot.section]
            counters[plot.section] += 1.0
            old = self._plot_lines.get(plot.title)
            if old is not None and old != plot.lines and plot.section == REWARDS \
                    and {ln.key for ln in old} == {ln.key for ln in plot.lines} \
                    and n < 1.5 * self._sorted_at.get(plot.title, 0):
                plot = Plot(plot.title, plot.section, old)  # re-sorted only as the run grows
            values = plot_data(self._metrics, plot)
            scales = {"x": {"time": False, "auto": True},
                      "y": {"range": y_range(plot, values)}}
            handle = self._plots.get(plot.title)
            if handle is not None and self._plot_lines.get(plot.title) == plot.lines:
                handle.data = values
                if handle.scales != scales:
                    handle.scales = scales
                if handle.order != order:  # a plot that appeared since, above this one
                    handle.order = order
                continue
            if handle is not None:
                handle.remove()
            with self._folders[plot.section]:
                self._plots[plot.title] = gui.add_uplot(
                    values, plot_series(plot), title=plot.title, aspect=1.6, order=order,
                    padding=(12, 12, 0, 0),  # room for the top tick label
                    scales=scales,
                    axes=({"label": "iteration"}, {}))
            self._plot_lines[plot.title] = plot.lines
            self._plot_section[plot.title] = plot.section
            self._sorted_at[plot.title] = n
        shown = {self._plot_section[t] for t in self._plots}
        self.rewards_folder.visible = REWARDS in shown
        self.diag_folder.visible = DIAGNOSTICS in shown
