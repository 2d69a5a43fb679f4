"""Restitution that means what it says: a ball dropped on the floor of a real scene bounces
back by its restitution, from any height, and bad values are refused.

Real MuJoCo: the humanoid's scene with a ball beside it (``build_scene_model``); about 3 s.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from skills.robots import get_robot
from skills.robots.base import RobotError
from skills.robots.restitution import bounce_ratio, contact_params, solref_for
from skills.robots.scene import OBJECT_JOINT, build_scene_model

RADIUS = 0.12


def _drop(e: float, height: float, timestep: float | None = None) -> float:
    """sqrt(apex / drop height) of the scene's ball (its bottom), dropped from rest 3 m from
    the robot, which stands on PD control at its default pose."""
    robot = get_robot("humanoid")
    model = build_scene_model(robot, {"kind": "ball", "radius": RADIUS, "mass": 0.6,
                                      "restitution": e},
                              object_pos=(3.0, 0.0, height + RADIUS), timestep=timestep)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    adr = model.jnt_qposadr[model.joint(OBJECT_JOINT).id]
    dadr = model.jnt_dofadr[model.joint(OBJECT_JOINT).id]
    data.qpos[adr:adr + 7] = [3.0, 0.0, height + RADIUS, 1.0, 0.0, 0.0, 0.0]
    data.ctrl[:] = robot.default_joint_pos
    rising, top = False, -math.inf
    for _ in range(int(3.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
        vz = data.qvel[dadr + 2]
        rising = rising or vz > 0
        if rising:
            top = max(top, float(data.qpos[adr + 2]))
            if vz < 0:
                break
    assert rising, "the ball never bounced"
    return math.sqrt(max(top - RADIUS, 0.0) / height)


@pytest.mark.parametrize("e", [0.5, 0.6, 0.7, 0.8, 0.9])
def test_a_dropped_ball_bounces_by_its_restitution_from_any_height(e):
    for height in (0.5, 1.0, 2.0):
        assert _drop(e, height) == pytest.approx(e, abs=0.03), height


def test_the_calibration_holds_at_another_timestep_and_an_inelastic_ball_stays_down():
    assert _drop(0.7, 1.0, timestep=0.002) == pytest.approx(0.7, abs=0.03)
    assert _drop(0.8, 1.5, timestep=0.005) == pytest.approx(0.8, abs=0.03)
    solref, solimp = contact_params(0.0, 0.005)
    assert bounce_ratio(solref, solimp, 0.005) < 0.05


def test_the_uncalibrated_spring_contact_depends_on_the_drop_height():
    """Why the one-step damping contact: the same closed-form spring-damper bounces by
    different amounts from different heights (the impact's phase within a 5 ms step)."""
    zeta = -math.log(0.5) / math.sqrt(math.pi**2 + math.log(0.5) ** 2)
    spring = [-20000.0, -2.0 * zeta * math.sqrt(20000.0)]
    ratios = [bounce_ratio(spring, [0.9, 0.95, 0.001, 0.5, 2.0], 0.005, drop_height=h)
              for h in (0.3, 0.5, 1.0, 2.0)]
    assert np.ptp(ratios) > 0.06
    calibrated = [bounce_ratio(*contact_params(0.5, 0.005), 0.005, drop_height=h)
                  for h in (0.3, 0.5, 1.0, 2.0)]
    assert np.ptp(calibrated) < 0.03
    assert solref_for(0.5, 0.005)[1] == pytest.approx(-300.0)


def test_a_restitution_outside_0_1_is_refused_with_its_name():
    robot = get_robot("humanoid")
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(RobotError, match="restitution must be in"):
            build_scene_model(robot, {"kind": "ball", "radius": 0.1, "mass": 0.5,
                                      "restitution": bad})
    with pytest.raises(ValueError, match="timestep must be positive"):
        contact_params(0.5, 0.0)
