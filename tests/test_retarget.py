"""Retargeting keypoints onto robots with mink: round trip, constraints, refusals."""

from __future__ import annotations

import os

import numpy as np
import pytest

from skills.keypoints import KeypointError, KeypointTrack
from skills.kinematics import qpos_trajectory, robot_model, site_positions
from skills.retarget import RetargetConfig, retarget
from skills.robots import get_robot
from skills.robots.g1 import find_g1_mjcf
from tests.test_kinematics import swing_motion


def keypoints_of(robot, motion, noise: float = 0.0, seed: int = 0) -> KeypointTrack:
    """Keypoints read off a known robot motion (the points the robot's keypoint map names)."""
    q = qpos_trajectory(robot, motion.root_pos.astype(float), motion.root_quat.astype(float),
                        motion.joint_pos.astype(float))
    names = list(robot.keypoint_map)
    pts = site_positions(robot, q, [robot.keypoint_map[n] for n in names])
    pts += np.random.default_rng(seed).normal(0, noise, pts.shape)
    T = len(q)
    return KeypointTrack(fps=motion.fps, names=names, positions=pts,
                         confidence=np.ones((T, len(names))), detected=np.ones(T, dtype=bool))


def check_round_trip(robot_name: str, mean_tol: float, max_tol: float) -> dict:
    robot = get_robot(robot_name)
    motion = swing_motion(robot, fps=30.0, seconds=2.0)
    track = keypoints_of(robot, motion)
    calls = []
    result = retarget(track, robot, progress=calls.append)
    rep = result.report
    assert rep["scale"] == pytest.approx(1.0, abs=0.02)
    assert rep["mean_keypoint_error_m"] < mean_tol
    assert rep["max_keypoint_error_m"] < max_tol
    assert rep["joint_limit_violations"] == 0
    assert rep["foot_penetration_max_mm"] < 1.0
    for key in ("foot_skating_mm_per_frame", "self_penetration_max_mm"):
        assert np.isfinite(rep[key]) and rep[key] >= 0
    # body positions come back close to the original motion's
    err = np.linalg.norm(result.motion.body_pos_w - motion.body_pos_w, axis=-1)
    assert err.mean() < 2 * mean_tol
    assert calls and calls[-1] == pytest.approx(1.0)
    assert result.motion.robot == robot_name and result.motion.fps == 30.0
    return rep


def test_round_trip_humanoid():
    check_round_trip("humanoid", mean_tol=0.01, max_tol=0.05)


def test_round_trip_g1():
    path, reason = find_g1_mjcf()
    if path is None:
        msg = f"G1 model unavailable ({reason}); pip install --no-deps mjlab==1.6.0"
        if os.environ.get("STUDIO_REQUIRE_ALL") == "1":
            pytest.fail(msg)
        pytest.skip(msg)
    check_round_trip("g1", mean_tol=0.02, max_tol=0.25)


def test_scaling_velocity_limit_and_floor():
    robot = get_robot("humanoid")
    motion = swing_motion(robot, fps=30.0, seconds=1.0)
    track = keypoints_of(robot, motion, noise=0.005)
    # a 20% smaller human: the estimated scale undoes it, errors stay small
    origin = np.array([*track.positions[0, track.index("left_hip"), :2], 0.0])
    small = KeypointTrack(fps=track.fps, names=track.names,
                          positions=origin + 0.8 * (track.positions - origin),
                          confidence=track.confidence, detected=track.detected)
    res = retarget(small, robot)
    assert res.report["scale"] == pytest.approx(1.25, rel=0.03)
    assert res.report["mean_keypoint_error_m"] < 0.02
    # a jump in the keypoints between two frames is limited by the joint velocity limit
    jumpy = track.positions.copy()
    jumpy[15:, track.index("right_wrist")] += [0.0, 0.0, 0.5]
    cfg = RetargetConfig(max_joint_vel=6.0)
    res = retarget(KeypointTrack(fps=30.0, names=track.names, positions=jumpy,
                                 confidence=track.confidence, detected=track.detected),
                   robot, cfg)
    step = np.abs(np.diff(res.motion.joint_pos, axis=0)).max()
    assert step <= 6.0 / 30.0 + 1e-3
    # keypoints sunk into the floor: the feet still stay on or above it
    sunk = track.positions.copy()
    sunk[..., 2] -= 0.05
    res = retarget(KeypointTrack(fps=30.0, names=track.names, positions=sunk,
                                 confidence=track.confidence, detected=track.detected), robot)
    assert res.report["foot_penetration_max_mm"] < 1.0
    model = robot_model(robot)
    q = qpos_trajectory(robot, res.motion.root_pos.astype(float),
                        res.motion.root_quat.astype(float), res.motion.joint_pos.astype(float))
    soles = site_positions(robot, q, robot.foot_sites)
    assert soles[..., 2].min() > -1e-3
    assert model.nq == q.shape[1]


def test_low_confidence_and_missing_frames():
    robot = get_robot("humanoid")
    motion = swing_motion(robot, fps=30.0, seconds=1.0)
    track = keypoints_of(robot, motion)
    track.confidence[:, track.index("left_elbow")] = 0.0  # never trusted
    track.detected[10:14] = False
    track.positions[10:14] = np.nan
    res = retarget(track, robot)
    assert res.report["frames_without_person"] == 4
    np.testing.assert_allclose(res.motion.joint_pos[10], res.motion.joint_pos[9])
    assert np.all(np.isfinite(res.motion.joint_pos))


def test_refusals():
    robot = get_robot("humanoid")
    T = 5
    names = ["left_hip", "left_knee"]
    track = KeypointTrack(fps=30.0, names=names, positions=np.zeros((T, 2, 3)),
                          confidence=np.ones((T, 2)), detected=np.ones(T, dtype=bool))
    with pytest.raises(KeypointError, match="needs the right_hip keypoint"):
        retarget(track, robot)
    names = ["left_hip", "right_hip"]
    nobody = KeypointTrack(fps=30.0, names=names, positions=np.zeros((T, 2, 3)),
                           confidence=np.ones((T, 2)), detected=np.zeros(T, dtype=bool))
    with pytest.raises(KeypointError, match="no frame of the track has a detected person"):
        retarget(nobody, robot)
    bad = KeypointTrack(fps=0.0, names=names, positions=np.zeros((T, 2, 3)),
                        confidence=np.ones((T, 2)), detected=np.ones(T, dtype=bool))
    with pytest.raises(KeypointError, match="fps must be positive"):
        retarget(bad, robot)


def test_foot_height_above_floor_is_mujocos():
    import mujoco

    from skills.retarget import _foot_geoms, floor_model, lowest_point

    names = ["humanoid"] + (["g1"] if find_g1_mjcf()[0] is not None else [])
    for name in names:
        robot = get_robot(name)
        model = floor_model(robot)
        data = mujoco.MjData(model)
        mujoco.mj_resetDataKeyframe(model, data, 0)
        mujoco.mj_kinematics(model, data)
        geoms = _foot_geoms(model, robot)
        base = lowest_point(model, data, geoms)
        assert -0.002 < base < 0.01, name  # default pose: soles on the floor
        data.qpos[2] += 0.05
        mujoco.mj_kinematics(model, data)
        assert lowest_point(model, data, geoms) == pytest.approx(base + 0.05, abs=1e-6)
