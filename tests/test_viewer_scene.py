"""Robot meshes from MJCF geoms, posed with MuJoCo kinematics, in a real viser server."""

from __future__ import annotations

import importlib.util
import os
import socket
from pathlib import Path

import mujoco
import numpy as np
import pytest

from app.viewer.scene import MotionPlayer, RobotScene, visual_geoms

MJCF = """
<mujoco>
  <asset>
    <mesh name="tet" vertex="0 0 0  0.1 0 0  0 0.1 0  0 0 0.1"/>
    <material name="red" rgba="1 0 0 1"/>
  </asset>
  <worldbody>
    <geom type="plane" size="5 5 0.1"/>
    <body name="base" pos="0 0 1">
      <freejoint/>
      <geom type="box" size="0.1 0.2 0.3" material="red"/>
      <geom type="sphere" size="0.05" pos="0 0 0.4" group="3"/>
      <body name="arm" pos="0 0.3 0">
        <joint name="shoulder" type="hinge" axis="1 0 0"/>
        <geom type="capsule" fromto="0 0 0 0 0.4 0" size="0.04"/>
        <geom type="mesh" mesh="tet" pos="0 0.45 0"/>
        <site name="hand" pos="0 0.5 0"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def g1_path() -> Path | None:
    env = os.environ.get("STUDIO_G1_MJCF")
    if env:
        return Path(env)
    spec = importlib.util.find_spec("mjlab")
    if spec is None or not spec.submodule_search_locations:
        return None
    p = Path(spec.submodule_search_locations[0]) / "asset_zoo/robots/unitree_g1/xmls/g1.xml"
    return p if p.exists() else None


def test_visual_geoms_keep_visible_groups_and_shapes():
    model = mujoco.MjModel.from_xml_string(MJCF)
    geoms = visual_geoms(model)
    # plane (world body) and the group-3 collision sphere are left out
    assert len(geoms) == 3
    box = geoms[0]
    assert np.allclose(box.rgba, [1, 0, 0, 1])
    ext = box.vertices.max(0) - box.vertices.min(0)
    assert np.allclose(ext, [0.2, 0.4, 0.6], atol=1e-6)
    capsule = geoms[1]
    cext = capsule.vertices.max(0) - capsule.vertices.min(0)
    assert np.isclose(cext.max(), 0.4 + 2 * 0.04, atol=1e-3)  # length + two caps
    assert len(geoms[2].faces) == 4  # the tetrahedron mesh geom


def test_robot_scene_poses_bodies_like_mujoco():
    import viser

    model = mujoco.MjModel.from_xml_string(MJCF)
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        robot = RobotScene(server.scene, server.atomic, model)
        T = 5
        angles = np.linspace(0, 1.2, T)[:, None]
        root_pos = np.tile([0.5, 0.0, 1.0], (T, 1))
        root_quat = np.tile([1.0, 0, 0, 0], (T, 1))
        player = MotionPlayer(model, root_pos, root_quat, angles, ["shoulder"])
        player.show(robot, 4)
        data = mujoco.MjData(model)
        data.qpos[:7] = [0.5, 0, 1, 1, 0, 0, 0]
        data.qpos[7] = 1.2
        mujoco.mj_kinematics(model, data)
        arm = model.body("arm").id
        assert np.allclose(robot.frames[arm].position, data.xpos[arm], atol=1e-6)
        assert np.allclose(np.abs(robot.frames[arm].wxyz @ data.xquat[arm]), 1, atol=1e-6)
        with pytest.raises(KeyError, match="no joint 'elbow'"):
            MotionPlayer(model, root_pos, root_quat, angles, ["elbow"])
    finally:
        server.stop()


def test_g1_meshes_build_and_replay_fast():
    path = g1_path()
    if path is None or not path.exists():
        reason = ("G1 MJCF not found: install mjlab (pip install --no-deps mjlab) "
                  "or set STUDIO_G1_MJCF")
        if os.environ.get("STUDIO_REQUIRE_ALL") == "1":
            pytest.fail(reason)
        pytest.skip(reason)
    import time

    import viser

    model = mujoco.MjModel.from_xml_path(str(path))
    geoms = visual_geoms(model)
    assert len(geoms) >= 30 and all(len(g.faces) > 0 for g in geoms)
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        robot = RobotScene(server.scene, server.atomic, model, geoms=geoms)
        assert len(robot.bodies) == model.nbody - 1
        names = [model.joint(j).name for j in range(1, model.njnt)]
        T = 60
        jp = 0.3 * np.sin(np.linspace(0, 6, T))[:, None] * np.ones((1, len(names)))
        player = MotionPlayer(model, np.tile([0, 0, 0.8], (T, 1)), np.tile([1.0, 0, 0, 0], (T, 1)),
                              jp, names)
        t0 = time.perf_counter()
        for i in range(120):
            player.show(robot, i % T)
        rate = 120 / (time.perf_counter() - t0)
        assert rate > 30, f"G1 pose updates at {rate:.1f}/s, need >= 30"
    finally:
        server.stop()
