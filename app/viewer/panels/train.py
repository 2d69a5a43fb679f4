"""Train: choose skills and a preset, launch; the job list with progress; live plots; cancel.

A launch is ``app.services.jobs.create_job`` (the same validation as POST /jobs); progress and
metrics are read back from the service layer by the studio's poller, so jobs started through
the REST API show up here too.
"""

from __future__ import annotations

import io
import zipfile
from typing import Any

import numpy as np

from app.services import jobs as jobs_service
from app.services.filenames import base_name, newest_per_name
from app.viewer import data
from app.viewer.plausibility import floating_warning

# quick: a CPU preview in a minute or two (residual actions learn fast); CPU 15 min: what
# learns an upper-body skill on 2 cores; full: the paper's run
PRESETS: dict[str, dict[str, Any]] = {
    "quick CPU preview": {"iterations": 3, "num_envs": 8, "action_mode": "residual",
                          "checkpoint_interval": 1, "episode_s": 4.0,
                          "ppo": {"num_steps_per_env": 16, "num_learning_epochs": 2,
                                  "num_mini_batches": 2}},
    # the settings of the forehand learning benchmark (SR 0.96, 3.5 cm in 15 min on 2 cores)
    "CPU 15 min, upper body (pinned pelvis)": {
        "iterations": 1000, "num_envs": 128, "root": "fixed", "action_mode": "residual",
        "residual_action_scale": 0.2, "compile": True, "checkpoint_interval": 100,
        "ppo": {"init_noise_std": 0.3, "desired_kl": 0.05, "actor_hidden_dims": [256, 128, 64],
                "critic_hidden_dims": [256, 128, 64]}},
    "full": {"iterations": 3000, "num_envs": 64, "action_mode": "default",
             "checkpoint_interval": 100},
}
NONE = "(none)"
MAX_BUDGET_MIN = 7 * 24 * 60.0  # what the train config accepts (a week)
PLOT_GROUPS = (("Rewards", ("rew",)), ("Success rate", ("success",)),
               ("Target error", ("error",)))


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


def metric_groups(keys: list[str]) -> dict[str, list[str]]:
    """Split metric names into the plot panels (reward terms, success, target error)."""
    groups: dict[str, list[str]] = {}
    for title, needles in PLOT_GROUPS:
        ks = [k for k in keys if any(n in k.lower() for n in needles)]
        if ks:
            groups[title] = ks
    return groups


class TrainPanel:
    def __init__(self, view: Any) -> None:
        self.view = view
        gui = view.client.gui
        g = view.guard
        self.skills_folder = gui.add_folder("Skills to train")
        self._checks: dict[int, Any] = {}
        with self.skills_folder:
            self._empty = gui.add_markdown("No skills yet: create one in the Library.")
        self.preset = gui.add_dropdown("Preset", options=tuple(PRESETS))
        self.budget = gui.add_number("Time budget (min)", initial_value=0.0, min=0.0,
                                     max=MAX_BUDGET_MIN, step=1.0,
                                     hint="0: the preset's iterations, no time limit")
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
        self.plots_folder = gui.add_folder("Live plots")
        self._plots: dict[str, Any] = {}
        self._plot_keys: dict[str, list[str]] = {}
        self._jobs: dict[str, dict[str, Any]] = {}
        self._metrics_job: int | None = None
        self._metrics: list[dict[str, Any]] = []

    # --- skills and launch -------------------------------------------------------------------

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
        warning = floating_warning(config, [skills[i] for i in ids if i in skills], motions)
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
        self._plots, self._plot_keys = {}, {}

    def _draw_plots(self) -> None:
        if not self._metrics:
            return
        import viser.uplot as uplot

        keys = sorted({k for m in self._metrics for k in m["values"]})
        x = np.array([m["iteration"] for m in self._metrics], dtype=np.float64)
        gui = self.view.client.gui
        palette = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b",
                   "#e377c2", "#17becf"]
        for title, ks in metric_groups(keys).items():
            ys = tuple(np.array([float(m["values"].get(k, np.nan)) for m in self._metrics])
                       for k in ks)
            data = (x, *ys)
            if title in self._plots and self._plot_keys.get(title) == ks:
                self._plots[title].data = data
                continue
            if title in self._plots:
                self._plots[title].remove()
            series = (uplot.Series(label="iteration"),
                      *(uplot.Series(label=k, stroke=palette[i % len(palette)], width=2)
                        for i, k in enumerate(ks)))
            with self.plots_folder:
                self._plots[title] = gui.add_uplot(
                    data, series, title=title, aspect=1.6,
                    scales={"x": uplot.Scale(time=False, auto=True)},
                    axes=(uplot.Axis(label="iteration"), uplot.Axis()))
            self._plot_keys[title] = ks
