"""The bundled example library: plausible, planted, balanced motions and valid skills.

Everything here is real: the motions come from keyframes through MuJoCo kinematics, and the
checks read foot boxes, the centre of mass and the link path from MuJoCo. Runs in about 4 s.
"""

from __future__ import annotations

import io

import mujoco
import numpy as np
import pytest

from skills.examples import EXAMPLES, get_example
from skills.goals import GoalError
from skills.kinematics import link_trajectory, qpos_trajectory, robot_model
from skills.motion import Motion
from skills.robots import get_robot
from skills.skill import build_skill


@pytest.fixture(scope="module")
def built() -> dict[str, tuple[Motion, object]]:
    out = {}
    for ex in EXAMPLES:
        motion = ex.motion()
        out[ex.name] = (motion, ex.skill(motion))
    return out


def _frames(robot, motion):
    """Per frame: lowest corner z of each foot box, centre of mass, left foot box centre."""
    model = robot_model(robot)
    data = mujoco.MjData(model)
    qpos = qpos_trajectory(robot, motion.root_pos.astype(float), motion.root_quat.astype(float),
                           motion.joint_pos.astype(float))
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
    lowest, com, left = _frames(robot, motion)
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


def test_forehand_and_kick_nominal_interactions(built) -> None:
    _, forehand = built["example-forehand"]
    nom = forehand.nominal
    assert forehand.robot == "humanoid_racket" and forehand.interaction.link == "racket_sweet_spot"
    assert 0.8 < nom.position[2] < 1.4, "contact at waist-to-chest height"
    assert nom.position[0] > 0.5 and nom.position[1] < 0, "in front, on the racket side"
    assert nom.direction[0] > 0.5 and nom.speed > 5.0, "swinging forwards, fast"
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
