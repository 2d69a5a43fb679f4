"""Mending a motion (skills/mend.py) on real retargeted motions: a keyframed walk built as a
noisy KeypointTrack (tests/test_contacts.py), retargeted onto the humanoid with mink."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from skills import mend
from skills.contacts import AIRBORNE, AUTO, PLANTED, apply_overrides, detect_contacts, runs
from skills.kinematics import motion_from_qpos, qpos_trajectory, site_positions
from skills.motion import OPTIONAL_ARRAYS, REQUIRED_ARRAYS, Motion
from skills.retarget import retarget
from skills.robots import get_robot
from tests.test_contacts import NAMES, _track, walk

ARRAYS = (*REQUIRED_ARRAYS, *OPTIONAL_ARRAYS)
VELOCITIES = mend.VELOCITIES


@pytest.fixture(scope="module")
def robot():
    return get_robot("humanoid")


@pytest.fixture(scope="module")
def walked(robot):
    track, truth = walk(seconds=3.0)
    return track, truth, retarget(track, robot).motion


def _noisy(robot, motion: Motion, seed: int = 0) -> Motion:
    """The motion with jitter on joints, root position and root orientation."""
    rng = np.random.default_rng(seed)
    T = motion.num_frames
    joints = motion.joint_pos + rng.normal(0, 0.03, motion.joint_pos.shape)
    root = motion.root_pos + rng.normal(0, 0.005, (T, 3))
    rot = Rotation.from_quat(motion.root_quat[:, [1, 2, 3, 0]].astype(np.float64))
    rot = rot * Rotation.from_rotvec(rng.normal(0, 0.03, (T, 3)))
    return motion_from_qpos(robot, motion.fps, root, rot.as_quat()[:, [3, 0, 1, 2]], joints,
                            meta=dict(motion.meta))


def _jerk(x: np.ndarray) -> float:
    return float(np.abs(np.diff(x, 3, axis=0)).mean())


def _angular_roughness(quat: np.ndarray) -> float:
    """Mean change of the frame-to-frame rotation vector (an angular jerk, in rad)."""
    rot = Rotation.from_quat(np.asarray(quat, np.float64)[:, [1, 2, 3, 0]])
    step = (rot[:-1].inv() * rot[1:]).as_rotvec()
    return float(np.linalg.norm(np.diff(step, axis=0), axis=1).mean())


def test_trim_keeps_the_frames_exactly_and_chains(robot, walked):
    track, _, motion = walked
    cut = mend.trim(motion, 10, 60)
    assert cut.num_frames == 51
    for name in ARRAYS:
        a = getattr(motion, name)
        if a is not None:
            assert np.array_equal(getattr(cut, name), a[10:61]), name
    assert cut.meta["track_first_frame"] == 10
    assert mend.trim(cut, 5, 20).meta["track_first_frame"] == 15
    out = mend.apply(motion, robot, {"op": "trim", "first": 10, "last": 60}, track)
    assert out.after["plausibility"]["frames"] == 51
    assert out.before["plausibility"]["frames"] == 90
    # measured against the track's frames 10..60: the same error as those frames had
    assert 0.0 < out.after["mean_keypoint_error_m"] < 0.1
    assert sum(out.after["contact_frames"]) < sum(out.before["contact_frames"])
    assert out.motion.meta["edits"] == [{"op": "trim", "first": 10, "last": 60}]
    Motion.from_arrays(out.motion.to_arrays())  # the file format holds it
    # the report before an edit is the source's alone: a known one is reused as it is
    def untimed(r):  # the check's own run time differs from run to run
        return {**r, "plausibility": {k: v for k, v in r["plausibility"].items()
                                      if k != "seconds"}}

    assert untimed(mend.report_before(motion, robot, track)) == untimed(out.before)
    again = mend.apply(motion, robot, {"op": "trim", "first": 20, "last": 50}, track,
                       before=out.before)
    assert again.before is not out.before and again.before == out.before
    assert again.after["plausibility"]["frames"] == 31
    for first, last, field in ((-1, 5, "first"), (90, 95, "first"), (20, 10, "last"),
                               (5, 90, "last"), (7, 7, "last")):
        with pytest.raises(mend.MendError) as err:
            mend.trim(motion, first, last)
        assert err.value.field == field


def test_smooth_reduces_jerk_in_the_range_only(robot, walked):
    _, _, motion = walked
    noisy = _noisy(robot, motion)
    first, last = 20, 60
    out = mend.smooth(noisy, robot, first, last, mend.window_frames(noisy.fps, 0.3))
    inner = slice(first + 5, last - 4)
    assert _jerk(out.joint_pos[inner]) < 0.35 * _jerk(noisy.joint_pos[inner])
    assert _jerk(out.root_pos[inner]) < 0.35 * _jerk(noisy.root_pos[inner])
    assert _angular_roughness(out.root_quat[inner]) < 0.5 * _angular_roughness(
        noisy.root_quat[inner])
    for name in ARRAYS:
        a, b = getattr(noisy, name), getattr(out, name)
        if a is None:
            continue
        lo, hi = (first - 1, last + 1) if name in VELOCITIES else (first, last)
        assert np.array_equal(a[:lo], b[:lo]) and np.array_equal(a[hi + 1:], b[hi + 1:]), name
    for q in (out.root_quat, out.body_quat_w):
        assert np.allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-5)
    # continuity: the edge frames step no further than the jitter already did
    steps = np.abs(np.diff(noisy.joint_pos, axis=0)).max(axis=1)
    assert np.abs(out.joint_pos[first] - out.joint_pos[first - 1]).max() <= steps.max()
    assert np.abs(out.joint_pos[last + 1] - out.joint_pos[last]).max() <= steps.max()
    with pytest.raises(mend.MendError, match="window") as err:
        mend.smooth(noisy, robot, 0, 10, 4)
    assert err.value.field == "window_s"


def _stand_skating(robot, motion: Motion, stands: dict, first: int, last: int) -> float:
    """Mean horizontal motion per frame (m) of each foot site over its stands in the range."""
    pos = site_positions(robot, qpos_trajectory(robot, motion.root_pos.astype(float),
                                                motion.root_quat.astype(float),
                                                motion.joint_pos.astype(float)),
                         robot.foot_sites)
    steps = []
    for i, site in enumerate(robot.foot_sites):
        for a, b in stands[site]:
            a, b = max(a, first), min(b, last)
            if b > a:
                steps.append(np.linalg.norm(np.diff(pos[a:b + 1, i, :2], axis=0), axis=1))
    return float(np.concatenate(steps).mean())


def test_smooth_keeps_planted_feet_planted(robot, walked):
    """Averaging joint angles over a window slides a foot that stands on the floor; the
    smoothed range puts each standing foot back where it stands, still."""
    _, _, motion = walked
    noisy = _noisy(robot, motion, seed=1)
    first, last = 15, 75
    stands = mend.planted_runs(noisy, robot)
    assert sum(b - a + 1 for rs in stands.values() for a, b in rs) > 30, stands
    out = mend.smooth(noisy, robot, first, last, mend.window_frames(noisy.fps, 0.3))
    before = _stand_skating(robot, noisy, stands, first, last)
    after = _stand_skating(robot, out, stands, first, last)
    assert after < 0.001 and after < 0.2 * before, (before, after)
    inner = slice(first + 5, last - 4)
    assert _jerk(out.joint_pos[inner]) < 0.5 * _jerk(noisy.joint_pos[inner])


def test_smooth_turns_the_root_through_more_than_half_a_turn(robot, walked):
    """A root spinning a whole turn in the range, with q and -q mixed: smoothed in the tangent
    space it keeps turning (closer to the clean spin than the jittered input), unlike any
    average of quaternion components."""
    _, _, motion = walked
    T = motion.num_frames
    yaw = np.linspace(0, 2 * np.pi, T)
    clean = Rotation.from_euler("z", yaw[:, None])
    rng = np.random.default_rng(3)
    jittered = clean * Rotation.from_rotvec(rng.normal(0, 0.04, (T, 3)))
    quat = jittered.as_quat()[:, [3, 0, 1, 2]]
    flipped = quat * np.where(np.arange(T) % 2 == 0, 1.0, -1.0)[:, None]
    base = Motion(**{**motion.__dict__, "root_quat": flipped.astype(np.float32)})
    out = mend.smooth(base, robot, 10, 80, 9)
    got = Rotation.from_quat(out.root_quat[:, [1, 2, 3, 0]].astype(np.float64))
    err_in = (clean[15:76].inv() * jittered[15:76]).magnitude().mean()
    err_out = (clean[15:76].inv() * got[15:76]).magnitude().mean()
    assert err_out < 0.6 * err_in, (err_in, err_out)


def test_apply_overrides_replaces_the_detector_where_marked():
    contact = np.array([[True, False], [True, True], [False, False]])
    ov = np.array([[AUTO, PLANTED], [AIRBORNE, AUTO], [PLANTED, PLANTED]], np.int8)
    assert apply_overrides(contact, ov).tolist() == [[True, True], [False, True], [True, True]]
    assert apply_overrides(contact, None).tolist() == contact.tolist()
    with pytest.raises(ValueError, match="do not match"):
        apply_overrides(contact, ov[:2])
    with pytest.raises(ValueError, match="must be -1"):
        apply_overrides(contact, np.full((3, 2), 5, np.int8))
    marks = [{"first": 1, "last": 3, "foot": "both", "state": "planted"},
             {"first": 2, "last": 2, "foot": "left", "state": "airborne"}]
    mask = mend.override_mask(5, marks)
    assert mask[:, 0].tolist() == [AUTO, PLANTED, AIRBORNE, PLANTED, AUTO]
    assert mask[:, 1].tolist() == [AUTO, PLANTED, PLANTED, PLANTED, AUTO]


def _missed_stance(track, truth):
    """The walk with the left foot's keypoints raised 12 cm during one of its stance phases:
    the detector reads the planted foot as lifted. Returns the track and that range."""
    a, b = next(r for r in runs(truth[:, 0]) if r[0] > 0 and r[1] - r[0] > 12)
    a, b = a + 2, b - 2
    pts = track.positions.copy()
    feet = [NAMES.index(n) for n in ("left_ankle", "left_heel", "left_foot_index")]
    pts[a:b + 1, feet, 2] += 0.12
    return _track(pts, track.fps), a, b


def _left_foot(robot, motion: Motion, a: int, b: int) -> tuple[float, float]:
    """Skating (mm per frame) and highest height (m) of the robot's left foot on a..b."""
    q = qpos_trajectory(robot, motion.root_pos.astype(np.float64),
                        motion.root_quat.astype(np.float64), motion.joint_pos.astype(np.float64))
    p = site_positions(robot, q, [robot.foot_sites[0]])[a:b + 1, 0]
    return float(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1).mean() * 1000), float(
        p[:, 2].max())


def test_resolve_with_a_foot_marked_planted_holds_it_still(robot, walked):
    track, truth, _ = walked
    bad, a, b = _missed_stance(track, truth)
    assert not detect_contacts(bad).contact[a:b + 1, 0].any()  # the detector missed it
    motion = retarget(bad, robot).motion
    skate, height = _left_foot(robot, motion, a, b)
    assert skate > 5.0 and height > 0.05, (skate, height)
    first, last = a - 8, b + 8
    edit = {"op": "resolve", "first": first, "last": last,
            "contacts": [{"first": a, "last": b, "foot": "left", "state": "planted"}]}
    out = mend.apply(motion, robot, edit, bad)
    skate, height = _left_foot(robot, out.motion, a, b)
    assert skate < 2.0 and height < 0.015, (skate, height)
    assert out.after["contact_frames"][0] >= out.before["contact_frames"][0] + (b - a + 1)
    for name in ARRAYS:
        old, new = getattr(motion, name), getattr(out.motion, name)
        if old is not None:
            lo, hi = (first - 1, last + 1) if name in VELOCITIES else (first, last)
            assert np.array_equal(old[:lo], new[:lo]) and np.array_equal(old[hi + 1:],
                                                                          new[hi + 1:]), name
    assert out.motion.meta["contact_overrides"] == [
        {"first": a, "last": b, "foot": "left", "state": "planted"}]
    # after a trim the marks are kept in track frames and still hold the foot
    cut = mend.apply(motion, robot, {"op": "trim", "first": 10, "last": 80}, bad).motion
    edit = {"op": "resolve", "first": 0, "last": cut.num_frames - 1,
            "contacts": [{"first": a - 10, "last": b - 10, "foot": "left", "state": "planted"}]}
    again = mend.apply(cut, robot, edit, bad)
    assert again.motion.meta["contact_overrides"][0]["first"] == a
    assert _left_foot(robot, again.motion, a - 10, b - 10)[0] < 2.0
    assert [e["op"] for e in again.motion.meta["edits"]] == ["trim", "resolve"]


def test_resolve_solves_a_balanced_motion_as_it_was_made(robot, walked):
    """A motion the reconstruct job balanced (``meta["balance"]``) is re-solved with the
    balance pass: re-solving all of it gives it back; the same track without the pass differs."""
    from skills.retarget import RetargetConfig

    track, _, plain = walked
    balanced = retarget(track, robot, RetargetConfig(balance=True))
    assert balanced.report["balance_passes"] == 1
    motion = balanced.motion
    motion.meta = {**motion.meta, "balance": True}
    T = motion.num_frames
    again = mend.resolve(motion, robot, track, 0, T - 1)
    np.testing.assert_allclose(again.root_pos, motion.root_pos, atol=1e-5)
    np.testing.assert_allclose(again.joint_pos, motion.joint_pos, atol=1e-4)
    assert np.abs(plain.root_pos - motion.root_pos).max() > 0.005  # the pass moved it


def test_resolve_refusals(robot, walked):
    track, _, motion = walked
    with pytest.raises(mend.MendError, match="no keypoint track") as err:
        mend.apply(motion, robot, {"op": "resolve", "first": 0, "last": 10})
    assert err.value.field == "op"
    with pytest.raises(mend.MendError, match="must lie in the re-solved range") as err:
        mend.apply(motion, robot, {"op": "resolve", "first": 10, "last": 20, "contacts": [
            {"first": 5, "last": 12, "foot": "left", "state": "planted"}]}, track)
    assert err.value.field == "contacts[0].first"
    slow = mend.trim(motion, 0, 50)
    slow.fps = 15.0
    with pytest.raises(mend.MendError, match="fps"):
        mend.resolve(slow, robot, track, 0, 10)
    with pytest.raises(mend.MendError, match="op must be"):
        mend.apply(motion, robot, {"op": "stretch", "first": 0, "last": 10})
    with pytest.raises(mend.MendError, match="window_s must be"):
        mend.apply(motion, robot, {"op": "smooth", "first": 0, "last": 10, "window_s": 5.0})


def test_retime_slows_the_range_smoothly(robot, walked):
    """Frames 30..60 played twice as slowly: the middle of the range moves at half the speed
    and a quarter of the acceleration, no velocity jumps at its edges, the frames before and
    after it are the source's own, and a source frame maps to the new frame showing it."""
    track, _, jittery = walked
    fps = jittery.fps  # smoothed first: a spline through jitter overshoots it, as it should
    motion = mend.smooth(jittery, robot, 0, jittery.num_frames - 1, mend.window_frames(fps, 0.3))
    slow = mend.retime(motion, robot, 30, 60, 2.0)
    extra = slow.num_frames - motion.num_frames
    assert 20 <= extra <= 30  # the two blends add less than the full 30 frames
    for name in ARRAYS:
        a = getattr(motion, name)
        if a is None:
            continue
        b = getattr(slow, name)
        head = slice(0, 29) if name in VELOCITIES else slice(0, 30)
        assert np.array_equal(b[head], a[head]), name
        tail_new = slice(62 + extra, None) if name in VELOCITIES else slice(61 + extra, None)
        tail_old = slice(62, None) if name in VELOCITIES else slice(61, None)
        assert np.array_equal(b[tail_new], a[tail_old]), name
    mid = mend.retimed_frame(motion, 30, 60, 2.0, 45)
    assert abs(mid - (45 + extra // 2)) <= 2
    s = mend.time_warp(motion.num_frames, fps, 30, 60, 2.0)
    assert len(s) == slow.num_frames and abs(s[mid] - 45) <= 0.3
    near = motion.joint_pos[int(np.floor(s[mid])) - 1:int(np.ceil(s[mid])) + 2]
    assert np.all(slow.joint_pos[mid] >= near.min(axis=0) - 0.01)  # the source's own
    assert np.all(slow.joint_pos[mid] <= near.max(axis=0) + 0.01)  # neighbourhood
    speed = np.abs(np.diff(motion.joint_pos, axis=0))[42:48].mean()
    speed_slow = np.abs(np.diff(slow.joint_pos, axis=0))[mid - 3:mid + 3].mean()
    assert speed_slow == pytest.approx(speed / 2, rel=0.15)
    acc = np.abs(np.diff(motion.joint_pos, 2, axis=0))[40:50].max(axis=0)
    acc_slow = np.abs(np.diff(slow.joint_pos, 2, axis=0))[mid - 10:mid + 10].max(axis=0)
    moving = acc > 1e-3
    assert np.median(acc_slow[moving] / acc[moving]) < 0.4
    # nowhere faster than the source: the rate changes smoothly at the edges
    vel = np.abs(np.diff(motion.joint_pos, axis=0)).max()
    assert np.abs(np.diff(slow.joint_pos, axis=0)).max() <= 1.05 * vel
    assert slow.meta["retimed"] is True and slow.fps == fps
    # the video and the track still play along: each frame names the track frame it shows
    np.testing.assert_allclose(mend.track_frames(slow), s, atol=1e-3)
    np.testing.assert_allclose(mend.track_frames(mend.trim(slow, 50, 80)), s[50:81], atol=1e-3)
    Motion.from_arrays(slow.to_arrays())
    with pytest.raises(mend.MendError, match="retimed") as err:
        mend.resolve(slow, robot, track, 0, 10)
    assert err.value.field == "op"
    out = mend.apply(motion, robot, {"op": "retime", "first": 30, "last": 60, "factor": 2.0},
                     track)
    assert out.after["plausibility"]["frames"] == slow.num_frames
    assert "mean_keypoint_error_m" not in out.after  # no longer measured against the track
    assert out.motion.meta["edits"][-1]["factor"] == 2.0


def test_retime_speeds_up_and_carries_the_object(robot, walked):
    """A range played faster (factor 0.5) is shorter; an object's track keeps its path and its
    velocity follows the new pace."""
    _, _, motion = walked
    T = motion.num_frames
    t = np.arange(T) / motion.fps
    obj = np.stack([0.5 + 0.8 * t, np.zeros(T), 0.3 + 0.1 * np.sin(t)], axis=1)
    vel = np.gradient(obj, axis=0) * motion.fps
    with_ball = motion_from_qpos(robot, motion.fps, motion.root_pos, motion.root_quat,
                                 motion.joint_pos, object_pos=obj,
                                 object_quat=np.tile([1.0, 0, 0, 0], (T, 1)),
                                 object_lin_vel=vel, object_ang_vel=np.zeros((T, 3)),
                                 contact=(np.arange(T) > 40).astype(np.float32)[:, None])
    fast = mend.retime(with_ball, robot, 20, 70, 0.5)
    assert fast.num_frames < T - 15
    mid = mend.retimed_frame(with_ball, 20, 70, 0.5, 45)
    np.testing.assert_allclose(fast.object_pos[mid], obj[45], atol=0.02)
    assert fast.object_lin_vel[mid, 0] == pytest.approx(2 * vel[45, 0], rel=0.1)
    assert fast.contact[mid - 3, 0] == 0 and fast.contact[mid + 3, 0] == 1


def test_retime_refusals(robot, walked):
    _, _, motion = walked
    for edit, field in (({"factor": 0.0}, "factor"), ({"factor": 5.0}, "factor"),
                        ({"factor": float("nan")}, "factor"), ({}, "factor"),
                        ({"factor": 2.0, "last": 31}, "last"),
                        ({"factor": 2.0, "first": 95, "last": 96}, "first")):
        with pytest.raises(mend.MendError) as err:
            mend.apply(motion, robot, {"op": "retime", "first": 30, "last": 60, **edit})
        assert err.value.field == field, edit


def _hovering(robot, lift: float = 0.015):
    """The bundled kick with its whole body lifted ``lift`` m off the floor on frames 12-34
    of its double stance (faded in and out over 6 frames): both feet hover, as a recording
    with a root a centimetre high does; no keypoint track."""
    from skills.examples.library import get_example

    motion = get_example("example-kick").motion()
    T = motion.num_frames
    t = np.arange(T)
    up = np.clip(np.minimum(t - 6, 40 - t) / 6.0, 0.0, 1.0) * lift
    root = np.array(motion.root_pos, np.float64)
    root[:, 2] += up
    return motion, motion_from_qpos(robot, motion.fps, root, motion.root_quat,
                                    motion.joint_pos, meta=dict(motion.meta))


def test_plant_puts_hovering_feet_flat_on_the_floor_and_holds_them(robot):
    """Mark planted on a motion without a keypoint track: on the marked frames both soles are
    on the floor (within 2 mm) and hold still (no skating), flat; the pelvis gives way where
    the legs cannot reach (it comes down to them); frames outside the range and its blend are
    unchanged bit for bit."""
    from skills.grounding import sole_heights

    _, up = _hovering(robot)
    before = sole_heights(robot, up.root_pos.astype(float), up.root_quat.astype(float),
                          up.joint_pos.astype(float))
    assert before[18:31].min() > 0.01  # both feet 1.5 cm up
    out = mend.apply(up, robot, {"op": "plant", "first": 18, "last": 30, "foot": "both"})
    new = out.motion
    h = sole_heights(robot, new.root_pos.astype(float), new.root_quat.astype(float),
                     new.joint_pos.astype(float))
    assert np.abs(h[18:31]).max() < 0.002, h[18:31]
    q = qpos_trajectory(robot, new.root_pos.astype(float), new.root_quat.astype(float),
                        new.joint_pos.astype(float))
    feet = site_positions(robot, q, list(robot.foot_sites))
    assert np.abs(np.diff(feet[18:31, :, :2], axis=0)).max() < 1e-3  # held where they stand
    assert (new.root_pos[18:31, 2] < up.root_pos[18:31, 2] - 0.01).all()  # the pelvis came down
    pad = int(round(mend.PLANT_BLEND_S * up.fps))
    for name in ("root_pos", "root_quat", "joint_pos"):
        a, b = getattr(up, name), getattr(new, name)
        assert np.array_equal(a[:18 - pad], b[:18 - pad]), name
        assert np.array_equal(a[31 + pad:], b[31 + pad:]), name
    assert out.edit == {"op": "plant", "first": 18, "last": 30, "foot": "both"}
    assert out.motion.meta["edits"][-1]["foot"] == "both"
    # the blend is smooth: no frame-to-frame jump of the root larger than the motion's own
    step = np.linalg.norm(np.diff(new.root_pos, axis=0), axis=1)
    assert step.max() < np.linalg.norm(np.diff(up.root_pos, axis=0), axis=1).max() + 0.004


def test_plant_one_foot_leaves_the_other_where_it_was(robot):
    _, up = _hovering(robot)
    new = mend.plant(up, robot, 18, 30, "left")
    q_old = qpos_trajectory(robot, up.root_pos.astype(float), up.root_quat.astype(float),
                            up.joint_pos.astype(float))
    q_new = qpos_trajectory(robot, new.root_pos.astype(float), new.root_quat.astype(float),
                            new.joint_pos.astype(float))
    left, right = robot.foot_sites
    from skills.grounding import sole_heights

    h = sole_heights(robot, new.root_pos.astype(float), new.root_quat.astype(float),
                     new.joint_pos.astype(float))
    assert np.abs(h[18:31, 0]).max() < 0.002
    other_old = site_positions(robot, q_old, [right])[18:31, 0]
    other_new = site_positions(robot, q_new, [right])[18:31, 0]
    assert np.abs(other_new - other_old).max() < 0.003  # the right foot keeps its pose


def test_plant_refusals(robot):
    _, up = _hovering(robot)
    for edit, field in (({}, "foot"), ({"foot": "middle"}, "foot"),
                        ({"foot": "left", "last": 10}, "last"),
                        ({"foot": "left", "first": -1}, "first")):
        with pytest.raises(mend.MendError) as err:
            mend.apply(up, robot, {"op": "plant", "first": 20, "last": 40, **edit})
        assert err.value.field == field, edit
