"""The reach benchmark's IK oracle and summary (benchmarks/bench_reach.py), on the bundled
forehand: real mink and MuJoCo kinematics."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_reach import ik_offsets, schedule, summarise  # noqa: E402

from skills.examples.library import get_example  # noqa: E402
from skills.kinematics import (  # noqa: E402
    joint_qpos_indices,
    qpos_trajectory,
    robot_model,
    site_positions,
)
from skills.robots import get_robot  # noqa: E402


def test_the_oracle_s_offsets_put_the_link_on_each_target():
    ex = get_example("example-forehand")
    motion = ex.motion()
    skill, robot = ex.skill(motion), get_robot(ex.robot)
    targets = skill.sample_goals(4, np.random.default_rng(1))
    targets.time_offset[:] = 0.0
    dq = ik_offsets(robot, skill, motion, targets)
    f = skill.nominal.frame
    q = qpos_trajectory(robot, motion.root_pos[f:f + 1].astype(float),
                        motion.root_quat[f:f + 1].astype(float),
                        motion.joint_pos[f:f + 1].astype(float))
    jq = joint_qpos_indices(robot_model(robot), robot.joint_names)
    site = robot.interaction_links[skill.interaction.link]
    for i in range(4):
        qi = q.copy()
        qi[0, jq] += dq[i]
        reached = site_positions(robot, qi, [site])[0, 0]
        assert np.linalg.norm(reached - targets.position[i]) < 0.01, i
    assert np.abs(dq).max() > 0.01  # the targets were off the nominal point


def test_the_fade_and_the_summary():
    t = np.linspace(0.0, 2.0, 201)
    s = schedule(t, np.array([1.0]), ramp=0.5, early=0.1)[:, 0]
    assert s[t <= 0.4 - 1e-9].max() == 0.0 and s[t >= 0.9].min() == 1.0
    assert np.all(np.diff(s) >= 0)
    out = [{"min_dist_m": 0.02, "fallen": False}, {"min_dist_m": 0.2, "fallen": False},
           {"min_dist_m": None, "fallen": True}, {"min_dist_m": 0.05, "fallen": True}]
    r = summarise(out, np.array([0.01, 0.3, 0.2, 0.02]), tol=0.1)
    assert r["sr"] == 0.25 and r["fall_rate"] == 0.5
    assert abs(r["error_mean_m"] - 0.09) < 1e-9  # the fallen episode without a distance: left out
    assert r["near_sr"] == 0.5 and r["far_sr"] == 0.0
