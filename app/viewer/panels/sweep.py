"""Replay > Robustness sweep: how a checkpoint's object skills hold up when the object changes.

"Run robustness sweep" enqueues the ``evaluate`` job in sweep mode through the same service as
POST /checkpoints/{id}/evaluate (``{"mode": "sweep", "sweep": {property: [factors]}}``, see
``skills.evaluate.sweep``); the worker replays the checkpoint with the object's radius, density
and restitution scaled one at a time. When the job is done its rows are shown as a table and as
a uPlot chart (the plotting the Train panel's live curves use) of the rule success rate and SR
against the factor, and its ``sweep.csv`` artifact can be downloaded.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from app.services import jobs as jobs_service
from app.viewer import data
from skills.evaluate import SWEEP_FACTORS

PROPERTIES = ("radius", "density", "restitution")
PALETTE = {"radius": "#1f77b4", "density": "#d62728", "restitution": "#2ca02c"}
MAX_SWEEP_ENVS = 8


def parse_factors(text: str, prop: str) -> list[float]:
    """'0.5, 0.9 1.2' -> [0.5, 0.9, 1.2]; an empty field leaves the property out."""
    out = []
    for part in text.replace(",", " ").split():
        try:
            out.append(float(part))
        except ValueError:
            raise ValueError(f"{prop} factors: {part!r} is not a number") from None
    return out


def _rate(value: Any) -> str:
    return "-" if value is None else f"{float(value):.3f}"


def sweep_table(result: dict[str, Any]) -> str:
    """The sweep's rows as a markdown table: property, factor, skill, rule, rates."""
    lines = ["| property | factor | skill | rule | rule success rate | SR |",
             "|---|---|---|---|---|---|"]
    for r in result.get("rows") or []:
        lines.append(f"| {r.get('property')} | {float(r.get('factor', 1.0)):g} | "
                     f"{r.get('skill', r.get('skill_id'))} | {r.get('rule', 'none')} | "
                     f"{_rate(r.get('object_success_rate'))} | {_rate(r.get('sr'))} |")
    return "\n".join(lines)


def sweep_series(result: dict[str, Any]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """x = every factor swept (and 1, the baseline); per property (and skill, if several) the
    rule success rate and the SR at each x, NaN where that property was not run. The baseline
    row is factor 1 of every property, so each curve passes through the trained object."""
    rows = result.get("rows") or []
    skills = sorted({str(r.get("skill")) for r in rows})
    props = [p for p in PROPERTIES if any(r.get("property") == p for r in rows)]
    xs = np.array(sorted({float(r["factor"]) for r in rows} | {1.0}), dtype=np.float64)
    series: dict[str, np.ndarray] = {}
    for prop in props:
        for skill in skills:
            tag = prop if len(skills) == 1 else f"{prop} · {skill}"
            for key, name in (("object_success_rate", "rule"), ("sr", "SR")):
                y = np.full(len(xs), np.nan)
                for r in rows:
                    if str(r.get("skill")) != skill or r.get(key) is None:
                        continue
                    if r.get("property") == prop or r.get("property") == "baseline":
                        y[int(np.searchsorted(xs, float(r["factor"])))] = float(r[key])
                if np.isfinite(y).any():
                    series[f"{tag} {name}"] = y
    return xs, series


def job_progress(title: str, job: dict[str, Any]) -> str:
    """'<title> job #7: running, 40% · message · error' for a job not finished yet."""
    return (f"{title} job #{job['id']}: {job['status']}, "
            f"{100 * float(job['progress'] or 0):.0f}%"
            + (f" · {job['message']}" if job.get("message") else "")
            + (f" · {job['error']}" if job.get("error") else ""))


def newest_evaluation(snap: Any, checkpoint_id: int, mode: str, preferred: int | None
                      ) -> dict[str, Any] | None:
    """The evaluate job of ``mode`` on a checkpoint to show: the one this tab queued
    (``preferred``), else the newest, whether queued here, over REST or by the CLI."""
    jobs = [j for j in snap.jobs if j["kind"] == "evaluate"
            and (j.get("config") or {}).get("mode") == mode
            and (j.get("config") or {}).get("checkpoint_id") == checkpoint_id]
    mine = [j for j in jobs if j["id"] == preferred]
    return mine[0] if mine else max(jobs, key=lambda j: j["id"], default=None)


def queue_evaluation(view: Any, checkpoint_id: int, body: dict[str, Any], title: str) -> int:
    """Queue an evaluate job (a standard one or a sweep) through the service layer, tell the
    coach, and return the job's id."""
    from app.services import rollouts as rollouts_service

    who = view.authorize("evaluating a checkpoint")
    with view.studio.session() as s:
        job = rollouts_service.evaluate_checkpoint(s, view.studio.kinds(), checkpoint_id, body,
                                                   view.studio.max_attempts, created_by=who)
        out = jobs_service.job_dict(s, job)
    view.studio.refresh()
    view.notify(title, f"job #{out['id']}: checkpoint #{checkpoint_id}", color="green")
    return int(out["id"])


class SweepSection:
    """The Robustness sweep folder under the Replay panel's evaluation."""

    def __init__(self, view: Any, replay: Any) -> None:
        self.view = view
        self.replay = replay
        gui = view.client.gui
        g = view.guard
        self.folder = gui.add_folder("Robustness sweep")
        with self.folder:
            self.factors = {p: gui.add_text(f"{p.capitalize()} factors", initial_value=", ".join(
                f"{f:g}" for f in SWEEP_FACTORS[p])) for p in PROPERTIES}
            self.episodes = gui.add_number("Sweep episodes", initial_value=8, min=1, max=1000,
                                           step=1)
            self.run = gui.add_button("Run robustness sweep")
            self.status = gui.add_markdown("Sweeps the object of the selected checkpoint's "
                                           "object skills, one property at a time.")
            self.table = gui.add_markdown("")
            self.artifact = gui.add_markdown("")
            self.download = gui.add_button("Download sweep.csv", visible=False)
        self.run.on_click(g(self._run))
        self.download.on_click(g(self._download))
        self.job_id: int | None = None
        self._shown: int | None = None  # the job whose result is on screen
        self._csv: dict[str, Any] | None = None
        self._plot: Any = None

    def config(self) -> dict[str, Any]:
        """The evaluate body the fields describe."""
        sweep = {p: parse_factors(str(h.value), p) for p, h in self.factors.items()}
        sweep = {p: f for p, f in sweep.items() if f}
        if not sweep:
            raise ValueError("give at least one factor for radius, density or restitution")
        episodes = int(self.episodes.value)
        return {"mode": "sweep", "sweep": sweep, "episodes": episodes,
                "num_envs": min(MAX_SWEEP_ENVS, episodes)}

    def _run(self, _e: Any) -> None:
        self.view.authorize("running a robustness sweep")
        ck = self.replay.selected_checkpoint()
        body = {"skill_ids": [], **self.config()}  # all of the checkpoint's object skills
        self.job_id = queue_evaluation(self.view, ck["id"], body, "Robustness sweep queued")

    def _job(self, snap: Any) -> dict[str, Any] | None:
        """The newest sweep of the selected checkpoint: the one this tab ran, or one started
        through REST or `studio evaluate --sweep`."""
        ck = self.replay.current_checkpoint()
        return None if ck is None else newest_evaluation(snap, ck["id"], "sweep", self.job_id)

    def on_snapshot(self, snap: Any) -> None:
        job = self._job(snap)
        if job is None or job["status"] != "succeeded":
            if self._shown is not None:
                self._clear()
            if job is not None:
                self.status.content = job_progress("Sweep", job)
            return
        if self._shown == job["id"]:
            return
        result = job.get("result") or {}
        rows = result.get("rows") or []
        self.status.content = (f"Sweep job #{job['id']}: succeeded · {len(rows)} rows, "
                               f"{result.get('episodes_per_value', '?')} episode(s) per value")
        self.table.content = sweep_table(result)
        self._draw_plot(result)
        self._show_artifact(job["id"])
        self._shown = job["id"]

    def _clear(self) -> None:
        self.table.content = self.artifact.content = ""
        self.download.visible = False
        if self._plot is not None:
            self._plot.remove()
            self._plot = None
        self._shown, self._csv = None, None

    def _show_artifact(self, job_id: int) -> None:
        v = self.view
        with v.studio.session() as s:
            arts = data.job_artifacts(s, job_id, kind="report")
        csv = next((a for a in arts if a["name"] == "sweep.csv"), None)
        self._csv = csv
        if csv is None:
            self.artifact.content = "No sweep.csv artifact was uploaded."
            self.download.visible = False
            return
        self.artifact.content = (f"Artifact **sweep.csv** (#{csv['id']}, {csv['size']} bytes): "
                                 f"`GET /api/v1/artifacts/{csv['id']}/file`")
        self.download.visible = True

    def _download(self, _e: Any) -> None:
        if self._csv is None:
            raise ValueError("no finished sweep to download yet")
        v = self.view
        with v.studio.session() as s:
            content = data.artifact_bytes(s, v.studio.settings, int(self._csv["id"]))
        v.client.send_file_download(f"sweep-job{self._csv['job_id']}.csv", content)

    def _draw_plot(self, result: dict[str, Any]) -> None:
        import viser.uplot as uplot

        if self._plot is not None:
            self._plot.remove()
            self._plot = None
        xs, series = sweep_series(result)
        if not series or len(xs) < 1:
            return
        specs = [uplot.Series(label="factor")]
        for name in series:
            prop = name.split(" ")[0]
            spec = uplot.Series(label=name, stroke=PALETTE.get(prop, "#555"), width=2,
                                spanGaps=True, points={"show": True, "size": 6})
            if name.endswith(" SR"):
                spec["dash"] = (6, 4)
            specs.append(spec)
        gui = self.view.client.gui
        with self.folder:
            self._plot = gui.add_uplot(
                (xs, *series.values()), tuple(specs), title="Success rate vs factor",
                aspect=1.4, order=0.5 * (self.table.order + self.artifact.order),
                scales={"x": uplot.Scale(time=False, auto=True),
                        "y": uplot.Scale(auto=False, range=(0.0, 1.0))},
                axes=(uplot.Axis(label="factor"), uplot.Axis(label="success rate")))
