"""Objects in the training loop: the ball's reset from the reference, the contact sensors
against MuJoCo's own contact list, SkillMimic's HOI reward factors and the object success
rules on scripted trajectories. Real MuJoCo on the bundled humanoid kick with a ball."""

from __future__ import annotations

import math
from dataclasses import replace

import mujoco
import numpy as np
import pytest
import torch

from skills.env import objects
from skills.env import rewards as R
from skills.env.backend import STATE_SPEC
from skills.env.config import EnvConfig, RandomizationConfig, with_object
from skills.env.task import TaskEnv, library_object
from skills.examples.library import get_example
from skills.goals import GoalError
from skills.robots import get_robot
from skills.robots.scene import FLOOR_GEOM, OBJECT_BODY, OBJECT_GEOM
from skills.skill import SkillError, build_skill

NO_RANDOM = RandomizationConfig(push_vel=0.0, com_offset=0.0, encoder_bias=0.0,
                                foot_friction=(1.0, 1.0))
BALL = {"kind": "ball", "radius": 0.11, "mass": 0.43, "restitution": 0.7}


@pytest.fixture(scope="module")
def kick():
    ex = get_example("example-kick")
    return ex, get_robot(ex.robot), ex.motion()


def _placed_skill(kick, **obj):
    ex, robot, motion = kick
    nominal = ex.skill(motion).nominal.position
    pos = [float(nominal[0]), float(nominal[1]), 0.11]
    return build_skill("kick-ball", robot, motion, ex.interaction(), goal=ex.goal,
                       obj={**BALL, "position": pos, **obj})


def _tracked_motion(kick):
    """The kick with an object channel: a ball flying along x at 1 m/s, 1 m up, spinning."""
    _, _, motion = kick
    t = np.arange(motion.num_frames) / motion.fps
    pos = np.stack((0.5 + t, np.zeros_like(t), 1.0 + 0.3 * np.sin(t)), axis=1)
    vel = np.stack((np.ones_like(t), np.zeros_like(t), 0.3 * np.cos(t)), axis=1)
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1))
    ang = np.tile([0.0, 2.0, 0.0], (len(t), 1))
    contact = ((t > 1.0) & (t < 1.5)).astype(np.float32)[:, None]
    return replace(motion, object_pos=pos.astype(np.float32), object_quat=quat.astype(np.float32),
                   object_lin_vel=vel.astype(np.float32), object_ang_vel=ang.astype(np.float32),
                   contact=contact)


def _env(robot, skills, motions, n=6, root="floating", mode="additive", falls=False, **kw):
    cfg = with_object(EnvConfig(num_envs=n, seed=3, root=root, randomization=NO_RANDOM, **kw),
                      mode)
    if falls:  # no early termination: robots fall to the floor
        cfg.terminations.terms = {}
    return TaskEnv(robot, skills, motions, cfg)


def _object_qpos(env, i):
    b = env.backend
    q = b._qpos0 + b.object_qadr
    d = b._qvel0 + b.object_dadr
    return b.state[i, q:q + 7], b.state[i, d:d + 6]


# --- scene and reset ---------------------------------------------------------------------------


def test_object_reset_is_the_reference_state_of_the_start_frame(kick):
    ex, robot, _ = kick
    motion = _tracked_motion(kick)
    skill = build_skill("catch", robot, motion, ex.interaction(), obj=BALL)
    env = _env(robot, [skill], [motion], n=4)
    try:
        starts = [0, 10, 40, 70]
        for i, s in enumerate(starts):
            env.set_goals(torch.tensor([i]), 0, torch.zeros(1, 3), torch.tensor([[1.0, 0, 0]]),
                          start_step=s)
        for i, s in enumerate(starts):
            tm = s * env.step_dt
            want = np.array([0.5 + tm, 0.0, 1.0 + 0.3 * math.sin(tm)])
            qpos, qvel = _object_qpos(env, i)
            assert np.allclose(qpos[:3], want, atol=2e-3), (s, qpos[:3], want)
            assert np.allclose(qpos[3:], [1, 0, 0, 0], atol=1e-6)
            assert np.allclose(qvel[:3], [1.0, 0.0, 0.3 * math.cos(tm)], atol=2e-3)
            assert np.allclose(qvel[3:], [0.0, 2.0, 0.0], atol=1e-5)  # body frame = world here
            # the state the policy sees is the reference's
            assert torch.allclose(env.object_pos[i, 0], torch.tensor(want, dtype=torch.float32),
                                  atol=2e-3)
        ref = env._tables.views
        rows = env._ref_rows()
        assert torch.allclose(ref["ref_contact"][rows].bool(),
                              torch.tensor([(s * env.step_dt > 1.0) and (s * env.step_dt < 1.5)
                                            for s in starts]))
    finally:
        env.close()


def test_a_placed_object_rests_where_the_coach_put_it(kick):
    skill = _placed_skill(kick, position=[1.5, 0.5, 0.11])  # out of the kick's reach
    _, robot, motion = kick
    env = _env(robot, [skill], [motion], n=2)
    try:
        qpos, qvel = _object_qpos(env, 0)
        assert np.allclose(qpos[:3], skill.object.position, atol=1e-6)
        assert np.allclose(qvel, 0.0)
        # a ball left on the floor stays there
        for _ in range(5):
            env.step(torch.zeros(2, env.num_actions))
        assert abs(float(env.object_pos[0, 0, 2]) - 0.11) < 0.005
    finally:
        env.close()


def test_a_library_simulates_one_object(kick):
    _, robot, motion = kick
    a = _placed_skill(kick)
    b = replace(_placed_skill(kick, radius=0.2), name="big-ball")
    with pytest.raises(ValueError, match="different objects"):
        library_object([a, b])
    assert library_object([a, replace(a, name="same")]).radius == 0.11


def test_object_observations_are_in_the_heading_frame(kick):
    skill = _placed_skill(kick)
    _, robot, motion = kick
    env = _env(robot, [skill], [motion], n=2)
    try:
        layout = dict(env.observation_layout()["actor"])
        assert layout["object_state"] == 15 and layout["hand_contacts"] == 2
        assert dict(env.observation_layout()["critic"])["ref_object_state"] == 15
        obs = env.get_observations()["actor"]
        names = [k for k, _ in env.observation_layout()["actor"]]
        start = sum(size for _, size in env.observation_layout()["actor"]
                    [:names.index("object_state")])
        rel = obs[:, start:start + 3]
        anchor = env.body_pos[:, env.anchor]
        world = env.object_pos[:, 0] - anchor
        # the heading frame keeps heights and horizontal distances
        assert torch.allclose(rel[:, 2], world[:, 2], atol=1e-5)
        assert torch.allclose(rel[:, :2].norm(dim=-1), world[:, :2].norm(dim=-1), atol=1e-5)
    finally:
        env.close()


# --- contacts ---------------------------------------------------------------------------------


def _subtree(model, body):
    out = {body}
    for b in range(model.nbody):
        p = b
        while p != 0:
            if p == body:
                out.add(b)
                break
            p = int(model.body_parentid[p])
    return out


def _flags_from_contact_list(model, data, robot):
    """What the contact flags should be, from MuJoCo's own contact list."""
    body = lambda name: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)  # noqa: E731
    site_body = lambda s: int(model.site_bodyid[  # noqa: E731
        mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, s)])
    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, OBJECT_GEOM)
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, FLOOR_GEOM)
    left = _subtree(model, site_body(robot.interaction_links["left_hand"]))
    right = _subtree(model, site_body(robot.interaction_links["right_hand"]))
    feet = set().union(*(_subtree(model, site_body(s)) for s in robot.foot_sites))
    rob = _subtree(model, body(robot.root_body))
    flags = dict(left=False, right=False, body_object=False, object_floor=False,
                 body_floor=False)
    for c in data.contact[:data.ncon]:
        g = {int(c.geom1), int(c.geom2)}
        other = (g - {obj, floor})
        b = int(model.geom_bodyid[next(iter(other))]) if other else -1
        if g == {obj, floor}:
            flags["object_floor"] = True
        elif obj in g and b in rob:
            key = "left" if b in left else "right" if b in right else "body_object"
            flags[key] = True
        elif floor in g and b in rob and b not in feet:
            flags["body_floor"] = True
    return flags


def test_contact_flags_agree_with_mujocos_contact_list(kick):
    """Scripted scenes (the ball in either hand, against the pelvis, on the floor, in the air)
    then falling robots: the sensor flags equal what MuJoCo's contact list says."""
    skill = _placed_skill(kick)
    _, robot, motion = kick
    n = 6
    env = _env(robot, [skill], [motion], n=n, falls=True)
    b = env.backend
    m = b.model
    d = mujoco.MjData(m)
    seen = {k: 0 for k in ("left", "right", "body_object", "object_floor", "body_floor")}
    try:
        # scripted: the ball's centre put at a body of each env
        places = [robot.interaction_links["left_hand"], robot.interaction_links["right_hand"],
                  robot.root_body, None, "air", None]
        for i, where in enumerate(places):
            mujoco.mj_setState(m, d, b.state[i], STATE_SPEC)
            mujoco.mj_forward(m, d)
            q = b._qpos0 + b.object_qadr
            if where == "air":
                b.state[i, q:q + 3] = [3.0, 3.0, 2.0]
            elif where in robot.interaction_links.values():
                sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, where)
                b.state[i, q:q + 3] = d.site_xpos[sid] + [0.0, 0.0, 0.0]
            elif where is not None:
                b.state[i, q:q + 3] = d.xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY,
                                                             where)]
        gen = torch.Generator().manual_seed(0)
        for step in range(100):
            action = torch.zeros(n, env.num_actions) if step < 2 else \
                2.0 * torch.randn(n, env.num_actions, generator=gen)
            env.step(action)
            got = objects.contact_flags(env.contacts_found[..., 0])
            for i in range(n):
                mujoco.mj_setState(b._env_models[i], d, b.obs_state[i], STATE_SPEC)
                mujoco.mj_forward(b._env_models[i], d)
                want = _flags_from_contact_list(b._env_models[i], d, robot)
                have = dict(left=bool(got["hand_contact"][i, 0]),
                            right=bool(got["hand_contact"][i, 1]),
                            body_object=bool(got["body_object"][i]),
                            object_floor=bool(got["object_floor"][i]),
                            body_floor=bool(got["body_floor"][i]))
                assert have == want, (step, i, have, want)
                for k, v in want.items():
                    seen[k] += int(v)
        assert all(v > 0 for v in seen.values()), seen  # every flag was exercised
    finally:
        env.close()


# --- the HOI reward ---------------------------------------------------------------------------


def _hoi_ctx(n=4, bodies=5, joints=7):
    g = torch.Generator().manual_seed(1)
    body = torch.randn(n, bodies, 3, generator=g)
    q = torch.randn(n, joints, generator=g)
    obj = torch.randn(n, 3, generator=g)
    rot = torch.eye(3).expand(n, 3, 3)
    contact = torch.tensor([True, False, True, False])[:n]
    return {"body_pos": body, "ref_body_pos": body.clone(), "joint_pos": q,
            "ref_joint_pos": q.clone(), "body_lin_vel": body, "ref_body_lin_vel": body.clone(),
            "joint_vel": q, "ref_joint_vel": q.clone(), "object_pos": obj,
            "ref_object_pos": obj.clone(), "object_rot": rot, "ref_object_rot": rot.clone(),
            "object_lin_vel": obj, "ref_object_lin_vel": obj.clone(), "object_ang_vel": obj,
            "ref_object_ang_vel": obj.clone(), "hands_object": contact,
            "ref_contact": contact.clone(), "body_object": torch.zeros(n, dtype=torch.bool),
            "body_floor": torch.zeros(n, dtype=torch.bool)}


LAMBDAS = dict(lambda_p=20.0, lambda_r=20.0, lambda_op=1.0, lambda_ig=20.0, lambda_hands=5.0,
               lambda_body=5.0, lambda_floor=5.0)


def test_each_hoi_factor_is_one_at_zero_error_and_falls_with_error():
    ctx = _hoi_ctx()
    one = torch.ones(4)
    assert torch.allclose(R.hoi_body(ctx, 20.0, 20.0, 1.0, 1.0), one)
    assert torch.allclose(R.hoi_object(ctx, 1.0, 1.0, 1.0, 1.0), one, atol=1e-3)
    assert torch.allclose(R.hoi_interaction(ctx, 20.0), one)
    assert torch.allclose(R.hoi_contact(ctx, 5.0, 5.0, 5.0), one)
    assert torch.allclose(R.hoi(ctx, **LAMBDAS), one)

    def moved(key, by):
        return {**ctx, key: ctx[key] + by}

    # body: every body 0.1 m off -> exp(-20 * 0.01)
    c = moved("body_pos", torch.tensor([0.1, 0.0, 0.0]))
    assert torch.allclose(R.hoi_body(c, 20.0, 20.0), torch.full((4,), math.exp(-0.2)))
    # the interaction graph sees the same body offset from the object
    assert torch.allclose(R.hoi_interaction(c, 20.0), torch.full((4,), math.exp(-0.2)))
    # joints 0.1 rad off -> exp(-20 * 0.01)
    c = moved("joint_pos", 0.1)
    assert torch.allclose(R.hoi_body(c, 20.0, 20.0), torch.full((4,), math.exp(-0.2)))
    # the object 0.5 m off: exp(-1 * 0.25) (released) and exp(-20 * 0.25) (paper)
    c = moved("object_pos", torch.tensor([0.0, 0.5, 0.0]))
    assert torch.allclose(R.hoi_object(c, 1.0), torch.full((4,), math.exp(-0.25)))
    assert torch.allclose(R.hoi_object(c, 20.0), torch.full((4,), math.exp(-5.0)))
    # moving the object alone also breaks the interaction graph
    assert bool((R.hoi_interaction(c, 20.0) < 0.1).all())
    # a missed contact, an unwanted body contact: exp(-5) each, exp(-10) together
    c = {**ctx, "hands_object": ~ctx["hands_object"]}
    assert torch.allclose(R.hoi_contact(c, 5.0, 5.0), torch.full((4,), math.exp(-5.0)))
    c["body_object"] = torch.ones(4, dtype=torch.bool)
    assert torch.allclose(R.hoi_contact(c, 5.0, 5.0), torch.full((4,), math.exp(-10.0)))
    # the product: larger errors, smaller reward, and no factor makes up for another
    errs = [0.0, 0.05, 0.1, 0.2]
    vals = [float(R.hoi(moved("body_pos", torch.tensor([e, 0.0, 0.0])), **LAMBDAS)[0])
            for e in errs]
    assert vals == sorted(vals, reverse=True) and vals[0] == pytest.approx(1.0)
    bad_obj = moved("object_pos", torch.tensor([0.0, 0.0, 1.0]))
    assert float(R.hoi(bad_obj, **LAMBDAS)[0]) < 0.01


def test_additive_object_terms():
    ctx = _hoi_ctx()
    assert torch.allclose(R.object_pos(ctx, std=0.3), torch.ones(4))
    off = {**ctx, "object_pos": ctx["object_pos"] + torch.tensor([0.3, 0.0, 0.0])}
    assert torch.allclose(R.object_pos(off, std=0.3), torch.full((4,), math.exp(-1.0)))
    assert torch.equal(R.object_contact(ctx), torch.ones(4))
    missed = {**ctx, "hands_object": ~ctx["hands_object"]}
    assert torch.equal(R.object_contact(missed), torch.zeros(4))
    bumped = {**ctx, "body_object": torch.tensor([True, False, False, False])}
    assert torch.equal(R.object_contact(bumped), torch.tensor([0.0, 1.0, 1.0, 1.0]))


def test_hoi_mode_trains_on_the_product_alone(kick):
    skill = _placed_skill(kick)
    _, robot, motion = kick
    env = _env(robot, [skill], [motion], n=2, mode="hoi")
    try:
        assert env.reward_names == ["hoi"]
        _, reward, _, _ = env.step(torch.zeros(2, env.num_actions))
        assert bool(((reward >= 0) & (reward <= 5.0 * env.step_dt + 1e-6)).all())
    finally:
        env.close()


# --- success rules on scripted trajectories ---------------------------------------------------


def _scripted(env, path, start, steps):
    """Run ``steps`` steps from ``start`` with the ball put on ``path(k)`` before each (None:
    left to the physics); returns the completed motions' outcomes."""
    n = env.num_envs
    env.set_goals(torch.arange(n), 0, torch.zeros(n, 3), torch.tensor([[1.0, 0, 0]] * n),
                  start_step=start)
    b = env.backend
    q = b._qpos0 + b.object_qadr
    dq = b._qvel0 + b.object_dadr
    out = []
    for k in range(steps):
        for i in range(n):
            p = path(i, k)
            if p is not None:
                b.state[i, q:q + 3] = p
                b.state[i, dq:dq + 6] = 0.0
        env.step(torch.zeros(n, env.num_actions))
        done = env.pop_completed()
        if done is not None:
            out.append(done)
    return {k: torch.cat([o[k] for o in out]) for k in out[0]} if out else None


def test_success_rules_on_scripted_trajectories(kick):
    ex, robot, _ = kick
    motion = _tracked_motion(kick)
    skill = build_skill("lift", robot, motion, ex.interaction(),
                        obj={**BALL, "success": "pickup"})
    cfg = with_object(EnvConfig(num_envs=4, seed=0, root="fixed", action_mode="residual",
                                randomization=NO_RANDOM))
    cfg.terminations.terms = {}
    env = TaskEnv(robot, [skill], [motion], cfg)
    try:
        length = int(env.ref.length[0])
        start = length - 40
        end_ref = env._tables.views["obj_end"][0].numpy()
        apex = float(env._tables.views["obj_apex"][0])

        def path(i, k):
            if i == 0:  # lifted from 0.5 m to 1.25 m and held
                return [0.4, 0.0, min(0.5 + 0.05 * k, 1.25)]
            if i == 1:  # dropped from 1.5 m: the physics takes it to the floor
                return [1.0, 0.0, 1.5] if k == 0 else None
            if i == 2:  # carried to the reference's end, its apex reached once
                return [*end_ref[:2], apex] if k == 3 else end_ref
            return [6.0, 0.0, 0.11]  # left far away on the floor

        rec = _scripted(env, path, start, 41)
        assert rec is not None and sorted(rec["env"].tolist()) == [0, 1, 2, 3]
        by = {int(e): i for i, e in enumerate(rec["env"])}
        assert bool(rec["pickup"][by[0]]) and not bool(rec["pickup"][by[1]])
        assert float(rec["object_max_height"][by[0]]) > 1.0
        assert bool(rec["placed"][by[2]]) and not bool(rec["placed"][by[3]])
        assert bool(rec["layup"][by[2]]) and not bool(rec["layup"][by[3]])
        # the dribble share: the ball near the root on every frame, or on none
        assert float(rec["dribble"][by[0]]) > 0.9 and float(rec["dribble"][by[3]]) == 0.0
        assert float(rec["object_error"][by[3]]) > 2.0 > float(rec["object_error"][by[2]])
    finally:
        env.close()


# --- bad input --------------------------------------------------------------------------------


@pytest.mark.parametrize("obj, field", [
    ({"kind": "ball", "radius": 0.0}, "object.radius"),
    ({"kind": "ball", "radius": -0.1}, "object.radius"),
    ({"kind": "ball", "radius": 0.1, "mass": float("nan")}, "object.mass"),
    ({"kind": "ball", "radius": 0.1, "mass": 1e9}, "object.mass"),
    ({"kind": "box"}, "object.size"),
    ({"kind": "box", "size": [0.2, 0.0, 0.2]}, "object.size"),
    ({"kind": "ball", "radius": 0.1, "restitution": 1.5}, "object.restitution"),
    ({"kind": "ball", "radius": 0.1, "restitution": -0.1}, "object.restitution"),
    ({"kind": "ball", "radius": 0.1, "success": "layup", "density": 100.0,
      "mass": 1.0}, "object.density"),
    ({"kind": "box", "size": [0.2, 0.2, 0.2], "success": "dribble"}, "object.success"),
    ({"kind": "ball", "radius": 0.1, "success": "score"}, "object.success"),
    ({"kind": "ball", "radius": 0.1, "position": [0, 0]}, "object.position"),
    ({"kind": "ball", "radius": 0.1}, "object.position"),  # no channel, not placed
])
def test_bad_objects_are_refused_naming_the_field(kick, obj, field):
    ex, robot, motion = kick
    with pytest.raises(GoalError) as err:  # SkillError, or GoalError for a non-number
        build_skill("bad", robot, motion, ex.interaction(), obj=obj)
    assert err.value.field == field, err.value


def test_an_object_needs_a_robot_with_hands(kick):
    ex, robot, motion = kick
    handless = replace(robot, interaction_links={k: v for k, v in robot.interaction_links.items()
                                                 if k != "left_hand"})
    with pytest.raises(SkillError, match="hand"):
        build_skill("bad", handless, motion, ex.interaction(),
                    obj={**BALL, "position": [0.3, 0.0, 0.11]})


def test_density_sets_the_mass(kick):
    skill = _placed_skill(kick, mass=None, density=1000.0)
    assert skill.object.mass == pytest.approx(1000.0 * 4 / 3 * math.pi * 0.11**3)
    assert "density" not in skill.object.to_dict()
    assert OBJECT_BODY == "object"


def test_target_terms_can_target_the_object(kick):
    """An ``object`` link: the nominal interaction is the ball's at the contact frame and the
    env's link is the simulated ball, so the target terms pay for where the ball goes."""
    ex, robot, _ = kick
    motion = _tracked_motion(kick)
    inter = {**ex.interaction(), "link": "object"}
    skill = build_skill("ball-target", robot, motion, inter, obj=BALL)
    f = inter["contact_frame"]
    assert np.allclose(skill.nominal.position, motion.object_pos[f], atol=1e-6)
    assert np.allclose(skill.nominal.direction, motion.object_lin_vel[f]
                       / np.linalg.norm(motion.object_lin_vel[f]), atol=1e-5)
    env = _env(robot, [skill], [motion], n=2)
    try:
        env.step(torch.zeros(2, env.num_actions))
        pos, vel, _ = env.link_state()
        assert torch.allclose(pos, env.object_pos[:, 0]) and torch.allclose(
            vel, env.object_lin_vel[:, 0])
    finally:
        env.close()
    with pytest.raises(SkillError, match="has none"):
        build_skill("no-ball", robot, motion, inter)


def test_a_train_config_declares_the_object_terms(kick):
    from skills.train.job import env_config

    skill = _placed_skill(kick)
    cfg = env_config({"reward_mode": "hoi", "hoi_variant": "paper",
                      "rewards": {"hoi_lambda_op": 10.0}}, [skill])
    assert list(cfg.rewards) == ["hoi"]
    assert cfg.rewards["hoi"].params["lambda_op"] == 10.0  # the override, on the paper's
    assert cfg.rewards["hoi"].params["lambda_floor"] == 5.0
    assert "object_state" in cfg.observations["actor"]
    assert "ref_object_state" in cfg.observations["critic"]
    assert {"pickup", "layup", "dribble", "placed"} <= set(cfg.outcomes)
    assert cfg.commands.chain is False
    additive = env_config({}, [skill])
    assert {"target_pos", "object_pos", "object_contact"} <= set(additive.rewards)
    assert "object_state" in additive.observations["actor"]
    with pytest.raises(ValueError, match="unknown reward setting"):
        env_config({"rewards": {"hoi_lambda_op": 1.0}}, [skill])  # not declared in additive
    with pytest.raises(ValueError, match="needs skills with an object"):
        env_config({"reward_mode": "hoi"}, [])


def test_tracking_the_pickup_from_its_grasp_carries_the_ball_up() -> None:
    """The bundled pickup's grip is physical: a floating-base robot that only tracks the
    reference (zero residual) from the frame its palms close lifts the simulated ball above
    the pickup rule's 1 m (a grip without the squeeze leaves it on the floor)."""
    ex = get_example("example-ball-pickup")
    robot = get_robot(ex.robot)
    motion = ex.motion()
    skill = ex.skill(motion)
    env = _env(robot, [skill], [motion], n=1, action_mode="residual")
    grasp = int(round(ex.contact_s / env.step_dt))
    env.set_goals(torch.tensor([0]), 0, torch.from_numpy(skill.nominal.position[None]).float(),
                  torch.from_numpy(skill.nominal.direction[None]).float(), start_step=grasp)
    top = 0.0
    for _ in range(int(1.5 / env.step_dt)):
        env.step(torch.zeros(1, env.num_actions))
        top = max(top, float(env.object_pos[0, 0, 2]))
    assert top > 1.0, f"the ball rose to {top:.2f} m only"
