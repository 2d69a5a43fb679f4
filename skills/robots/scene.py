"""Scenes: a robot on a floor, optionally with one free object (ball or box).

The robot MJCF has no floor (it is a model of the robot only); the training environment, the
viewer and the evaluation all simulate it in a scene built here with MuJoCo's MjSpec.
"""

from __future__ import annotations

import math
from typing import Any

import mujoco

from skills.robots.base import Robot, RobotError
from skills.robots.restitution import contact_params

OBJECT_BODY = "object"
OBJECT_JOINT = "object_free"
OBJECT_GEOM = "object_geom"
FLOOR_GEOM = "floor"
FLOOR_FRICTION_REF = [0.02, 1.0]  # the object-floor pair's friction rows: MuJoCo's default


def build_scene_spec(robot: Robot, object: dict[str, Any] | None = None,
                     object_pos: tuple[float, float, float] | None = None,
                     timestep: float | None = None) -> mujoco.MjSpec:
    """The robot plus a floor plane (z = 0) and, if given, an object with a free joint.

    ``object`` uses the skill layout: {"kind": "none"} | {"kind": "ball", "radius", "mass",
    "restitution", "friction"} | {"kind": "box", "size": [sx, sy, sz] (full lengths), "mass",
    "restitution", "friction"}.
    The object's contacts bounce with its restitution (``skills.robots.restitution``,
    calibrated for the scene's ``timestep``: the robot model's own unless given).
    """
    spec = mujoco.MjSpec.from_string(robot.mjcf_xml)
    if timestep is not None:
        spec.option.timestep = float(timestep)
    add_floor(spec)
    add_object(spec, object, object_pos)
    return spec


def add_floor(spec: mujoco.MjSpec) -> None:
    """The floor plane at z = 0 (with its texture and a light)."""
    spec.visual.headlight.ambient = [0.4, 0.4, 0.4]
    tex = spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D,
                           builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, width=256, height=256,
                           rgb1=[0.2, 0.3, 0.4], rgb2=[0.1, 0.2, 0.3])
    mat = spec.add_material(name="grid")
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    mat.texrepeat = [8, 8]
    spec.worldbody.add_geom(name=FLOOR_GEOM, type=mujoco.mjtGeom.mjGEOM_PLANE,
                            size=[0, 0, 0.05], material="grid", contype=1, conaffinity=1,
                            condim=3, friction=[1.0, 0.02, 0.01])
    spec.worldbody.add_light(pos=[0, 0, 4], dir=[0, 0, -1], castshadow=False)


def add_object(spec: mujoco.MjSpec, object: dict[str, Any] | None,
               object_pos: tuple[float, float, float] | None = None) -> None:
    """The object (if any, kind not "none") as a free body; its contacts bounce with its
    restitution at the spec's timestep."""
    kind = (object or {}).get("kind", "none")
    if kind == "none":
        return
    mass = float(object.get("mass", 0.6))
    if not (math.isfinite(mass) and mass > 0):
        raise RobotError(f"object mass must be positive, got {mass}")
    try:
        solref, solimp = contact_params(float(object.get("restitution", 0.6)),
                                        float(spec.option.timestep), int(spec.option.integrator))
    except (TypeError, ValueError) as exc:
        raise RobotError(f"object {exc}") from exc
    friction = float(object.get("friction", 0.8))
    if not (math.isfinite(friction) and friction >= 0):
        raise RobotError(f"object friction must be non-negative, got {friction}")
    if kind == "ball":
        radius = float(object.get("radius", 0.12))
        if not (math.isfinite(radius) and radius > 0):
            raise RobotError(f"ball radius must be positive, got {radius}")
        gtype, size, half_h = mujoco.mjtGeom.mjGEOM_SPHERE, [radius, 0, 0], radius
    elif kind == "box":
        full = [float(x) for x in object.get("size", [0.2, 0.2, 0.2])]
        if len(full) != 3 or not all(math.isfinite(x) and x > 0 for x in full):
            raise RobotError(f"box size must be 3 positive lengths, got {full}")
        gtype, size, half_h = mujoco.mjtGeom.mjGEOM_BOX, [x / 2 for x in full], full[2] / 2
    else:
        raise RobotError(f"unknown object kind {kind!r} (expected none, ball or box)")
    pos = list(object_pos) if object_pos is not None else [0.6, 0.0, half_h]
    body = spec.worldbody.add_body(name=OBJECT_BODY, pos=pos)
    body.add_freejoint(name=OBJECT_JOINT)
    condim = 6 if kind == "ball" else 3
    body.add_geom(name=OBJECT_GEOM, type=gtype, size=size, mass=mass, solref=solref,
                  solimp=solimp, condim=condim, friction=[friction, 0.01, 0.001],
                  contype=1, conaffinity=1, priority=1, rgba=[0.9, 0.45, 0.1, 1])
    # The floor contact is an explicit pair: its normal bounces with the restitution, its
    # friction is damped (solreffriction, which needs elliptic cones). With the bouncy
    # reference on the friction rows too, an oblique bounce gained energy: a tennis ball
    # arriving at 6.6 m/s, twice as fast along the floor, left it 2.4 times faster upwards.
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.add_pair(name="object_floor", geomname1=OBJECT_GEOM, geomname2=FLOOR_GEOM,
                  condim=condim, solref=solref, solimp=solimp, solreffriction=FLOOR_FRICTION_REF,
                  friction=[friction, friction, 0.01, 0.001, 0.001])
    spec.add_exclude(bodyname1="world", bodyname2=OBJECT_BODY)


def add_pd_servos(spec: mujoco.MjSpec, robot: Robot) -> None:
    """Replace the scene's actuators by one PD position servo per robot joint, with the
    profile's kp, kd and effort limit: the servos training, evaluation and the plausibility
    check all drive."""
    for act in list(spec.actuators):
        spec.delete(act)
    for i, name in enumerate(robot.joint_names):
        if spec.joint(name) is None:
            raise RobotError(f"robot {robot.name!r}: joint {name!r} not in its model")
        act = spec.add_actuator()
        act.name = f"studio_pd_{name}"
        act.target = name
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.set_to_position(kp=float(robot.kp[i]), kv=float(robot.kd[i]))
        act.ctrllimited = 0
        act.forcelimited = 1
        act.forcerange = [-float(robot.effort_limit[i]), float(robot.effort_limit[i])]


def build_scene_xml(robot: Robot, object: dict[str, Any] | None = None,
                    object_pos: tuple[float, float, float] | None = None) -> str:
    """The scene of ``build_scene_spec`` as MJCF text."""
    spec = build_scene_spec(robot, object, object_pos)
    spec.compile()
    return spec.to_xml()


def build_scene_model(robot: Robot, object: dict[str, Any] | None = None,
                      object_pos: tuple[float, float, float] | None = None,
                      timestep: float | None = None) -> mujoco.MjModel:
    """The compiled scene."""
    return build_scene_spec(robot, object, object_pos, timestep).compile()


def build_object_scene(object: dict[str, Any], timestep: float,
                       integrator: int = int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST),
                       object_pos: tuple[float, float, float] | None = None) -> mujoco.MjModel:
    """The floor and the object alone, with the robot scene's parameters: a ball's flight
    before a robot is in play (the throws of ``skills.throws``) costs microseconds a step."""
    spec = mujoco.MjSpec()
    spec.option.timestep = float(timestep)
    spec.option.integrator = integrator
    add_floor(spec)
    add_object(spec, object, object_pos)
    return spec.compile()
