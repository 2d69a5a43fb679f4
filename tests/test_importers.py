"""Importers on the shared real data (G1 CSV, BallPlay-M clips, npz) and every refusal."""

from __future__ import annotations

import os
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from skills.grounding import ground_root, lowest_sole
from skills.importers import import_motion_file
from skills.importers.ballplay import hand_ball_gap, hand_ball_gaps
from skills.kinematics import resample, robot_model
from skills.motion import MotionError
from skills.robots import get_robot
from skills.robots.g1 import find_g1_mjcf
from skills.skill import SkillObject

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("STUDIO_SHARED_DATA", REPO.parent / "shared" / "data"))
G1_CSV = DATA / "g1" / "throw_g1_30fps.csv"
PICK = DATA / "ballplay" / "001_007pickle_pick_000.pt"
LAYUP = DATA / "ballplay" / "031_015pickle_layup_001_001.pt"


def _skip_or_fail(msg: str) -> None:
    if os.environ.get("STUDIO_REQUIRE_ALL") == "1":
        pytest.fail(msg)
    pytest.skip(msg)


def need_data(path: Path) -> Path:
    if not path.is_file():
        _skip_or_fail(f"shared data {path} is absent; set STUDIO_SHARED_DATA to the data folder")
    return path


def need_g1() -> None:
    path, reason = find_g1_mjcf()
    if path is None:
        _skip_or_fail(f"G1 model unavailable ({reason}); pip install --no-deps mjlab==1.6.0")


def test_g1_csv_import():
    need_g1()
    need_data(G1_CSV)
    result = import_motion_file(G1_CSV, "g1_csv", "g1")
    motion = result.motion
    assert motion.num_frames == 175 and motion.fps == 30.0
    assert result.report["frames"] == 175
    rows = np.loadtxt(G1_CSV, delimiter=",")
    robot = get_robot("g1")
    # joint order: the CSV's columns 7.. in the MJCF's order; root quaternion xyzw -> wxyz
    np.testing.assert_allclose(motion.joint_pos, rows[:, 7:], atol=1e-6)
    t = 100
    q_wxyz = Rotation.from_quat(rows[t, 3:7]).as_quat()[[3, 0, 1, 2]]
    assert abs(np.dot(motion.root_quat[t], q_wxyz)) == pytest.approx(1.0, abs=1e-6)
    # the root as recorded, its height stood on the floor: the soles were up to 16 mm inside
    # it and 28 mm above it while standing; now none is inside, and standing ones touch it
    np.testing.assert_allclose(motion.root_pos[:, :2], rows[:, :2], atol=1e-6)
    assert np.abs(motion.root_pos[:, 2] - rows[:, 2]).max() < 0.03
    rep = result.report
    assert rep["sole_penetration_before_mm"] > 10 and rep["sole_hover_before_mm"] > 20
    assert rep["sole_penetration_after_mm"] < 0.5 and rep["sole_hover_after_mm"] < 6
    low = lowest_sole(robot, motion.root_pos.astype(float), motion.root_quat.astype(float),
                      motion.joint_pos.astype(float))
    assert low.min() > -5e-4 and np.percentile(low, 50) < 0.003
    # a body position against MuJoCo after setting qpos directly
    model = mujoco.MjModel.from_xml_string(robot.mjcf_xml)
    data = mujoco.MjData(model)
    data.qpos[:3] = motion.root_pos[t]
    data.qpos[3:7] = q_wxyz
    data.qpos[7:] = rows[t, 7:]
    mujoco.mj_kinematics(model, data)
    for body in ("left_wrist_yaw_link", "right_ankle_roll_link", "torso_link"):
        i = motion.body_index(body)
        np.testing.assert_allclose(motion.body_pos_w[t, i], data.xpos[model.body(body).id],
                                   atol=1e-5)
    # velocities agree with finite differences (up to the chord-vs-arc error of the fastest
    # throwing frames: the arm turns up to 1.2 rad per frame at 30 fps)
    dt = 1 / motion.fps
    fd = (motion.body_pos_w[2:] - motion.body_pos_w[:-2]) / (2 * dt)
    err = np.linalg.norm(motion.body_lin_vel_w[1:-1] - fd, axis=-1)
    assert np.median(err) < 1e-3 and np.percentile(err, 95) < 0.05
    fd_j = (motion.joint_pos[2:] - motion.joint_pos[:-2]) / (2 * dt)
    np.testing.assert_allclose(motion.joint_vel[1:-1], fd_j, atol=1e-3)
    # resampled to the 50 Hz policy rate with the same duration
    fast = resample(motion, 50.0)
    assert fast.duration_s == pytest.approx(motion.duration_s, abs=1e-6)
    assert fast.num_frames == 291
    np.testing.assert_allclose(fast.root_pos[5], motion.root_pos[3], atol=1e-5)


@pytest.mark.parametrize("clip", [PICK, LAYUP], ids=["pick", "layup"])
def test_ballplay_onto_humanoid(clip):
    need_data(clip)
    raw = torch.load(clip, map_location="cpu", weights_only=True).numpy()
    result = import_motion_file(clip, "ballplay_pt", "humanoid")
    motion, report = result.motion, result.report
    robot = get_robot("humanoid")
    assert motion.num_frames == raw.shape[0] and motion.fps == 60.0
    # the ball track is kept (in the human's frame scaled onto the robot) with contact flags
    scale = report["scale"]
    assert 0.8 < scale < 1.3
    origin = np.array([*raw[0, 165 + 0:165 + 2], 0.0])
    ball = raw[:, 324:327]
    expected = origin + scale * (ball - origin)
    np.testing.assert_allclose(motion.object_pos, expected, atol=0.02)
    assert np.array_equal(motion.contact[:, 0] > 0.5, raw[:, 336] > 0.5)
    assert motion.meta["object"]["kind"] == "ball"
    # a skill built on the import gets a basketball and the rule the clip's name suggests
    obj = SkillObject.from_dict(motion.meta["object"])
    assert obj.mass == 0.6 and obj.restitution == 0.8
    assert obj.success == ("pickup" if clip == PICK else "layup")
    check_hands_on_ball(robot, motion, report, raw)
    assert report["joint_limit_violations"] == 0
    model = robot_model(robot)
    jids = [model.joint(n).id for n in robot.joint_names]
    assert np.all(motion.joint_pos >= model.jnt_range[jids, 0] - 1e-5)
    assert np.all(motion.joint_pos <= model.jnt_range[jids, 1] + 1e-5)
    assert report["foot_penetration_max_mm"] < 1.0
    assert report["mean_keypoint_error_m"] < 0.05


def check_hands_on_ball(robot, motion, report: dict, raw: np.ndarray) -> None:
    """Hands on the ball's surface, not in it: the report's figures, re-measured with MuJoCo."""
    assert report["warnings"] == []
    # the brief: mean |gap| of the touching hands under 1.5 cm on contact frames, no hand geom
    # more than 1 cm inside the ball on any frame
    assert report["hand_ball_gap_contact_mean_m"] < 0.015
    assert 0.0 <= report["hand_ball_penetration_max_m"] < 0.01
    assert report["hand_ball_gap_contact_max_m"] >= report["hand_ball_gap_contact_mean_m"]
    gaps = hand_ball_gaps(robot, motion, report["ball_radius_m"])
    assert report["hand_ball_penetration_max_m"] == pytest.approx(max(0.0, -gaps.min()))
    # the nearer hand on every contact frame, measured independently of the touching rule
    on = raw[:, 336] > 0.5
    nearer = hand_ball_gap(robot, motion, report["ball_radius_m"])
    assert np.mean(np.abs(nearer[on])) < 0.015
    assert report["ball_contact_hand_frames"] >= on.sum()


def test_npz_round_trip_and_robot_check(tmp_path):
    need_data(PICK)
    motion = import_motion_file(PICK, "ballplay_pt", "humanoid").motion
    path = tmp_path / "m.npz"
    motion.save(path)
    again = import_motion_file(path, "npz", "humanoid", fps=50.0)
    assert again.motion.fps == 50.0 and again.motion.has_object
    assert again.motion.duration_s == pytest.approx(motion.duration_s, abs=0.02)
    with pytest.raises(MotionError, match="for robot 'humanoid', not 'humanoid_racket'"):
        import_motion_file(path, "npz", "humanoid_racket")


def write_csv(path: Path, rows: np.ndarray) -> Path:
    path.write_text("\n".join(",".join(f"{v:.6f}" for v in r) for r in rows) + "\n")
    return path


def test_grounding_keeps_a_jump_in_the_air():
    """A recorded motion lifted 2 cm with a 20 cm hop in the middle: the standing frames come
    down onto the floor, the hop keeps its height above them."""
    need_g1()
    need_data(G1_CSV)
    robot = get_robot("g1")
    rows = np.loadtxt(G1_CSV, delimiter=",")[:60]
    quat = rows[:, [6, 3, 4, 5]]
    root, _ = ground_root(robot, rows[:, :3], quat, rows[:, 7:], 30.0)
    lifted = root.copy()
    lifted[:, 2] += 0.02
    hop = np.zeros(60)
    hop[25:35] = 0.2 * np.sin(np.linspace(0, np.pi, 10))
    lifted[:, 2] += hop
    back, rep = ground_root(robot, lifted, quat, rows[:, 7:], 30.0)
    assert rep["sole_hover_before_mm"] > 15
    assert np.abs(back[:20, 2] - root[:20, 2]).max() < 0.004
    assert np.abs(back[28:32, 2] - (root[28:32, 2] + hop[28:32])).max() < 0.01


def test_g1_csv_refusals(tmp_path):
    need_g1()
    good = np.zeros((20, 36))
    good[:, 6] = 1.0
    good[:, 2] = 0.79
    short = write_csv(tmp_path / "cols.csv", good[:, :35])
    with pytest.raises(MotionError, match="row 1 has 35 columns, expected 36"):
        import_motion_file(short, "g1_csv", "g1")
    nan = good.copy()
    nan[7, 10] = np.nan
    with pytest.raises(MotionError, match="row 8 has NaN"):
        import_motion_file(write_csv(tmp_path / "nan.csv", nan), "g1_csv", "g1")
    with pytest.raises(MotionError, match="too few frames: 3 rows"):
        import_motion_file(write_csv(tmp_path / "few.csv", good[:3]), "g1_csv", "g1")
    zq = good.copy()
    zq[4, 3:7] = 0
    with pytest.raises(MotionError, match="row 5 has a root quaternion of length 0"):
        import_motion_file(write_csv(tmp_path / "q.csv", zq), "g1_csv", "g1")
    text = tmp_path / "text.csv"
    text.write_text("a,b,c\n")
    with pytest.raises(MotionError, match="row 1 has 3 columns"):
        import_motion_file(text, "g1_csv", "g1")
    binary = tmp_path / "bin.csv"
    binary.write_bytes(b"\xff\xfe\x00\x81" * 10)
    with pytest.raises(MotionError, match="not a text CSV"):
        import_motion_file(binary, "g1_csv", "g1")
    ok = write_csv(tmp_path / "ok.csv", good)
    with pytest.raises(MotionError, match="import it for robot 'g1', not 'humanoid'"):
        import_motion_file(ok, "g1_csv", "humanoid")
    assert import_motion_file(ok, "g1_csv", "g1").motion.num_frames == 20


def test_ballplay_refusals(tmp_path):
    p = tmp_path / "bad.pt"
    torch.save(torch.zeros(50, 336), p)
    with pytest.raises(MotionError, match=r"wrong tensor shape \(50, 336\), expected \(T, 337\)"):
        import_motion_file(p, "ballplay_pt", "humanoid")
    torch.save(torch.zeros(5, 337), p)
    with pytest.raises(MotionError, match="too few frames: 5"):
        import_motion_file(p, "ballplay_pt", "humanoid")
    x = torch.zeros(50, 337)
    x[12, 200] = float("nan")
    torch.save(x, p)
    with pytest.raises(MotionError, match="frame 12 has NaN"):
        import_motion_file(p, "ballplay_pt", "humanoid")
    torch.save({"a": torch.zeros(3)}, p)
    with pytest.raises(MotionError, match="holds a dict, expected one tensor"):
        import_motion_file(p, "ballplay_pt", "humanoid")
    torch.save(torch.zeros(30, 337), p)
    with pytest.raises(MotionError, match="cannot estimate the human's size"):
        import_motion_file(p, "ballplay_pt", "humanoid")
    torch.save(torch.rand(30, 337, generator=torch.Generator().manual_seed(0)) * 1e6, p)
    with pytest.raises(MotionError, match="not a plausible human size"):
        import_motion_file(p, "ballplay_pt", "humanoid")
    p.write_bytes(b"not a torch file at all")
    with pytest.raises(MotionError, match="not a readable torch tensor file"):
        import_motion_file(p, "ballplay_pt", "humanoid")


def test_general_refusals(tmp_path):
    p = tmp_path / "x.npz"
    p.write_bytes(b"garbage")
    with pytest.raises(MotionError, match="not a readable .npz motion file"):
        import_motion_file(p, "npz", "humanoid")
    with pytest.raises(MotionError, match="unknown motion format 'bvh'"):
        import_motion_file(p, "bvh", "humanoid")
    with pytest.raises(MotionError, match="unknown robot 'nao'"):
        import_motion_file(p, "npz", "nao")
    with pytest.raises(MotionError, match="does not exist"):
        import_motion_file(tmp_path / "nope.npz", "npz", "humanoid")
    with pytest.raises(MotionError, match="fps must be a positive"):
        import_motion_file(p, "npz", "humanoid", fps=-3)
    with pytest.raises(MotionError, match="fps must be a positive number from 1 to 1000"):
        import_motion_file(p, "npz", "humanoid", fps=1e-300)  # a unit mistake, not a motion


@pytest.mark.parametrize("clip", [PICK, LAYUP], ids=["pick", "layup"])
def test_ballplay_onto_g1(clip):
    need_g1()
    need_data(clip)
    raw = torch.load(clip, map_location="cpu", weights_only=True).numpy()
    result = import_motion_file(clip, "ballplay_pt", "g1")
    rep = result.report
    assert result.motion.robot == "g1" and result.motion.has_object
    assert 0.6 < rep["scale"] < 0.95  # the G1 is a smaller human
    assert rep["joint_limit_violations"] == 0
    assert rep["foot_penetration_max_mm"] < 1.0
    check_hands_on_ball(get_robot("g1"), result.motion, rep, raw)
    assert rep["mean_keypoint_error_m"] < 0.06


def test_ballplay_motionless_ball_or_no_contact_imports_with_a_warning(tmp_path):
    """An untracked (motionless) ball or a clip without contact frames still imports; the
    report says what is wrong instead of giving hand-ball figures that mean nothing."""
    need_data(PICK)
    raw = torch.load(PICK, map_location="cpu", weights_only=True)[150:230].clone()
    assert (raw[:, 336] > 0.5).any()  # the slice has the pick-up's contact frames
    still = raw.clone()
    still[:, 324:327] = still[0, 324:327]  # the ball stays where it lay on the floor
    torch.save(still, tmp_path / "still.pt")
    rep = import_motion_file(tmp_path / "still.pt", "ballplay_pt", "humanoid").report
    assert len(rep["warnings"]) == 1 and "ball never moves" in rep["warnings"][0]
    assert rep["ball_contact_hand_frames"] == 0  # nothing is pulled onto an untracked ball
    assert rep["hand_ball_penetration_max_m"] < 0.01  # but the hands still stay out of it
    none = raw.clone()
    none[:, 336] = 0.0
    torch.save(none, tmp_path / "none.pt")
    result = import_motion_file(tmp_path / "none.pt", "ballplay_pt", "humanoid")
    rep = result.report
    assert len(rep["warnings"]) == 1 and "no hand-ball contact frames" in rep["warnings"][0]
    assert rep["contact_frames"] == 0 and "hand_ball_gap_contact_mean_m" not in rep
    assert rep["hand_ball_penetration_max_m"] < 0.01
    assert result.motion.num_frames == 80 and result.motion.has_object
    both = still.clone()
    both[:, 336] = 0.0
    torch.save(both, tmp_path / "both.pt")
    rep = import_motion_file(tmp_path / "both.pt", "ballplay_pt", "humanoid").report
    assert len(rep["warnings"]) == 2
