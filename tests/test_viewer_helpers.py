"""The viewer's small pure helpers: plot grouping, evaluation table, warnings, colours, poses,
contact runs and strips, object shapes and placement, the sweep table and curves."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from app.viewer.panels.goal import ellipsoid_pose
from app.viewer.panels.library import skill_warnings
from app.viewer.panels.replay import evaluation_table
from app.viewer.panels.scrub import confidence_colors
from app.viewer.panels.train import plot_layout


def test_plot_layout_splits_progress_rewards_and_diagnostics():
    keys = ["reward/anchor_pos", "reward/target_pos", "success_rate", "target_error_m",
            "episode_length_s", "env_steps_per_s"]
    layout = plot_layout([{"iteration": 1, "values": {k: 1.0 for k in keys}}])
    assert [(p.section, [ln.key for ln in p.lines]) for p in layout] == [
        ("Training progress", ["success_rate"]), ("Training progress", ["target_error_m"]),
        ("Reward terms", ["reward/anchor_pos", "reward/target_pos"]),
        ("Diagnostics", ["env_steps_per_s"]), ("Diagnostics", ["episode_length_s"])]
    assert [p.section for p in plot_layout([{"iteration": 1, "values": {"loss/value": 0.1}}])
            ] == ["Diagnostics"]


def test_evaluation_table_has_a_row_per_skill_and_a_total():
    report = {"sr": 0.5, "gsr": 0.25, "target_error_mean_m": 0.08, "target_error_p90_m": None,
              "fall_rate": 0.0, "imitation_error_m": 0.03,
              "skills": [{"skill_id": 1, "name": "kick", "sr": 0.5, "gsr": 0.25,
                          "target_error_mean_m": 0.08, "target_error_p90_m": 0.12,
                          "fall_rate": 0.0, "imitation_error_m": 0.03}]}
    lines = evaluation_table(report).splitlines()
    assert lines[0].startswith("| skill | SR | GSR |")
    assert lines[2] == "| kick | 0.500 | 0.250 | 0.080 | 0.120 | 0.000 | 0.030 |"
    assert lines[3] == "| **all** | 0.500 | 0.250 | 0.080 | - | 0.000 | 0.030 |"


def test_skill_warnings_name_what_is_missing():
    good = {"robot": "humanoid", "nominal": {"speed": 2.0},
            "interaction": {"window": [10, 20]}, "goal": {"offset_std": [0.1, 0.1, 0.1]}}
    assert skill_warnings(good) == []
    bad = {"robot": "g1", "nominal": None, "interaction": {"window": [5, 6]},
           "goal": {"offset_std": [0, 0, 0]}}
    warnings = skill_warnings(bad, robots_ok={"humanoid"})
    assert len(warnings) == 4
    assert any("nominal" in w for w in warnings) and any("3 frames" in w for w in warnings)
    assert any("single point" in w for w in warnings) and any("'g1'" in w for w in warnings)


def test_confidence_colours_run_red_to_green():
    c = confidence_colors(np.array([0.0, 0.5, 1.0, 7.0]))
    assert c.dtype == np.uint8 and c.shape == (4, 3)
    assert tuple(c[0]) == (230, 60, 50) and tuple(c[2]) == (40, 200, 80)
    assert tuple(c[3]) == tuple(c[2])  # clipped


def test_ellipsoid_pose_is_a_rotation_onto_the_axes():
    axes = Rotation.random(random_state=1).as_matrix()
    axes[:, 2] *= -1  # a left-handed eigenvector basis, as eigh may return
    w, x, y, z = ellipsoid_pose(axes)
    r = Rotation.from_quat([x, y, z, w]).as_matrix()
    for i in range(3):  # each principal axis maps onto itself up to sign
        assert abs(abs(r[:, i] @ axes[:, i]) - 1.0) < 1e-9


def test_contact_runs_default_run_and_suggested_window():
    from app.viewer.objects import contact_runs, default_run, runs_text, suggest_window

    flags = np.zeros(40, dtype=bool)
    flags[0:5] = flags[20:31] = flags[39] = True
    runs = contact_runs(flags)
    assert runs == [(0, 4), (20, 30), (39, 39)]
    assert runs_text(runs) == "0-4, 20-30, 39"
    assert contact_runs(np.zeros(5, dtype=bool)) == [] and contact_runs(None) == []
    assert default_run(runs) == 1  # a run from frame 0 is an object already held
    assert default_run([(0, 3)]) == 0
    assert suggest_window(runs[1], 40, 5) == (20, (15, 25))
    assert suggest_window(runs[2], 40, 5) == (39, (34, 39))  # clipped to the motion
    assert suggest_window((2, 9), 40, 5) == (2, (0, 7))


def test_contact_strip_marks_runs_window_and_frame():
    from app.viewer.objects import CONTACT_COLOR, strip_html

    flags = np.zeros(10, dtype=bool)
    flags[5:8] = True
    html = strip_html(flags, frame=6, window=(4, 8), contact_frame=5)
    assert 'data-contact-runs="5-7"' in html and 'data-window="4-8"' in html
    assert 'data-frame="6"' in html and "frame 6: contact" in html
    assert f"{CONTACT_COLOR} 50.000%" in html and f"{CONTACT_COLOR} 80.000%" in html
    assert "frames none" in strip_html(np.zeros(3, dtype=bool))


def test_object_shapes_and_placement():
    from app.viewer.objects import object_shape, placed_position

    assert object_shape({"kind": "none"}, {"kind": "ball", "radius": 0.2}) == {
        "kind": "ball", "radius": 0.2}  # the motion's meta when the fields say none
    assert object_shape({"kind": "box", "size": [0.1, 0.2, 0.3]}) == {
        "kind": "box", "size": [0.1, 0.2, 0.3]}
    assert object_shape(None) is None and object_shape({"kind": "none"}) is None
    ball, box = {"kind": "ball", "radius": 0.11}, {"kind": "box", "size": [0.4, 0.4, 0.3]}
    assert placed_position([0.3, -0.1, 0.05], "right_foot", ball) == [0.3, -0.1, 0.11]
    assert placed_position([0.3, -0.1, 0.9], "right_hand", ball) == [0.3, -0.1, 0.9]
    assert placed_position([0.3, -0.1, 0.9], "right_hand", box) == [0.3, -0.1, 0.15]


def test_success_options_follow_the_object_kind():
    from app.viewer.panels.objectfields import success_options

    assert success_options("ball") == ("none", "pickup", "layup", "dribble", "placed")
    assert success_options("box") == ("none", "pickup", "placed")
    assert success_options("none") == ("none",)


SWEEP = {"episodes_per_value": 2, "rows": [
    {"property": "baseline", "factor": 1.0, "skill": "pickup", "rule": "pickup",
     "object_success_rate": 0.5, "sr": 1.0},
    {"property": "radius", "factor": 0.5, "skill": "pickup", "rule": "pickup",
     "object_success_rate": 0.0, "sr": 0.5},
    {"property": "radius", "factor": 1.5, "skill": "pickup", "rule": "pickup",
     "object_success_rate": None, "sr": 0.25},
    {"property": "density", "factor": 2.0, "skill": "pickup", "rule": "pickup",
     "object_success_rate": 1.0, "sr": 0.75}]}


def test_sweep_table_series_and_factors():
    from app.viewer.panels.sweep import parse_factors, sweep_series, sweep_table

    lines = sweep_table(SWEEP).splitlines()
    assert lines[0] == "| property | factor | skill | rule | rule success rate | SR |"
    assert lines[2] == "| baseline | 1 | pickup | pickup | 0.500 | 1.000 |"
    assert lines[4] == "| radius | 1.5 | pickup | pickup | - | 0.250 |"
    xs, series = sweep_series(SWEEP)
    assert xs.tolist() == [0.5, 1.0, 1.5, 2.0]
    assert set(series) == {"radius rule", "radius SR", "density rule", "density SR"}
    assert np.allclose(series["radius SR"], [0.5, 1.0, 0.25, np.nan], equal_nan=True)
    assert np.allclose(series["density rule"], [np.nan, 0.5, np.nan, 1.0], equal_nan=True)
    assert parse_factors("0.5, 0.9 1.2", "radius") == [0.5, 0.9, 1.2]
    assert parse_factors("  ", "radius") == []
    with pytest.raises(ValueError, match="radius factors: 'x' is not a number"):
        parse_factors("0.5, x", "radius")


def test_object_outcome_words():
    from app.viewer.panels.replay import object_outcome

    r = {"object": {"kind": "ball", "success": "pickup"},
         "outcome": {"rule_success": False, "object_error_m": 0.1234}}
    assert object_outcome(r) == ["pickup rule missed", "ball error 0.123 m"]
    r = {"object": {"kind": "ball", "success": "dribble"}, "outcome": {"rule_success": 0.4}}
    assert object_outcome(r) == ["dribble rule 0.40"]
    assert object_outcome({"object": {"kind": "none"}, "outcome": {}}) == []


def test_launch_config_adds_the_budget_and_the_start_only_when_chosen():
    from app.viewer.panels.train import PRESETS, launch_config

    plain = launch_config("quick CPU preview", "humanoid", 0.0, None)
    assert plain == {**PRESETS["quick CPU preview"], "robot": "humanoid"}
    assert "max_minutes" not in plain and "init_checkpoint_id" not in plain
    full = launch_config("quick CPU preview", None, 12.5, {"id": 7, "iteration": 3})
    assert full["max_minutes"] == 12.5 and full["init_checkpoint_id"] == 7
    assert "robot" not in full
    assert "max_minutes" not in PRESETS["quick CPU preview"]  # the preset itself is untouched
