"""The viewer's small pure helpers: plot grouping, evaluation table, warnings, colours, poses."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from app.viewer.panels.goal import ellipsoid_pose
from app.viewer.panels.library import skill_warnings
from app.viewer.panels.replay import evaluation_table
from app.viewer.panels.scrub import confidence_colors
from app.viewer.panels.train import metric_groups


def test_metric_groups_split_rewards_success_and_error():
    keys = ["reward/anchor_pos", "reward/target_pos", "success_rate", "target_error_m",
            "episode_length", "env_steps_per_s"]
    groups = metric_groups(keys)
    assert groups == {"Rewards": ["reward/anchor_pos", "reward/target_pos"],
                      "Success rate": ["success_rate"], "Target error": ["target_error_m"]}
    assert metric_groups(["loss/value"]) == {}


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
