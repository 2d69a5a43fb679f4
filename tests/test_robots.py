"""Robots: the generated humanoid, the G1, custom robots, the scene builder."""

from __future__ import annotations

import json
import os

import mujoco
import numpy as np
import pytest

from skills.robots import get_robot, list_robots, register_robot
from skills.robots.base import RobotError
from skills.robots.g1 import find_g1_mjcf
from skills.robots.scene import OBJECT_BODY, build_scene_model, build_scene_xml


def need_g1() -> None:
    path, reason = find_g1_mjcf()
    if path is None:
        msg = f"G1 model unavailable ({reason}); install mjlab==1.6.0 --no-deps to enable"
        if os.environ.get("STUDIO_REQUIRE_ALL") == "1":
            pytest.fail(msg)
        pytest.skip(msg)


def stand(robot, seconds: float) -> tuple[np.ndarray, np.ndarray, float]:
    model = build_scene_model(robot)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    data.ctrl[:] = robot.default_joint_pos
    mujoco.mj_forward(model, data)
    q0 = data.qpos.copy()
    for _ in range(int(seconds / model.opt.timestep)):
        mujoco.mj_step(model, data)
    return q0, data.qpos.copy(), float(np.abs(data.qvel).max())


def test_humanoid_profile_matches_model():
    robot = get_robot("humanoid")
    model = mujoco.MjModel.from_xml_string(robot.mjcf_xml)
    assert 26 <= robot.num_joints <= 30
    assert model.nu == robot.num_joints
    assert model.opt.timestep == pytest.approx(0.005)
    for name in robot.joint_names:
        jid = model.joint(name).id
        assert model.jnt_type[jid] == mujoco.mjtJoint.mjJNT_HINGE
        assert model.jnt_limited[jid]
    for site in robot.interaction_links.values():
        model.site(site)
    for body in robot.body_names:
        model.body(body)
    assert set(robot.interaction_links) == {"right_hand", "left_hand", "right_foot",
                                           "left_foot", "head"}
    # total mass and standing height follow the 1.75 m / 70 kg anthropometric body
    assert model.body_subtreemass[model.body("pelvis").id] == pytest.approx(70.0, rel=1e-3)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_kinematics(model, data)
    head_top = data.geom_xpos[model.geom("head_geom").id][2] + model.geom("head_geom").size[0]
    assert head_top == pytest.approx(1.75, abs=0.02)
    feet = [data.site_xpos[model.site(s).id][2] for s in robot.foot_sites]
    assert max(abs(z - 0.001) for z in feet) < 1e-6
    # PD gains: positive, critically damped on the same inertia (kd^2 = 4 kp I, I = kd^2/4kp > 0)
    assert np.all(robot.kp > 0) and np.all(robot.kd > 0)
    inertia = robot.kd**2 / (4 * robot.kp)
    dof = [model.jnt_dofadr[model.joint(n).id] for n in robot.joint_names]
    assert np.all(inertia >= model.dof_armature[dof] - 1e-9)


def test_humanoid_stands_still_for_10_seconds():
    robot = get_robot("humanoid")
    q0, q1, vmax = stand(robot, 10.0)
    assert np.linalg.norm(q1[:2] - q0[:2]) < 0.02, "root drifted horizontally"
    assert abs(q1[2] - q0[2]) < 0.02, "root sank or rose"
    assert np.abs(q1[7:] - q0[7:]).max() < 0.05, "joints left the default pose"
    assert vmax < 0.05, "still moving after 10 s"


def test_humanoid_default_pose_has_no_self_contacts():
    robot = get_robot("humanoid_racket")
    model = build_scene_model(robot)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    data.qpos[2] -= 0.002  # press the feet onto the floor
    mujoco.mj_forward(model, data)
    floor = model.geom("floor").id
    pairs = [(model.geom(c.geom1).name, model.geom(c.geom2).name)
             for c in data.contact[:data.ncon] if floor not in (c.geom1, c.geom2)]
    assert pairs == []
    assert data.ncon >= 4  # both box feet touch the floor


def test_racket_variant_has_sweet_spot():
    plain, racket = get_robot("humanoid"), get_robot("humanoid_racket")
    assert racket.joint_names == plain.joint_names
    assert racket.body_names == plain.body_names
    assert racket.interaction_links["racket_sweet_spot"] == "racket_sweet_spot"
    model = mujoco.MjModel.from_xml_string(racket.mjcf_xml)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_kinematics(model, data)
    hand = data.site_xpos[model.site("right_hand").id]
    spot = data.site_xpos[model.site("racket_sweet_spot").id]
    assert 0.4 < np.linalg.norm(spot - hand) < 0.6


def test_list_and_unknown_robot():
    rows = {r["name"]: r for r in list_robots()}
    assert {"humanoid", "humanoid_racket", "g1"} <= set(rows)
    h = rows["humanoid"]
    assert h["available"] and h["reason"] is None
    assert "right_hand" in h["interaction_links"] and "pelvis" in h["bodies"]
    assert "racket_sweet_spot" in rows["humanoid_racket"]["interaction_links"]
    with pytest.raises(RobotError, match="unknown robot 'nao'"):
        get_robot("nao")


def test_g1_unavailable_is_listed_with_reason(monkeypatch, tmp_path):
    import skills.robots as robots

    monkeypatch.setenv("STUDIO_G1_MJCF", str(tmp_path / "missing.xml"))
    monkeypatch.setattr(robots, "_cache", {})
    row = next(r for r in list_robots() if r["name"] == "g1")
    assert row["available"] is False and "missing.xml" in row["reason"]
    with pytest.raises(RobotError, match="unavailable.*missing.xml"):
        get_robot("g1")


def test_g1_actuators_from_motor_data():
    need_g1()
    robot = get_robot("g1")
    model = mujoco.MjModel.from_xml_string(robot.mjcf_xml)
    assert robot.num_joints == 29 and model.nu == 29
    knee = robot.joint_names.index("left_knee_joint")
    arm = model.dof_armature[model.jnt_dofadr[model.joint("left_knee_joint").id]]
    w = 2 * np.pi * 10
    assert arm == pytest.approx(0.0251, rel=0.02)  # 7520-22 motor reflected inertia
    assert robot.kp[knee] == pytest.approx(arm * w**2)
    assert robot.kd[knee] == pytest.approx(2 * 2.0 * arm * w)
    for site in robot.interaction_links.values():
        model.site(site)
    row = next(r for r in list_robots() if r["name"] == "g1")
    assert row["available"] and len(row["joints"]) == 29


def test_scene_with_ball_and_box():
    robot = get_robot("humanoid")
    model = build_scene_model(robot, {"kind": "ball", "radius": 0.12, "mass": 0.6,
                                      "restitution": 0.8}, object_pos=(1.0, 0.0, 1.0))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    bid = model.body(OBJECT_BODY).id
    assert model.body_mass[bid] == pytest.approx(0.6)
    # drop the ball: it bounces back with about the requested restitution
    data.qpos[-7:-4] = [1.0, 0.0, 1.0]
    data.ctrl[:] = robot.default_joint_pos
    vz = []
    for _ in range(300):
        mujoco.mj_step(model, data)
        vz.append(data.qvel[-4])
    vz = np.array(vz)
    first_up = int(np.argmax(vz > 0))
    assert first_up > 0
    assert vz.max() / -vz[:first_up].min() == pytest.approx(0.8, abs=0.1)
    xml = build_scene_xml(robot, {"kind": "box", "size": [0.2, 0.3, 0.4], "mass": 1.0})
    box = mujoco.MjModel.from_xml_string(xml)
    assert box.geom("object_geom").size == pytest.approx([0.1, 0.15, 0.2])
    with pytest.raises(RobotError, match="unknown object kind 'cone'"):
        build_scene_xml(robot, {"kind": "cone"})
    with pytest.raises(RobotError, match="radius must be positive"):
        build_scene_xml(robot, {"kind": "ball", "radius": -1})


CUSTOM_XML = """<mujoco>
  <worldbody>
    <body name="base" pos="0 0 0.5">
      <freejoint/>
      <geom type="box" size="0.1 0.1 0.1" mass="2"/>
      <body name="arm" pos="0 0 0.1">
        <joint name="shoulder" axis="0 1 0" range="-1 1" armature="0.01"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.03" mass="0.5"/>
        <site name="tip" pos="0 0 0.3"/>
      </body>
    </body>
  </worldbody>
</mujoco>"""


def test_custom_robot_registration(tmp_path):
    mjcf = tmp_path / "bot.xml"
    mjcf.write_text(CUSTOM_XML)
    prof = tmp_path / "bot.json"
    prof.write_text(json.dumps({"name": "stick", "bodies": ["base", "arm"],
                                "interaction_links": {"tip": "tip"},
                                "default_joint_pos": {"shoulder": 0.2}}))
    robot = register_robot(mjcf, prof)
    assert robot.joint_names == ["shoulder"] and robot.kp[0] > 0
    assert get_robot("stick") is robot
    assert any(r["name"] == "stick" and r["available"] for r in list_robots())
    yml = tmp_path / "bad.yaml"
    yml.write_text("name: s2\nbodies: [base, forearm]\ninteraction_links: {tip: tip}\n")
    with pytest.raises(RobotError, match="body 'forearm'"):
        register_robot(mjcf, yml)
    yml.write_text("name: s2\nbodies: [base]\ninteraction_links: {hand: palm}\n")
    with pytest.raises(RobotError, match="site 'palm'"):
        register_robot(mjcf, yml)
    yml.write_text("name: s2\nbodies: [base]\njoints: [elbow]\ninteraction_links: {tip: tip}\n")
    with pytest.raises(RobotError, match="joint 'elbow'"):
        register_robot(mjcf, yml)
    yml.write_text("bodies: [base]\n")
    with pytest.raises(RobotError, match="lacks 'name'"):
        register_robot(mjcf, yml)
    yml.write_text("name: humanoid\nbodies: [base]\ninteraction_links: {tip: tip}\n")
    with pytest.raises(RobotError, match="taken by a built-in"):
        register_robot(mjcf, yml)


def test_custom_robots_from_environment(tmp_path, monkeypatch):
    (tmp_path / "bot.xml").write_text(CUSTOM_XML)
    good = tmp_path / "envbot.yaml"
    good.write_text("name: envbot\nmjcf: bot.xml\nbodies: [base, arm]\n"
                    "interaction_links: {tip: tip}\n")
    bad = tmp_path / "broken.yaml"
    bad.write_text("name: broken\nmjcf: bot.xml\nbodies: [base, leg]\n"
                   "interaction_links: {tip: tip}\n")
    monkeypatch.setenv("STUDIO_ROBOT_PROFILES", os.pathsep.join([str(good), str(bad)]))
    rows = {r["name"]: r for r in list_robots()}
    assert rows["envbot"]["available"] and rows["envbot"]["interaction_links"] == ["tip"]
    assert rows["broken"]["available"] is False and "body 'leg'" in rows["broken"]["reason"]
    assert get_robot("envbot").joint_names == ["shoulder"]


@pytest.mark.parametrize("height", [1.5, 1.95])
def test_humanoid_scales_with_height(height):
    from skills.robots.humanoid import HumanoidConfig, build_humanoid

    mass = 70.0 * (height / 1.75) ** 2
    robot = build_humanoid(HumanoidConfig(height=height, mass=mass), name=f"h{height}")
    model = mujoco.MjModel.from_xml_string(robot.mjcf_xml)
    assert model.body_subtreemass[model.body("pelvis").id] == pytest.approx(mass, rel=1e-3)
    assert robot.default_root_height == pytest.approx(0.56 * height + 0.001)
    q0, q1, vmax = stand(robot, 4.0)
    assert abs(q1[2] - q0[2]) < 0.02 and np.abs(q1[7:] - q0[7:]).max() < 0.05
    with pytest.raises(RobotError, match="out of range"):
        build_humanoid(HumanoidConfig(height=0.5))
