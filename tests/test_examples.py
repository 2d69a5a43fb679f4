"""The bundled example library: plausible, planted, balanced motions and valid skills.

Everything here is real: the motions come from keyframes through MuJoCo kinematics, and the
checks read foot boxes, the centre of mass, the link path and (for the ball clips) the signed
distances between hands and ball from MuJoCo, and simulate the released ball in the skill's
scene. Runs in about 8 s.
"""

from __future__ import annotations

import io

import mujoco
import numpy as np
import pytest

from skills.examples import EXAMPLES, get_example
from skills.examples.library import SQUEEZE
from skills.goals import GoalError
from skills.kinematics import link_trajectory, qpos_trajectory, robot_model
from skills.motion import Motion
from skills.robots import get_robot
from skills.robots.scene import OBJECT_BODY, OBJECT_GEOM, OBJECT_JOINT, build_scene_model
from skills.skill import build_skill


@pytest.fixture(scope="module")
def built() -> dict[str, tuple[Motion, object]]:
    out = {}
    for ex in EXAMPLES:
        motion = ex.motion()
        out[ex.name] = (motion, ex.skill(motion))
    return out


def _posed(name: str, motion: Motion):
    """The example's robot, its MuJoCo model and data, and the motion's qpos per frame."""
    robot = get_robot(get_example(name).robot)
    model = robot_model(robot)
    qpos = qpos_trajectory(robot, motion.root_pos.astype(float), motion.root_quat.astype(float),
                           motion.joint_pos.astype(float))
    return robot, model, mujoco.MjData(model), qpos


def _frames(name: str, motion: Motion):
    """Per frame: lowest corner z of each foot box, centre of mass, left foot box centre."""
    robot, model, data, qpos = _posed(name, motion)
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    lowest, com, left = [], [], []
    for q in qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        zs = []
        for geom in ("left_foot_geom", "right_foot_geom"):
            g = model.geom(geom).id
            corners = data.geom_xpos[g] + (signs * model.geom_size[g]) @ \
                data.geom_xmat[g].reshape(3, 3).T
            zs.append(corners[:, 2].min())
        lowest.append(zs)
        com.append(data.subtree_com[model.body(robot.root_body).id].copy())
        left.append(data.geom_xpos[model.geom("left_foot_geom").id].copy())
    return np.array(lowest), np.array(com), np.array(left)


@pytest.mark.parametrize("name", [ex.name for ex in EXAMPLES])
def test_example_motion_is_valid_and_planted(built, name: str) -> None:
    ex = get_example(name)
    motion, skill = built[name]
    robot = get_robot(ex.robot)
    motion.validate(robot.joint_names)
    assert motion.robot == ex.robot and motion.fps == 50.0 and motion.duration_s >= 2.0
    again = Motion.load(io.BytesIO(motion.to_bytes()), robot.joint_names)
    np.testing.assert_allclose(again.body_pos_w, motion.body_pos_w)
    # within the joint ranges
    model = robot_model(robot)
    rng = np.array([model.jnt_range[model.joint(n).id] for n in robot.joint_names])
    assert np.all(motion.joint_pos >= rng[:, 0] - 1e-5)
    assert np.all(motion.joint_pos <= rng[:, 1] + 1e-5)
    # starts and ends at rest
    assert np.abs(motion.joint_vel[0]).max() < 0.05 and np.abs(motion.joint_vel[-1]).max() < 0.05
    lowest, com, left = _frames(name, motion)
    assert lowest.min() > -0.002, "a foot goes through the floor"
    assert lowest[0].max() < 0.002, "the feet start on the floor"
    assert lowest[-1].max() < 0.002, "the feet end on the floor"
    # the left foot never slides
    skate = np.linalg.norm(left[:, :2] - left[0, :2], axis=1).max()
    assert skate < 0.002
    # the centre of mass stays above the left foot box while the right foot is in the air
    airborne = lowest[:, 1] > 0.01
    if airborne.any():
        half = model.geom_size[model.geom("left_foot_geom").id]
        rel = com[airborne, :2] - left[airborne, :2]
        assert np.all(np.abs(rel[:, 0]) < half[0] - 0.03), rel[:, 0]
        assert np.all(np.abs(rel[:, 1]) < half[1]), rel[:, 1]


@pytest.mark.parametrize("name", [ex.name for ex in EXAMPLES])
def test_example_limbs_do_not_pass_through_the_body(built, name: str) -> None:
    """MuJoCo's own contacts between the robot's geoms on every frame (the racket crossing
    the body in the backhand's backswing included): none deeper than 5 mm."""
    motion, _ = built[name]
    _, model, data, qpos = _posed(name, motion)
    deepest = 0.0
    for q in qpos:
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        for c in data.contact[:data.ncon]:  # the robot alone: no floor in this model
            deepest = min(deepest, float(c.dist))
    assert deepest > -0.005, f"{name}: two parts of the robot overlap by {-deepest * 1000:.1f} mm"


def test_strokes_and_kick_nominal_interactions(built) -> None:
    _, forehand = built["example-forehand"]
    nom = forehand.nominal
    assert forehand.robot == "humanoid_racket" and forehand.interaction.link == "racket_sweet_spot"
    assert 0.8 < nom.position[2] < 1.4, "contact at waist-to-chest height"
    assert nom.position[0] > 0.5 and nom.position[1] < 0, "in front, on the racket side"
    assert nom.direction[0] > 0.5 and nom.speed > 5.0, "swinging forwards, fast"
    _, backhand = built["example-backhand"]
    back = backhand.nominal
    assert backhand.robot == "humanoid_racket"
    assert 0.8 < back.position[2] < 1.4 and back.position[0] > 0.5
    assert back.position[1] > 0.3, "the backhand meets the ball on the other side of the body"
    assert np.linalg.norm(back.position - nom.position) > 1.0, "far apart: selection matters"
    assert back.direction[0] > 0.5 and back.direction[1] < 0 and back.speed > 5.0, \
        "swinging forwards and out to the right, fast"
    _, kick = built["example-kick"]
    nom = kick.nominal
    assert kick.robot == "humanoid" and kick.interaction.link == "right_foot"
    assert 0.03 < nom.position[2] < 0.2, "the foot meets a ball on the ground"
    assert nom.position[0] > 0.0 and nom.direction[0] > 0.9 and nom.speed > 3.0
    for _, skill in built.values():
        first, last = skill.interaction.window
        assert first < skill.interaction.contact_frame < last
        t = skill.sample_goals(100, np.random.default_rng(0))
        assert skill.confidence_region().contains(t.position).all()


def test_nominal_matches_the_link_path_and_refusals(built) -> None:
    motion, skill = built["example-kick"]
    robot = get_robot("humanoid")
    pos, _, vel = link_trajectory(robot, motion, "right_foot")
    t = skill.interaction.contact_frame
    np.testing.assert_allclose(skill.nominal.position, pos[t], atol=1e-6)
    np.testing.assert_allclose(skill.nominal.direction, vel[t] / np.linalg.norm(vel[t]), atol=1e-6)
    assert skill.nominal.time_s == pytest.approx(t / motion.fps)
    bad = [
        ({"link": "racket_sweet_spot", "contact_frame": 75, "window": [73, 77]}, robot,
         "interaction.link"),
        ({"link": "right_foot", "contact_frame": 75, "window": [73, 500]}, robot,
         "interaction.window"),
        ({"link": "right_foot", "contact_frame": 80, "window": [73, 77]}, robot,
         "interaction.contact_frame"),
        ({"link": "right_foot", "contact_frame": 75, "window": [73, 77]},
         get_robot("humanoid_racket"), "robot"),
    ]
    for interaction, rob, field in bad:
        with pytest.raises(GoalError) as err:
            build_skill("x", rob, motion, interaction)
        assert err.value.field == field
    with pytest.raises(GoalError) as err:
        build_skill("x", robot, motion, skill.interaction.to_dict(), goal={"cone_deg": 190})
    assert err.value.field == "goal.cone_deg"


def test_install_examples_into_an_empty_library(tmp_path) -> None:
    from app.db import Database
    from app.services.examples import install_examples
    from app.services.skills import list_skills, load_motion
    from storage.blobs import BlobStore
    from storage.migrate import upgrade

    db = Database(f"sqlite:///{tmp_path / 'studio.db'}")
    upgrade(db.engine)
    blobs = BlobStore(tmp_path / "blobs")
    with db.session() as s:
        created = install_examples(s, blobs)
    assert [c["name"] for c in created] == [ex.name for ex in EXAMPLES]
    with db.session() as s:
        assert install_examples(s, blobs) == []  # not empty any more: nothing added
        items = list_skills(s, limit=10)["items"]
        assert {i["name"] for i in items} == {ex.name for ex in EXAMPLES}
        for item in items:
            _, motion = load_motion(s, item["motion_id"], blobs)
            assert motion.robot == item["robot"] and item["nominal"]["frame"] == \
                item["interaction"]["contact_frame"]
    db.dispose()


# --- the ball clips ------------------------------------------------------------------------------

BALL_EXAMPLES = [ex.name for ex in EXAMPLES if ex.obj is not None]
G = 9.81


def test_the_library_has_the_two_ball_clips() -> None:
    assert BALL_EXAMPLES == ["example-ball-pickup", "example-ball-bounce-catch"]


def _ball_scene(ex, motion):
    """The skill's scene, the robot's qpos per frame, the hand sites and hand/ball geoms."""
    robot = get_robot(ex.robot)
    model = build_scene_model(robot, ex.obj)
    data = mujoco.MjData(model)
    qpos = qpos_trajectory(robot, motion.root_pos.astype(float), motion.root_quat.astype(float),
                           motion.joint_pos.astype(float))
    sites = [model.site(robot.interaction_links[f"{s}_hand"]).id for s in ("left", "right")]
    hands = [[model.geom(f"{s}_hand_geom").id] for s in ("left", "right")]
    return robot, model, data, qpos, sites, hands


def _place(model, data, qpos, ball_pos, ball_quat) -> None:
    adr = model.jnt_qposadr[model.joint(OBJECT_JOINT).id]
    data.qpos[:qpos.shape[0]] = qpos
    data.qpos[adr:adr + 3] = ball_pos
    data.qpos[adr + 3:adr + 7] = ball_quat
    mujoco.mj_kinematics(model, data)


@pytest.mark.parametrize("name", BALL_EXAMPLES)
def test_ball_clip_is_a_valid_object_skill(built, name: str) -> None:
    ex = get_example(name)
    motion, skill = built[name]
    robot = get_robot(ex.robot)
    motion.validate(robot.joint_names)
    T = motion.num_frames
    for arr, width in ((motion.object_pos, 3), (motion.object_quat, 4),
                       (motion.object_lin_vel, 3), (motion.object_ang_vel, 3),
                       (motion.contact, 1)):
        assert arr is not None and arr.shape == (T, width)
    assert set(np.unique(motion.contact)) == {0.0, 1.0}
    assert motion.meta["contact_channels"] == ["hand_ball"]
    assert motion.meta["object"]["kind"] == "ball" and motion.meta["object"]["radius"] == 0.12
    again = Motion.load(io.BytesIO(motion.to_bytes()), robot.joint_names)
    np.testing.assert_allclose(again.object_pos, motion.object_pos)
    # the skill: both hands, a ball of the meta's size, the rule that fits the clip
    assert skill.object.kind == "ball" and skill.object.radius == pytest.approx(0.12)
    assert skill.object.mass == pytest.approx(0.6)
    assert skill.object.restitution == pytest.approx(0.8)
    assert skill.object.success == ("pickup" if "pickup" in name else "none")
    assert skill.interaction.link == "right_hand"
    rebuilt = build_skill(name, robot, motion, skill.interaction.to_dict(), goal=ex.goal,
                          obj=skill.object.to_dict())
    assert rebuilt.to_dict() == skill.to_dict()
    # the decisive contact: the hands close on the ball at the contact frame
    t = skill.interaction.contact_frame
    assert motion.contact[t, 0] == 1.0 and motion.contact[t - 1, 0] == 0.0
    first, last = skill.interaction.window
    assert first < t < last
    ball = motion.object_pos[t].astype(float)
    assert np.linalg.norm(skill.nominal.position - ball) < 0.12 + 0.05
    assert skill.nominal.position[1] < ball[1] - 0.12, "the right hand, on the ball's right side"


@pytest.mark.parametrize("name", BALL_EXAMPLES)
def test_held_ball_sits_between_the_palms_on_their_surface(built, name: str) -> None:
    """On contact frames each hand's box is on the ball (MuJoCo signed distance within
    [SQUEEZE, 1.5] cm: the pickup presses ``SQUEEZE`` into it) and the centre is the midpoint
    of the hands; off them no hand is inside it, and the ball never enters the rest of the
    body."""
    ex = get_example(name)
    motion, _ = built[name]
    robot, model, data, qpos, sites, hands = _ball_scene(ex, motion)
    ball_geom = model.geom(OBJECT_GEOM).id
    not_body = (0, model.body(OBJECT_BODY).id)  # the world (floor) and the ball
    body = [g for g in range(model.ngeom) if model.geom_bodyid[g] not in not_body
            and all(g not in h for h in hands)]
    held = motion.contact[:, 0] > 0.5
    gaps, offsets, body_gap = np.zeros((motion.num_frames, 2)), [], np.inf
    for t in range(motion.num_frames):
        _place(model, data, qpos[t], motion.object_pos[t], motion.object_quat[t])
        for i, geoms in enumerate(hands):
            gaps[t, i] = min(mujoco.mj_geomDistance(model, data, g, ball_geom, 1.0, None)
                             for g in geoms)
        body_gap = min(body_gap, *(mujoco.mj_geomDistance(model, data, g, ball_geom, 1.0, None)
                                   for g in body))
        if held[t]:
            mid = 0.5 * (data.site_xpos[sites[0]] + data.site_xpos[sites[1]])
            offsets.append(motion.object_pos[t] - mid)
    assert gaps[held].min() >= SQUEEZE - 1e-3 and gaps[held].max() <= 0.015, gaps[held]
    # holding, the palms press up to the library's squeeze into the ball (a grip that
    # friction can carry), and all of it for most of the hold
    squeeze = SQUEEZE if name == "example-ball-pickup" else 0.0
    assert gaps[held].max() < 1e-3 and gaps[held].min() > squeeze - 1e-3, "the palms grip"
    assert np.mean(np.abs(gaps[held] - squeeze) < 1e-3) > 0.7, "the palms squeeze the ball"
    assert gaps[~held].min() > -1e-4, "a free hand goes into the ball"
    assert np.abs(np.array(offsets)).max() < 1e-4, "the held ball is not between the palms"
    assert body_gap > 0.0, "the ball goes into the body"


def test_pickup_ball_rests_on_the_floor_then_is_held_above_1m(built) -> None:
    motion, skill = built["example-ball-pickup"]
    pos, vel = motion.object_pos.astype(float), motion.object_lin_vel.astype(float)
    grasp = skill.interaction.contact_frame
    np.testing.assert_allclose(pos[:grasp + 1], np.tile(pos[0], (grasp + 1, 1)), atol=1e-6)
    assert pos[0, 2] == pytest.approx(0.12, abs=1e-5), "resting on the floor (z = radius)"
    assert pos[0, 0] > 0.3, "in front of the feet"
    assert np.abs(vel[:grasp]).max() < 1e-6 and np.abs(motion.object_ang_vel[:grasp]).max() == 0
    assert motion.contact[:grasp, 0].max() == 0.0 and motion.contact[grasp:, 0].min() == 1.0
    assert pos[-1, 2] > 1.0, "ends at chest height"
    last = int(0.5 * motion.fps)
    assert pos[-last:, 2].min() > 1.0
    assert np.abs(pos[-last:] - pos[-1]).max() < 1e-6, "held still for the last 0.5 s"


def test_bounce_ball_falls_bounces_once_with_its_restitution_and_is_caught(built) -> None:
    motion, skill = built["example-ball-bounce-catch"]
    dt = 1.0 / motion.fps
    pos, vel = motion.object_pos.astype(float), motion.object_lin_vel.astype(float)
    held = motion.contact[:, 0] > 0.5
    release = int(np.argmin(held))
    catch = skill.interaction.contact_frame
    assert held[:release].all() and not held[release:catch].any() and held[catch:].all()
    assert pos[0, 2] > 1.0 and pos[-1, 2] > 1.0, "held at chest height before and after"
    free = np.arange(release, catch)
    # off contact the ball is ballistic: -g vertically, nothing horizontally, except across
    # the one frame pair where it bounces (v_z turns from down to up)
    bounce = [t for t in free[:-1] if vel[t, 2] < -0.5 and vel[t + 1, 2] > 0.5]
    assert len(bounce) == 1, "one bounce"
    b = bounce[0]
    mids = [t for t in free[1:-1] if t not in (b, b + 1)]
    acc = (pos[np.add(mids, 1)] - 2 * pos[mids] + pos[np.subtract(mids, 1)]) / dt**2
    np.testing.assert_allclose(acc[:, 2], -G, atol=0.05)
    np.testing.assert_allclose(acc[:, :2], 0.0, atol=0.05)
    acc_v = (vel[np.add(mids, 1)] - vel[np.subtract(mids, 1)]) / (2 * dt)
    np.testing.assert_allclose(acc_v[:, 2], -G, atol=0.02)
    assert pos[free, 2].min() >= 0.12 - 1e-5, "never below the floor"
    # the bounce: from the last frame before it, the parabola reaches z = r at tau; the
    # rebound speed there, read back from the first frame after it, is e times the impact's
    z0, v0 = pos[b, 2] - 0.12, vel[b, 2]
    tau = (v0 + np.sqrt(v0**2 + 2 * G * z0)) / G
    assert 0 < tau < dt
    v_in = v0 - G * tau
    v_out = vel[b + 1, 2] + G * (dt - tau)
    assert v_out / -v_in == pytest.approx(0.8, abs=0.01)
    rise = dt - tau
    assert pos[b + 1, 2] == pytest.approx(0.12 + v_out * rise - 0.5 * G * rise**2, abs=1e-4)
    # caught at the top of the rebound (still rising a frame before): the hands meet the ball
    assert 0.0 < vel[catch - 1, 2] <= G * dt + 1e-3
    assert np.abs(pos[catch] - pos[catch - 1]).max() < 0.01
    assert np.abs(vel[catch]).max() < 0.1, "a soft catch: the hands take the ball at rest"


def test_released_ball_flies_as_mujoco_simulates_it(built) -> None:
    """The scene's own ball, dropped from the release state, follows the reference flight."""
    ex = get_example("example-ball-bounce-catch")
    motion, skill = built[ex.name]
    model = build_scene_model(get_robot(ex.robot), ex.obj)
    data = mujoco.MjData(model)
    adr = model.jnt_qposadr[model.joint(OBJECT_JOINT).id]
    dof = model.jnt_dofadr[model.joint(OBJECT_JOINT).id]
    release = int(np.argmin(motion.contact[:, 0] > 0.5)) - 1
    away = model.qpos0[:adr].copy()
    away[0] = 20.0  # the robot out of the way
    data.qpos[:adr] = away
    data.qpos[adr:adr + 3] = motion.object_pos[release]
    data.qpos[adr + 3:adr + 7] = motion.object_quat[release]
    data.qvel[dof:dof + 3] = motion.object_lin_vel[release]
    steps = int(round(1.0 / motion.fps / model.opt.timestep))
    err = []
    for t in range(release + 1, skill.interaction.contact_frame + 1):
        for _ in range(steps):
            mujoco.mj_step(model, data)
            data.qpos[:adr], data.qvel[:dof] = away, 0.0
        err.append(np.abs(data.qpos[adr:adr + 3] - motion.object_pos[t]).max())
    assert max(err) < 0.02, max(err)


@pytest.mark.parametrize("name", BALL_EXAMPLES)
def test_ball_clip_feet_stay_planted(built, name: str) -> None:
    motion, _ = built[name]
    robot, model, data, qpos = _posed(name, motion)
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    feet, lowest = [], []
    for q in qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        for geom in ("left_foot_geom", "right_foot_geom"):
            g = model.geom(geom).id
            corners = data.geom_xpos[g] + (signs * model.geom_size[g]) @ \
                data.geom_xmat[g].reshape(3, 3).T
            feet.append(corners)
            lowest.append(corners[:, 2].min())
    feet = np.array(feet).reshape(motion.num_frames, 2, 8, 3)
    assert np.linalg.norm(feet - feet[0], axis=-1).max() < 0.01, "a foot slides"
    assert min(lowest) > -0.005 and max(lowest) < 0.005, "a foot leaves or enters the floor"
