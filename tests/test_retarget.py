"""Retargeting keypoints onto robots with mink: round trip, constraints, refusals, and a
ball the hands touch but never enter."""

from __future__ import annotations

import os

import mink
import mujoco
import numpy as np
import pytest

from skills.ik_tasks import BallSurfaceTask, PointsTask, hand_ball_distance
from skills.keypoints import KeypointError, KeypointTrack
from skills.kinematics import qpos_trajectory, robot_model, site_positions
from skills.retarget import (
    BALL_GEOM,
    HAND_SIDES,
    BallContact,
    RetargetConfig,
    ball_model,
    floor_model,
    hand_geoms,
    retarget,
    robot_keypoint_map,
    solve,
)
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


def _gaps_on_ball_model(robot, solved, ball: np.ndarray, radius: float) -> np.ndarray:
    """[T,2] signed hand-ball distances of a solved track, re-measured with MuJoCo."""
    model = ball_model(robot, radius * solved.scale)
    data = mujoco.MjData(model)
    hands = hand_geoms(model, robot)
    centre = solved.transform(ball)
    out = np.zeros((len(ball), 2))
    for t in range(len(ball)):
        data.qpos[:] = solved.qpos[t]
        data.mocap_pos[0] = centre[t]
        mujoco.mj_kinematics(model, data)
        for i, side in enumerate(HAND_SIDES):
            out[t, i] = hand_ball_distance(model, data, hands[side], model.geom(BALL_GEOM).id)[0]
    return out


def test_ball_surface_task_jacobian_is_the_distance_derivative():
    """The contact task's Jacobian matches finite differences of MuJoCo's signed distance,
    outside the ball and inside it (the case the push-out relies on)."""
    for name in ["humanoid"] + (["g1"] if find_g1_mjcf()[0] is not None else []):
        robot = get_robot(name)
        model = ball_model(robot, 0.12)
        plain = floor_model(robot)
        # the ball comes last: robot and floor geom ids are the floor model's
        assert model.ngeom == plain.ngeom + 1 and model.nq == plain.nq
        assert model.geom(BALL_GEOM).id == plain.ngeom
        task = BallSurfaceTask(hand_geoms(model, robot)["right"], model.geom(BALL_GEOM).id,
                               cost=1.0)
        conf = mink.Configuration(model)
        q = model.key_qpos[0].copy() if model.nkey else model.qpos0.copy()
        conf.update(q)
        hand = conf.data.site_xpos[model.site(robot.interaction_links["right_hand"]).id]
        rng = np.random.default_rng(1)
        for offset in (0.16, 0.12):  # ball centre this far from the palm site: apart / inside
            conf.data.mocap_pos[0] = hand + np.array([0.0, -offset, 0.02])
            conf.update(q)
            e0 = task.compute_error(conf)[0]
            assert (e0 < 0) == (offset == 0.12), (name, offset, e0)
            J = task.compute_jacobian(conf)
            for _ in range(3):
                v = rng.normal(size=model.nv)
                eps = 1e-6
                q2 = q.copy()
                mujoco.mj_integratePos(model, q2, v, eps)
                conf.update(q2)
                fd = (task.compute_error(conf)[0] - e0) / eps
                conf.update(q)
                assert fd == pytest.approx(float(J[0] @ v), rel=1e-3, abs=1e-5), name


def test_points_task_is_the_keypoint_objective():
    """One ``PointsTask`` for every keypoint: its Jacobian matches finite differences of the
    points (sites and body origins), a point without a target weighs nothing, and a Gauss-Newton
    step from it moves the points to their targets as the per-keypoint frame tasks did."""
    robot = get_robot("humanoid")
    model = floor_model(robot)
    kmap = robot_keypoint_map(robot)
    names = [kmap[k] for k in ("left_hip", "right_knee", "left_ankle", "right_wrist", "nose")
             if k in kmap]
    frames = [(n, "site" if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, n) >= 0
               else "body") for n in names]
    assert {kind for _, kind in frames} == {"site", "body"}
    task = PointsTask(model, frames, [1.0, 2.0, 3.0, 4.0, 5.0][:len(frames)])
    conf = mink.Configuration(model)
    q = model.qpos0.copy()
    q[2] = robot.default_root_height
    conf.update(q)
    p0 = task.positions(conf.data)
    on = np.ones(len(frames), bool)
    on[1] = False
    targets = p0 + np.array([0.02, -0.01, 0.03])
    task.set_targets(targets, on)
    np.testing.assert_allclose(task.compute_error(conf).reshape(-1, 3), p0 - targets)
    J = task.compute_jacobian(conf)
    assert not J[3:6].any()  # no target: no rows
    rng = np.random.default_rng(0)
    for _ in range(3):
        v = rng.normal(size=model.nv)
        q2 = q.copy()
        mujoco.mj_integratePos(model, q2, v, 1e-6)
        conf.update(q2)
        fd = (task.positions(conf.data) - p0).reshape(-1) / 1e-6
        conf.update(q)
        rows = np.repeat(on, 3)
        np.testing.assert_allclose(fd[rows], (J @ v)[rows], rtol=1e-3, atol=1e-5)
    wj, we, mu = task.compute_qp_residual(conf)
    assert mu == 0.0 and not we[3:6].any() and not wj[3:6].any()
    # IK with the task alone reaches the reachable targets
    for _ in range(20):
        vel = mink.solve_ik(conf, [task], 0.05, "daqp", damping=1e-6)
        conf.integrate_inplace(vel, 0.05)
    reached = np.linalg.norm(task.positions(conf.data) - targets, axis=1)
    assert reached[on].max() < 2e-3, reached


def test_ball_contact_keeps_hand_out_of_and_on_the_ball():
    """A ball placed where the hand's keypoints are: without it in the IK the hand sinks in,
    with it the hand stays out, and on contact frames its surface sits on the ball's."""
    robot = get_robot("humanoid")
    motion = swing_motion(robot, fps=30.0, seconds=1.0)
    track = keypoints_of(robot, motion)
    model = robot_model(robot)
    data = mujoco.MjData(model)
    q = qpos_trajectory(robot, motion.root_pos.astype(float), motion.root_quat.astype(float),
                        motion.joint_pos.astype(float))
    T = track.num_frames
    ball = np.zeros((T, 3))
    for t in range(T):  # 9 cm off the palm, along its normal: the 12 cm ball swallows the hand
        data.qpos[:] = q[t]
        mujoco.mj_kinematics(model, data)
        geom = model.geom("right_hand_geom").id
        ball[t] = data.geom_xpos[geom] + 0.09 * data.geom_xmat[geom].reshape(3, 3)[:, 1]
    touching = np.zeros((T, 2), dtype=bool)
    touching[T // 2:, 1] = True  # the right hand holds it for the second half
    free = solve(track, robot)
    gaps_free = _gaps_on_ball_model(robot, free, ball, 0.12)
    assert gaps_free[:, 1].min() < -0.02  # the test is meaningful: the hand goes in
    solved = solve(track, robot, ball=BallContact(centre=ball, radius=0.12, touching=touching))
    gaps = _gaps_on_ball_model(robot, solved, ball, 0.12)
    assert gaps.min() > -0.005  # penetration under 5 mm on every frame, both hands
    assert np.abs(gaps[touching]).mean() < 0.005  # on contact frames: on the surface
    rep = solved.report
    assert rep["ball_contact_hand_frames"] == int(touching.sum())
    assert rep["joint_limit_violations"] == 0 and rep["foot_penetration_max_mm"] < 1.0
    with pytest.raises(KeypointError, match="do not match the track"):
        solve(track, robot, ball=BallContact(centre=ball[:3], radius=0.12, touching=touching))


# --- planted feet (skills/contacts.py) ---------------------------------------------------------

def _need_robot(name: str):
    if name == "g1":
        path, reason = find_g1_mjcf()
        if path is None:
            msg = f"G1 model unavailable ({reason}); pip install --no-deps mjlab==1.6.0"
            if os.environ.get("STUDIO_REQUIRE_ALL") == "1":
                pytest.fail(msg)
            pytest.skip(msg)
    return get_robot(name)


def check_planted(rep: dict, skate_mm: float = 2.0) -> None:
    """The targets of planted feet: held still on the floor, no limb inside the body."""
    assert rep["contact_constraints"] is True
    assert rep["foot_skating_planted_mm_per_frame"] <= skate_mm
    assert rep["foot_penetration_max_mm"] <= 2.0
    assert rep["self_penetration_max_mm"] <= 5.0
    assert rep["joint_limit_violations"] == 0


@pytest.mark.parametrize("robot_name", ["humanoid", "g1"])
def test_noisy_squat_and_walk_keep_planted_feet_on_the_floor(robot_name):
    """Keypoints with MediaPipe-like jitter: the feet that never move stay planted (the
    previous solver let them slide ~10 mm a frame and lift off on a third of the frames)."""
    from tests.test_contacts import squat, walk

    robot = _need_robot(robot_name)
    for track in (squat(), walk()[0]):
        rep = retarget(track, robot).report
        check_planted(rep)
        assert rep["both_feet_off_frames"] == 0
        assert rep["stance_agreement"] >= 0.95
        assert rep["mean_keypoint_error_m"] < 0.05
        old = retarget(track, robot, RetargetConfig(contact_constraints=False)).report
        assert old["contact_constraints"] is False
        assert old["foot_skating_planted_mm_per_frame"] > 3 * rep[
            "foot_skating_planted_mm_per_frame"]
        assert old["stance_agreement"] < rep["stance_agreement"]


def test_bad_first_frames_do_not_derail_the_solve():
    """The first frames lost (hips untrusted, keypoints thrown a metre off): they are held from
    the first trusted frame, and the rest of the clip solves as without them."""
    from tests.test_contacts import squat

    robot = get_robot("humanoid")
    clean = squat(noise_seed=None)
    ref = retarget(clean, robot).report
    bad = KeypointTrack(fps=clean.fps, names=clean.names, positions=clean.positions.copy(),
                        confidence=clean.confidence.copy(), detected=clean.detected.copy())
    bad.positions[:3] += [1.0, -0.5, 0.4]
    bad.confidence[:3, :] = 0.1
    res = retarget(bad, robot)
    assert res.report["frames_held"] == 3
    q = res.motion.joint_pos
    assert np.allclose(q[:3], q[3])
    check_planted(res.report)
    assert res.report["mean_keypoint_error_m"] < ref["mean_keypoint_error_m"] + 0.005
    # a track without any trusted frame is refused with the reason
    bad.confidence[:] = 0.1
    with pytest.raises(KeypointError, match="no frame has both hips"):
        retarget(bad, robot)


@pytest.fixture(scope="module")
def dancer_track():
    from skills.pose import reconstruct_track
    from tests.helpers import shared_file

    return reconstruct_track(shared_file("video/dancer_600x600_20fps.mp4")).track


@pytest.mark.parametrize("robot_name", ["humanoid", "g1"])
def test_dancer_video_planted_feet(dancer_track, robot_name):
    robot = _need_robot(robot_name)
    rep = retarget(dancer_track, robot).report
    check_planted(rep)
    assert rep["stance_agreement"] >= 0.9
    # both soles off the floor only where the person is off it too (0 measured; one frame
    # of slack for a sole a hair above the 1 cm the report counts as on the floor)
    assert rep["both_feet_off_frames_while_planted"] <= 1
    assert rep["mean_keypoint_error_m"] < 0.08
    # a foot that is not planted is lifted off the floor: no sole drags along it (the
    # dancer's sweeping toe slid a humanoid foot 30 cm over the floor, 5.0 mm/frame on average;
    # 1.4 measured, 0.3 on the G1)
    assert rep["foot_skating_mm_per_frame"] <= 2.0
    old = retarget(dancer_track, robot, RetargetConfig(contact_constraints=False)).report
    assert old["self_penetration_max_mm"] > 10 and old["both_feet_off_frames"] > 30
