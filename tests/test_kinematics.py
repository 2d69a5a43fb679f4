"""Kinematics: motions from joint trajectories via MuJoCo, link trajectories, resampling."""

from __future__ import annotations

import io

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from skills.kinematics import link_trajectory, motion_from_qpos, resample, robot_model
from skills.motion import Motion, MotionError
from skills.robots import get_robot


def swing_motion(robot, fps: float = 60.0, seconds: float = 2.0) -> Motion:
    """A smooth made-up motion: the root walks and turns, every joint oscillates."""
    t = np.arange(int(seconds * fps)) / fps
    T, J = len(t), robot.num_joints
    root_pos = np.stack([0.5 * t, 0.1 * np.sin(2 * t), robot.default_root_height
                         + 0.03 * np.sin(5 * t)], axis=1)
    yaw = 0.6 * t
    root_quat = Rotation.from_euler("zyx", np.stack([yaw, 0.1 * np.sin(3 * t),
                                                      0.05 * t], 1)).as_quat()[:, [3, 0, 1, 2]]
    model = robot_model(robot)
    lo = model.jnt_range[[model.joint(n).id for n in robot.joint_names], 0]
    hi = model.jnt_range[[model.joint(n).id for n in robot.joint_names], 1]
    mid, amp = (lo + hi) / 2, (hi - lo) / 4
    phase = np.linspace(0, np.pi, J)
    joint_pos = mid + amp * np.sin(3 * t[:, None] + phase)
    assert joint_pos.shape == (T, J)
    return motion_from_qpos(robot, fps, root_pos, root_quat, joint_pos,
                            meta={"source": "test"})


def test_body_quantities_match_mujoco_and_finite_differences():
    robot = get_robot("humanoid")
    motion = swing_motion(robot)
    model = robot_model(robot)
    data = mujoco.MjData(model)
    # poses: set qpos directly and compare one frame
    t = 37
    data.qpos[:3] = motion.root_pos[t]
    data.qpos[3:7] = motion.root_quat[t]
    for i, n in enumerate(robot.joint_names):
        data.qpos[model.jnt_qposadr[model.joint(n).id]] = motion.joint_pos[t, i]
    mujoco.mj_kinematics(model, data)
    hand = motion.body_index("right_hand")
    np.testing.assert_allclose(motion.body_pos_w[t, hand], data.xpos[model.body("right_hand").id],
                               atol=1e-5)
    # velocities agree with finite differences of the positions and orientations
    dt = 1.0 / motion.fps
    fd = (motion.body_pos_w[2:] - motion.body_pos_w[:-2]) / (2 * dt)
    np.testing.assert_allclose(motion.body_lin_vel_w[1:-1], fd, atol=0.05)
    q = motion.body_quat_w[:, hand][:, [1, 2, 3, 0]].astype(np.float64)
    rot = Rotation.from_quat(q)
    fd_ang = (rot[2:] * rot[:-2].inv()).as_rotvec() / (2 * dt)
    np.testing.assert_allclose(motion.body_ang_vel_w[1:-1, hand], fd_ang, atol=0.1)
    fd_root = (motion.root_pos[2:] - motion.root_pos[:-2]) / (2 * dt)
    np.testing.assert_allclose(motion.root_lin_vel[1:-1], fd_root, atol=0.02)
    fd_j = (motion.joint_pos[2:] - motion.joint_pos[:-2]) / (2 * dt)
    np.testing.assert_allclose(motion.joint_vel[1:-1], fd_j, atol=1e-3)
    # and it survives the file format
    buf = io.BytesIO(motion.to_bytes())
    again = Motion.load(buf, joint_names=robot.joint_names)
    np.testing.assert_allclose(again.body_pos_w, motion.body_pos_w)
    assert again.meta == {"source": "test"}


def test_link_trajectory_is_the_site():
    robot = get_robot("humanoid_racket")
    motion = swing_motion(robot, seconds=1.0)
    pos, rot, vel = link_trajectory(robot, motion, "racket_sweet_spot")
    assert pos.shape == (60, 3) and rot.shape == (60, 3, 3)
    np.testing.assert_allclose(np.einsum("tij,tkj->tik", rot, rot), np.tile(np.eye(3), (60, 1, 1)),
                               atol=1e-6)
    fd = np.gradient(pos, 1 / motion.fps, axis=0)
    np.testing.assert_allclose(vel[1:-1], fd[1:-1], atol=0.1)
    hand, _, _ = link_trajectory(robot, motion, "right_hand")
    assert np.allclose(np.linalg.norm(pos - hand, axis=1), 0.48, atol=0.01)
    with pytest.raises(MotionError, match="no interaction link 'tail'"):
        link_trajectory(robot, motion, "tail")


def test_resample_keeps_duration_and_interpolates():
    robot = get_robot("humanoid")
    motion = swing_motion(robot, fps=30.0, seconds=2.0)
    out = resample(motion, 50.0)
    assert out.fps == 50.0
    assert out.duration_s == pytest.approx(motion.duration_s, abs=1 / 50)
    assert out.num_frames == int(motion.duration_s * 50) + 1
    # frame at t = 0.2 s exists in both
    np.testing.assert_allclose(out.body_pos_w[10], motion.body_pos_w[6], atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(out.body_quat_w, axis=-1), 1.0, atol=1e-5)
    # between samples the rotation is a slerp: halfway angle
    mid = resample(motion, 60.0)
    r0 = Rotation.from_quat(motion.root_quat[3][[1, 2, 3, 0]])
    r1 = Rotation.from_quat(motion.root_quat[4][[1, 2, 3, 0]])
    rm = Rotation.from_quat(mid.root_quat[7][[1, 2, 3, 0]])
    assert (r0.inv() * rm).magnitude() == pytest.approx((r0.inv() * r1).magnitude() / 2,
                                                         abs=1e-4)


def test_bad_inputs_are_refused():
    robot = get_robot("humanoid")
    T, J = 10, robot.num_joints
    ok = dict(root_pos=np.zeros((T, 3)), root_quat=np.tile([1.0, 0, 0, 0], (T, 1)),
              joint_pos=np.zeros((T, J)))
    with pytest.raises(MotionError, match="joint_pos has shape"):
        motion_from_qpos(robot, 30, **{**ok, "joint_pos": np.zeros((T, J - 1))})
    bad = np.zeros((T, J))
    bad[4, 2] = np.nan
    with pytest.raises(MotionError, match="non-finite values \\(first at frame 4\\)"):
        motion_from_qpos(robot, 30, **{**ok, "joint_pos": bad})
    with pytest.raises(MotionError, match="fps must be a positive"):
        motion_from_qpos(robot, 0, **ok)
    with pytest.raises(MotionError, match="at least 2 frames"):
        motion_from_qpos(robot, 30, root_pos=np.zeros((1, 3)),
                         root_quat=np.array([[1.0, 0, 0, 0]]), joint_pos=np.zeros((1, J)))
    with pytest.raises(MotionError, match="fps must be a positive"):
        resample(motion_from_qpos(robot, 30, **ok), -1)
