"""The Train panel's learning-quality view: plot layout, reward-term order and the verdict on
metric rows of real training runs, then the page itself in Chromium.

Two real PPO runs of the forehand (4 envs, tiny networks; about 4 s each on 2 cores) give the
metric rows: one with the default adaptive schedule, one whose ``desired_kl`` is so small that
the schedule drives the learning rate to its 1e-5 floor, as in the failed 60-minute run. The
evaluation probe's ``eval/*`` figures are added to the checkpoint rows as the worker stores
them (the probe itself is tested with Evaluate). The browser test stores the floor run's rows
for a job through the jobs service and reads the studio page.
"""

from __future__ import annotations

import math
from typing import Any

import pytest

from app.viewer.panels.train import (
    DIAGNOSTICS,
    EVAL_LABEL,
    PRESET_HINTS,
    PRESET_LIST,
    PRESETS,
    PROGRESS,
    REWARD_TITLE,
    REWARDS,
    TRAIN_LABEL,
    lr_at_floor,
    plot_data,
    plot_layout,
    plot_series,
    preset_text,
    reward_order,
    verdict,
    y_range,
)
from tests.browser import browser, shots, wait_until  # noqa: F401  (fixtures)
from tests.viewer_env import env  # noqa: F401  (fixture)

Rows = list[dict[str, Any]]
CHECKPOINT_EVERY = 10


def _train(iterations: int, desired_kl: float) -> Rows:
    from skills.env.config import EnvConfig
    from skills.examples.library import get_example
    from skills.robots import get_robot
    from skills.train.config import PPOConfig
    from skills.train.runner import Trainer

    ex = get_example("example-forehand")
    motion = ex.motion()
    cfg = EnvConfig(num_envs=4, root="fixed", action_mode="residual", seed=2, nthread=1)
    # two epochs of two mini-batches: the first sees no KL yet, the other three adapt the rate
    ppo = PPOConfig(num_steps_per_env=4, num_learning_epochs=2, num_mini_batches=2,
                    actor_hidden_dims=[16], critic_hidden_dims=[16], desired_kl=desired_kl)
    trainer = Trainer(get_robot(ex.robot), [ex.skill(motion)], [motion], cfg, ppo)
    rows: Rows = []
    try:
        trainer.train(iterations, lambda it, m: rows.append(
            {"iteration": it, "values": dict(m)}) is None)
    finally:
        trainer.close()
    return rows


def _with_eval(rows: Rows, sr: float, err_m: float) -> Rows:
    """The rows with an evaluation probe's figures at every checkpoint iteration."""
    out = []
    for r in rows:
        values = dict(r["values"])
        if r["iteration"] % CHECKPOINT_EVERY == 0:
            values.update({"eval/success_rate": sr, "eval/target_error_m": err_m,
                           "eval/fall_rate": 0.0})
        out.append({"iteration": r["iteration"], "values": values})
    return out


@pytest.fixture(scope="module")
def default_run() -> Rows:
    return _train(40, desired_kl=0.01)


@pytest.fixture(scope="module")
def floor_run() -> Rows:
    return _train(40, desired_kl=1e-7)


@pytest.fixture(scope="module")
def falling_run() -> Rows:
    """The kick on a floating base with the anchor allowed 0.1 mm off the reference height:
    every episode is ended by that termination, every motion counts as a fall."""
    from skills.env.config import EnvConfig
    from skills.examples.library import get_example
    from skills.robots import get_robot
    from skills.train.config import PPOConfig
    from skills.train.runner import Trainer

    ex = get_example("example-kick")
    motion = ex.motion()
    cfg = EnvConfig(num_envs=4, root="floating", action_mode="residual", seed=2, nthread=1)
    cfg.terminations.terms["anchor_height"].params["threshold"] = 1e-4
    ppo = PPOConfig(num_steps_per_env=4, num_learning_epochs=2, num_mini_batches=2,
                    actor_hidden_dims=[16], critic_hidden_dims=[16])
    trainer = Trainer(get_robot(ex.robot), [ex.skill(motion)], [motion], cfg, ppo)
    rows: Rows = []
    try:
        trainer.train(6, lambda it, m: rows.append({"iteration": it, "values": dict(m)}) is None)
    finally:
        trainer.close()
    return rows


def test_the_floor_run_really_sits_at_the_learning_rate_floor(default_run, floor_run):
    assert lr_at_floor(default_run) == (0, 40)
    at_floor, n = lr_at_floor(floor_run)
    assert n == 40 and at_floor > 20, [r["values"]["learning_rate"] for r in floor_run]


def test_progress_plots_come_first_then_reward_terms_then_diagnostics(default_run):
    rows = _with_eval(default_run, 0.9, 0.04)
    plots = plot_layout(rows)
    sections = [p.section for p in plots]
    assert sections == sorted(sections, key=[PROGRESS, REWARDS, DIAGNOSTICS].index)
    progress = {p.title: p for p in plots if p.section == PROGRESS}
    sr = progress["Success rate: training vs evaluation"]
    assert [(ln.key, ln.label, ln.sparse) for ln in sr.lines] == [
        ("success_rate", TRAIN_LABEL, False), ("eval/success_rate", EVAL_LABEL, True)]
    err = progress["Target error (cm): training vs evaluation"]
    assert [ln.key for ln in err.lines] == ["target_error_m", "eval/target_error_m"]
    assert "Falls (fraction of episodes): training vs evaluation" in progress
    # no episode_return in these rows: no empty plot for it
    assert not any("return" in t for t in progress)
    (rewards,) = [p for p in plots if p.section == REWARDS]
    keys = {k for r in rows for k in r["values"]}
    assert rewards.title == REWARD_TITLE
    assert {ln.key for ln in rewards.lines} == {k for k in keys if k.startswith("reward/")}
    assert rewards.lines[0].key == "reward/total"
    diagnostics = [p for p in plots if p.section == DIAGNOSTICS]
    diag_keys = {ln.key for p in diagnostics for ln in p.lines}
    assert {"learning_rate", "action_std", "loss/value", "env_steps_per_s"} <= diag_keys
    assert not any(k.startswith(("reward/", "eval/")) or k in ("success_rate", "fall_rate")
                   for k in diag_keys)
    assert [p.title for p in diagnostics][:2] == ["learning_rate", "action_std"]
    assert "loss/*" in [p.title for p in diagnostics]
    # every stored metric is plotted exactly once
    plotted = [ln.key for p in plots for ln in p.lines]
    assert sorted(plotted) == sorted(keys)


def test_reward_terms_are_sorted_by_magnitude_with_their_sign(default_run):
    order = reward_order(default_run)
    assert "reward/total" not in order

    def size(k: str) -> float:
        vals = [abs(r["values"][k]) for r in default_run[-50:] if k in r["values"]]
        return sum(vals) / len(vals)

    sizes = [size(k) for k in order]
    assert sizes == sorted(sizes, reverse=True) and sizes[0] > sizes[-1]
    (rewards,) = [p for p in plot_layout(default_run) if p.section == REWARDS]
    x, *ys = plot_data(default_run, rewards)
    assert list(x) == [r["iteration"] for r in default_run]
    for ln, y in zip(rewards.lines, ys, strict=True):  # plotted as stored, sign included
        assert list(y) == [r["values"][ln.key] for r in default_run]


def test_eval_points_are_dots_on_a_gapped_series_and_errors_are_in_cm(default_run):
    rows = _with_eval(default_run, 0.9, 0.04)
    plot = next(p for p in plot_layout(rows) if p.title.startswith("Target error"))
    x, train, ev = plot_data(rows, plot)
    assert train[-1] == pytest.approx(100 * rows[-1]["values"]["target_error_m"])
    have = [int(i) for i, v in zip(x, ev, strict=True) if not math.isnan(v)]
    assert have == [10, 20, 30, 40] and ev[9] == pytest.approx(4.0)
    series = plot_series(plot)
    assert series[2]["label"] == EVAL_LABEL and series[2]["spanGaps"] is True
    assert series[2]["points"]["show"] is True
    assert "points" not in series[1]


def test_y_axis_bounds_are_finite_and_hold_every_value(default_run, floor_run):
    """uPlot's own auto-range breaks on NaN (rows without the metric): bounds come from here."""
    rows = _with_eval(default_run, 0.9, 0.04)
    for plot in plot_layout(rows) + plot_layout(floor_run):
        values = plot_data(rows if plot in plot_layout(rows) else floor_run, plot)
        lo, hi = y_range(plot, values)
        ys = [v for y in values[1:] for v in y if math.isfinite(v)]
        assert math.isfinite(lo) and math.isfinite(hi) and lo < hi, plot.title
        assert all(lo <= v <= hi for v in ys), (plot.title, lo, hi, min(ys), max(ys))
        if plot.rate:
            assert (lo, hi) == (-0.02, 1.02)
    flat = plot_layout([{"iteration": 1, "values": {"learning_rate": 1e-5}}])[0]
    lo, hi = y_range(flat, plot_data([{"iteration": 1, "values": {"learning_rate": 1e-5}}], flat))
    assert 0 < lo < 1e-5 < hi < 2e-5


def test_verdict_names_the_learning_rate_floor_only_when_it_is_there(default_run, floor_run):
    healthy = verdict(_with_eval(default_run, 0.9, 0.04))
    assert "barely learning" not in healthy
    assert "Evaluation (deterministic, as Evaluate) at iteration 40: SR **0.90** · " \
           "target error **4.0 cm** · falls 0%" in healthy
    stuck = verdict(floor_run)
    at_floor, n = lr_at_floor(floor_run)
    assert f"sat at its floor (1e-5) in {at_floor} of the last {n} iterations" in stuck
    assert "raise `ppo.desired_kl` (0.05 with `init_noise_std` 0.3)" in stuck.lower()
    assert "no probe yet" in stuck
    assert verdict([]).startswith("No metrics yet")


def test_verdict_explains_a_training_sr_far_below_the_evaluation(default_run):
    train_sr = default_run[-1]["values"]["success_rate"]
    low = verdict(_with_eval(default_run, min(1.0, train_sr + 0.5), 0.04))
    assert "far below the evaluation SR" in low and "evaluation is what to trust" in low
    assert f"Training (stochastic, randomised episodes) at iteration 40: SR **{train_sr:.2f}**" \
        in low
    close = verdict(_with_eval(default_run, train_sr, 0.04))
    assert "far below" not in close


def test_verdict_names_the_termination_that_ends_most_falling_episodes(default_run,
                                                                       falling_run):
    text = verdict(falling_run)
    assert falling_run[-1]["values"]["fall_rate"] == 1.0
    assert "**100 % of training motions fall.** Most episodes end by `anchor_height` (100 %" \
        in text
    assert "the torso's height leaves the reference's" in text
    assert "plausibility" in text
    assert "of training motions fall" not in verdict(default_run)  # pinned: nothing falls


def test_every_preset_says_what_to_expect():
    assert [p.name for p in PRESET_LIST] == list(PRESETS) == list(PRESET_HINTS)
    assert "quick CPU preview" in PRESETS and "full" in PRESETS
    cpu = preset_text("CPU 15 min, upper body (pinned pelvis)")
    assert "15 min" in cpu and "0.93-0.97" in cpu and "3.5-4.5 cm" in cpu and "3 seeds" in cpu
    g1 = preset_text("CPU 20 min, upper body, soft servos (G1)")
    assert "torque and target leads" in g1 and "SR 1.00" in g1 and "1.5-2.3 cm" in g1
    assert "3 seeds" in g1
    assert PRESETS["CPU 20 min, upper body, soft servos (G1)"]["target_feedforward"] is True
    whole = preset_text("CPU 60 min, whole body (floating base)")
    assert "SR 0.78" in whole and "6.5 cm" in whole and "9 % falls" in whole
    assert PRESETS["CPU 60 min, whole body (floating base)"]["target_feedforward"] is True
    ball = preset_text("CPU 30 min, ball skill (floating base)")
    assert "pickup rule 0.56" in ball and "25 % falls" in ball and "Best checkpoint" in ball
    assert PRESETS["CPU 30 min, ball skill (floating base)"]["ppo"]["entropy_coef"] == 0.0
    assert PRESETS["CPU 30 min, ball skill (floating base)"]["torque_feedforward"] is True
    assert "minute" in preset_text("quick CPU preview")
    assert "learns nothing useful" in preset_text("quick CPU preview").lower()
    assert "GPU" in preset_text("full")
    assert preset_text("no such preset") == ""


def test_page_shows_progress_first_reward_terms_folded_and_the_lr_verdict(
        env, floor_run, browser, shots):  # noqa: F811
    from app.services import jobs as jobs_service
    from storage.models import Job

    rows = _with_eval(floor_run, 0.8, 0.05)
    with env.db.session() as s:
        job = Job(kind="train", status="running", config={}, skill_ids=[])
        s.add(job)
        s.flush()
        job_id = int(job.id)
        jobs_service.add_metrics(s, job_id, [(r["iteration"], r["values"]) for r in rows])
    env.studio.refresh()
    page = browser.open_studio(env.url, env.token)
    page.tab("Train")
    page.wait_text(r"About a minute on CPU\. Learns nothing useful", 10)
    page.select("Preset", "CPU 15 min, upper body (pinned pelvis)")
    page.wait_text(r"evaluation SR 0\.93-0\.97, target error 3\.5-4\.5 cm", 10)
    page.select("Job", f"#{job_id} train · running")
    page.wait_text(r"The policy is barely learning", 30)
    page.wait_text(r"Evaluation \(deterministic, as Evaluate\) at iteration 40: SR 0\.80", 5)
    pg = page.page
    sr_title = pg.get_by_text("Success rate: training vs evaluation", exact=True).first
    reward_title = pg.get_by_text(REWARD_TITLE, exact=True).first
    reward_folder = pg.get_by_text(REWARDS, exact=True).first
    diag_folder = pg.get_by_text(DIAGNOSTICS, exact=True).first
    sr_title.scroll_into_view_if_needed()
    assert sr_title.is_visible()
    page.screenshot(shots, "progress")
    # the progress plots sit above both folders; the folders' plots are folded away
    assert sr_title.bounding_box()["y"] < reward_folder.bounding_box()["y"]
    assert reward_folder.bounding_box()["y"] < diag_folder.bounding_box()["y"]
    assert not reward_title.is_visible()
    assert not pg.get_by_text("learning_rate", exact=True).first.is_visible()
    # the evaluation series is drawn as points on a finite scale (NaN between probes)
    charts = pg.evaluate("""() => Object.values(window.__viserTestpoints.uplots).map(
        ({chart}) => ({title: chart.root.querySelector('.u-title')?.textContent,
                       series: chart.series.map((s, i) => ({label: s.label,
                         points: typeof s.points?.show === 'function'
                                 ? s.points.show(chart, i) : s.points?.show,
                                                        span: s.spanGaps})),
                       ymin: chart.scales.y.min, ymax: chart.scales.y.max}))""")
    sr_chart = next(c for c in charts if c["title"] == "Success rate: training vs evaluation")
    ev = next(s for s in sr_chart["series"] if s["label"] == EVAL_LABEL)
    assert ev["points"] is True and ev["span"] is True, sr_chart
    assert math.isfinite(sr_chart["ymin"]) and math.isfinite(sr_chart["ymax"])
    assert sr_chart["ymin"] <= 0.8 <= sr_chart["ymax"]
    reward_folder.click()
    wait_until(reward_title.is_visible, 10, "the reward terms plot after opening its folder")
    reward_title.evaluate("e => e.scrollIntoView({block: 'start'})")
    page.screenshot(shots, "reward-terms")
