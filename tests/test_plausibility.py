"""The physical plausibility check (skills/plausibility.py) in real MuJoCo: a clean example is
"yes"; the same motion held 30 cm in the air, or with its feet sliding, is "no" and says why;
a retargeted video motion gets a verdict within the time budget."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest

from skills.examples.library import get_example
from skills.kinematics import motion_from_qpos
from skills.motion import MotionError
from skills.plausibility import PlausibilityConfig, check_motion
from skills.robots import get_robot


@pytest.fixture(scope="module")
def forehand():
    ex = get_example("example-forehand")
    return get_robot(ex.robot), ex.motion()


def test_clean_example_is_plausible(forehand):
    robot, motion = forehand
    r = check_motion(robot, motion)
    assert r["verdict"] == "yes", r["reasons"]
    assert r["reasons"] == [] and r["frames_failing"] == []
    assert r["root_help_max"] < 0.25
    assert r["external_force_max"] < 0.1  # its inverse dynamics: the feet push all it needs
    assert r["foot_slip_max_mps"] < 0.05
    assert r["frames_without_foot_on_floor"] == 0
    assert r["mass_kg"] > 10 and r["frames"] == motion.num_frames


def test_root_in_the_air_is_not(forehand):
    robot, motion = forehand
    up = motion_from_qpos(robot, motion.fps, motion.root_pos + [0.0, 0.0, 0.3],
                          motion.root_quat, motion.joint_pos)
    r = check_motion(robot, up)
    assert r["verdict"] == "no"
    assert r["root_help_max"] > 0.9  # the spring carries about the whole weight
    # with no foot on the floor, the motion itself needs its whole weight held up
    assert 0.9 < r["external_force_mean"] < 1.1
    assert any("the motion itself needs" in s for s in r["reasons"])
    assert any("% of body weight of help" in s for s in r["reasons"])
    assert any("no foot touches the floor" in s for s in r["reasons"])
    first, last = r["frames_failing"][0][0], r["frames_failing"][-1][1]
    assert first <= 10 and last >= motion.num_frames - 5


def test_sliding_feet_are_not(forehand):
    robot, motion = forehand
    t = np.arange(motion.num_frames) / motion.fps
    root = motion.root_pos.astype(float).copy()
    root[:, 0] += 0.25 * np.sin(2 * np.pi * t)  # the whole robot, feet down, sways 25 cm
    r = check_motion(robot, motion_from_qpos(robot, motion.fps, root, motion.root_quat,
                                             motion.joint_pos))
    assert r["verdict"] == "no"
    assert r["foot_slip_max_mps"] > 1.0
    assert any("slides" in s and "stance foot must hold" in s for s in r["reasons"])


def test_a_swing_faster_than_the_motors_is_named(forehand):
    """The forehand swung twice as fast needs more torque than the waist and wrist have: the
    check names the joints and the frames and suggests slowing them down; the swing as made
    stays well inside the limits."""
    from skills import mend

    robot, motion = forehand
    plain = check_motion(robot, motion)
    # the stance legs carry the body (up to 0.84x at the knee): inside the limits
    assert plain["torque_over_effort_max"] < 0.9 and plain["frames_over_effort"] == 0
    fast = mend.retime(motion, robot, 43, 73, 0.5)
    r = check_motion(robot, fast)
    assert r["verdict"] in ("doubtful", "no")
    assert r["torque_over_effort_max"] > 1.2 and r["frames_over_effort"] >= 3
    said = [s for s in r["reasons"] if "effort limits" in s]
    assert len(said) == 1 and "waist_yaw" in said[0] and "Retime range" in said[0], r["reasons"]
    assert any(a <= 46 <= b for a, b in r["frames_failing"])


def test_the_servos_led_by_the_stance_torques_need_less_help(forehand):
    """As the training env's torque lead does, the check's servos add the torque the stance
    legs need to carry the body: a standing swing and a kick on one foot then need less of the
    root's help (the forehand's peak 17 -> 10 % of body weight, the kick's 25 -> 17 %)."""
    ex = get_example("example-kick")
    for robot, m in (forehand, (get_robot(ex.robot), ex.motion())):
        led = check_motion(robot, m)
        plain = check_motion(robot, m, PlausibilityConfig(torque_lead=False))
        assert led["root_help_mean"] < 0.8 * plain["root_help_mean"], (led, plain)
        assert led["root_help_max"] < plain["root_help_max"] - 0.05
        # the motion's own physics does not depend on the servos
        assert led["external_force_max"] == plain["external_force_max"]


def test_hovering_feet_of_a_recording_are_hinted_and_planting_them_helps():
    """The shared G1 throw (a real recording, imported as a coach imports it) keeps a sole
    1-3 cm above the floor for seconds while the other foot carries the body: the check says
    where, as a hint that names Mark planted, and not as a reason (a foot may be held up).
    Planting those frames (skills.mend.plant) leaves no hint and brings the centre of mass
    back over the feet on most frames the recording has it outside them."""
    from skills import mend
    from skills.importers import import_motion_file
    from skills.robots import list_robots
    from tests.helpers import require_or_skip, shared_file

    g1 = next(r for r in list_robots() if r["name"] == "g1")
    require_or_skip(g1["available"], f"G1 MJCF unavailable: {g1['reason']}")
    robot = get_robot("g1")
    motion = import_motion_file(shared_file("g1/throw_g1_30fps.csv"), "g1_csv", "g1",
                                30.0).motion
    r = check_motion(robot, motion)
    hints = {h.split()[1]: h for h in r["hints"]}
    assert set(hints) == {"left", "right"}, r["hints"]
    assert "Mark planted" in hints["left"] and not any("hovers" in s for s in r["reasons"])
    # the right sole 1.0-1.3 cm up over its first second; the left while it stands forward
    assert "frames 12-25" in hints["right"], hints["right"]
    planted = motion
    for foot, text in hints.items():
        for a, b in re.findall(r"(\d+)-(\d+)", text.split("on frames")[1].split("while")[0]):
            planted = mend.plant(planted, robot, int(a), int(b), foot)
    after = check_motion(robot, planted)
    assert after["hints"] == [], after["hints"]
    assert after["com_outside_frames"] < 0.6 * r["com_outside_frames"], (after, r)
    assert after["root_help_max"] < r["root_help_max"]


def test_refusals(forehand):
    robot, motion = forehand
    with pytest.raises(MotionError, match="is for robot"):
        check_motion(get_robot("humanoid"), motion)


def test_check_is_fast():
    ex = get_example("example-kick")
    robot, motion = get_robot(ex.robot), ex.motion()
    check_motion(robot, motion)  # warm: models compiled
    t0 = time.perf_counter()
    r = check_motion(robot, motion)
    wall = time.perf_counter() - t0
    # a 3 s motion is checked far faster than real time (MediaPipe alone runs ~20-30 frames/s)
    assert wall < 0.25 * motion.duration_s, wall
    # the kick trains to 100 % survival on the floating base: the check must not refuse it
    assert r["verdict"] in ("yes", "doubtful"), r["reasons"]
    assert r["root_help_max"] < 0.5


@pytest.mark.slow
def test_reconstruct_job_returns_the_verdict_with_the_motion(sqlite_server, start_worker):
    """The reconstruct job checks the motion it makes: REST returns the verdict and the
    contact figures with the motion (meta and report)."""
    from tests.media import dancer_path

    start_worker(sqlite_server, kinds=["reconstruct"], name="rec-plausibility")
    with sqlite_server.client("coach") as c:
        with open(dancer_path(), "rb") as fh:
            demo = c.post("demos", files={"file": ("dancer.mp4", fh, "video/mp4")},
                          data={"name": "dancer plausibility"}).json()
        r = c.post(f"demos/{demo['id']}/reconstruct", json={"robot": "humanoid"})
        assert r.status_code == 202, r.text
        job = sqlite_server.wait_job(r.json()["id"], timeout=240)
        assert job["status"] == "succeeded", job
        motion = c.get(f"motions/{job['result']['motion_id']}").json()
    for verdict in (motion["meta"]["plausibility"], motion["report"]["plausibility"]):
        assert verdict["verdict"] in ("yes", "doubtful", "no")
        assert isinstance(verdict["reasons"], list) and "root_help_max" in verdict
        assert verdict["frames"] == 102 and "config" not in verdict
        if verdict["verdict"] != "yes":
            assert verdict["reasons"] and verdict["frames_failing"]
    report = motion["report"]
    for key in ("both_feet_off_frames", "stance_agreement", "foot_skating_planted_mm_per_frame",
                "foot_skating_mm_per_frame", "self_penetration_max_mm", "mean_keypoint_error_m"):
        assert key in report, key
    assert job["result"]["retarget"]["plausibility"]["verdict"] == verdict["verdict"]
