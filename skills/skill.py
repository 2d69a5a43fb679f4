"""The Skill: one reference motion, the interaction window that decides its outcome, and the goal
region that training targets are drawn from (TaskNPoint, sections 2-3).

``Skill.to_dict()`` is the JSON layout of the ``/skills`` REST resource (see /tmp/interfaces.md):
``{id, name, robot, motion_id, interaction, goal, object, nominal, reward_scale}``.
``build_skill`` reads the nominal interaction off the motion at the contact frame through
``skills.kinematics.link_trajectory`` (MuJoCo), after refusing inconsistent input with the
offending field named.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from skills.goals import (
    ConfidenceRegion,
    GoalError,
    GoalRegion,
    GoalTargets,
    InteractionWindow,
    NominalInteraction,
    _number,
    confidence_region,
    sample_goals,
)
from skills.motion import Motion
from skills.robots.base import Robot

OBJECT_KINDS = ("none", "ball", "box")
MAX_NAME = 100
MIN_SPEED = 1e-3  # m/s: below this the link is at rest and its velocity has no direction
LINK_AXIS = 2  # the interaction site's local z axis is "the link's orientation axis"
MAX_REWARD_SCALE = 100.0


class SkillError(GoalError):
    """A skill is inconsistent with its motion or robot; ``field`` names the culprit."""


SUCCESS_RULES = {  # object success rules (SkillMimic, section 3.4) and the objects they need
    "none": ("ball", "box"), "pickup": ("ball", "box"), "layup": ("ball",),
    "dribble": ("ball",), "placed": ("ball", "box")}


@dataclass
class SkillObject:
    """The object a skill interacts with (``none``: a free-space skill).

    ``position`` places it (motion coordinates, m) when the motion has no object channel: the
    coach puts a ball at the foot for a kick, a box on the floor; the reference then holds it
    there. ``success`` names the object rule an evaluation reports (``SUCCESS_RULES``) next to
    the point target's. ``density`` (kg/m^3) may be given instead of ``mass``.
    """

    kind: str = "none"
    radius: float | None = None  # ball, m
    size: list[float] | None = None  # box full extents, m
    mass: float | None = None  # kg
    restitution: float | None = None  # 0..1
    friction: float | None = None  # sliding friction coefficient
    position: list[float] | None = None  # motion coordinates, m
    success: str = "none"
    density: float | None = None  # kg/m^3, input only: becomes ``mass``

    def __post_init__(self) -> None:
        if self.kind not in OBJECT_KINDS:
            raise SkillError("object.kind", f"must be one of {list(OBJECT_KINDS)}, "
                             f"got {self.kind!r}")
        if self.kind == "none":
            self.radius = self.size = self.mass = self.restitution = None
            self.friction = self.position = self.density = None
            self.success = "none"
            return
        self.restitution = _bounded(self.restitution, "object.restitution", 0.0, 1.0,
                                    default=0.5)
        self.friction = _bounded(self.friction, "object.friction", 0.0, 5.0, default=0.8)
        if self.kind == "ball":
            self.size = None
            self.radius = _bounded(self.radius, "object.radius", 1e-3, 1.0, default=None)
        else:
            self.radius = None
            if self.size is None:
                raise SkillError("object.size", "is required for a box: [x, y, z] in metres")
            self.size = _vector(self.size, "object.size", 1e-3, 2.0)
        if self.density is not None and self.mass is not None:
            raise SkillError("object.density", "give either mass or density, not both")
        if self.density is not None:
            density = _bounded(self.density, "object.density", 1.0, 20000.0, default=None)
            self.mass = density * self.volume
            self.density = None
        self.mass = _bounded(self.mass, "object.mass", 1e-3, 100.0, default=0.5)
        if self.position is not None:
            self.position = _vector(self.position, "object.position", -100.0, 100.0)
        if self.success not in SUCCESS_RULES:
            raise SkillError("object.success", f"must be one of {list(SUCCESS_RULES)}, "
                             f"got {self.success!r}")
        if self.kind not in SUCCESS_RULES[self.success]:
            raise SkillError("object.success", f"rule {self.success!r} needs a "
                             f"{' or '.join(SUCCESS_RULES[self.success])}, not a {self.kind}")

    @property
    def volume(self) -> float:
        """m^3 (0 without an object)."""
        if self.kind == "ball":
            return 4.0 / 3.0 * math.pi * float(self.radius) ** 3
        if self.kind == "box":
            return float(np.prod(self.size))
        return 0.0

    @property
    def half_height(self) -> float:
        """The centre's height above the floor when the object rests on it."""
        if self.kind == "ball":
            return float(self.radius)
        return 0.5 * float(self.size[2]) if self.kind == "box" else 0.0

    def to_dict(self) -> dict[str, Any]:
        if self.kind == "none":
            return {"kind": "none"}
        out: dict[str, Any] = {"kind": self.kind}
        if self.kind == "ball":
            out["radius"] = self.radius
        else:
            out["size"] = list(self.size or [])
        out.update(mass=self.mass, restitution=self.restitution, friction=self.friction,
                   success=self.success)
        if self.position is not None:
            out["position"] = list(self.position)
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> SkillObject:
        if d is None:
            return cls()
        if not isinstance(d, dict):
            raise SkillError("object", "must be an object with a kind")
        unknown = set(d) - {"kind", "radius", "size", "mass", "density", "restitution",
                            "friction", "position", "success"}
        if unknown:
            raise SkillError("object", f"unknown field(s) {sorted(unknown)}")
        success = d.get("success", "none")
        if not isinstance(success, str):
            raise SkillError("object.success", f"must be a rule name, got {success!r}")
        return cls(kind=d.get("kind", "none"), radius=d.get("radius"), size=d.get("size"),
                   mass=d.get("mass"), density=d.get("density"),
                   restitution=d.get("restitution"), friction=d.get("friction"),
                   position=d.get("position"), success=success)


def _vector(value: Any, name: str, lo: float, hi: float) -> list[float]:
    """Three finite numbers in [lo, hi]."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 3:
        raise SkillError(name, f"must be 3 numbers, got {value!r}")
    out = [_number(x, name) for x in value]
    if not all(lo <= x <= hi for x in out):
        raise SkillError(name, f"must be 3 numbers in [{lo:g}, {hi:g}], got {out}")
    return out


def _bounded(value: Any, name: str, lo: float, hi: float, default: float | None) -> float:
    if value is None:
        if default is None:
            raise SkillError(name, "is required")
        return default
    x = _number(value, name)
    if not lo <= x <= hi:
        raise SkillError(name, f"must be in [{lo}, {hi}], got {x}")
    return x


def _name(value: Any) -> str:
    if not isinstance(value, str) or not value.strip():
        raise SkillError("name", "must be a non-empty string")
    if len(value) > MAX_NAME:
        raise SkillError("name", f"must be at most {MAX_NAME} characters")
    return value.strip()


@dataclass
class Skill:
    """A skill of the library. ``nominal`` is filled in by ``build_skill``."""

    name: str
    robot: str
    interaction: InteractionWindow
    goal: GoalRegion = field(default_factory=GoalRegion)
    object: SkillObject = field(default_factory=SkillObject)
    nominal: NominalInteraction | None = None
    motion_id: int | None = None
    reward_scale: float = 1.0
    id: int | None = None

    def __post_init__(self) -> None:
        self.name = _name(self.name)
        if not isinstance(self.robot, str) or not self.robot:
            raise SkillError("robot", "must be a robot name")
        self.reward_scale = _number(self.reward_scale, "reward_scale")
        if not 0.0 < self.reward_scale <= MAX_REWARD_SCALE:
            raise SkillError("reward_scale", f"must be in (0, {MAX_REWARD_SCALE}]")

    # --- goals -------------------------------------------------------------------------------

    def _require_nominal(self) -> NominalInteraction:
        if self.nominal is None:
            raise SkillError("nominal", "is not known yet: build the skill from its motion")
        return self.nominal

    def sample_goals(self, n: int, rng: np.random.Generator | None = None,
                     widen: float = 1.0) -> GoalTargets:
        """n targets from this skill's goal region (``widen`` = 2 gives the GSR region)."""
        region = self.goal if widen == 1.0 else self.goal.widened(widen)
        return sample_goals(self._require_nominal(), region, n, rng)

    def confidence_region(self) -> ConfidenceRegion:
        return confidence_region(self._require_nominal().position, self.goal)

    # --- JSON --------------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "name": self.name,
            "robot": self.robot,
            "motion_id": self.motion_id,
            "interaction": self.interaction.to_dict(),
            "goal": self.goal.to_dict(),
            "object": self.object.to_dict(),
            "nominal": None if self.nominal is None else self.nominal.to_dict(),
            "reward_scale": self.reward_scale,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Skill:
        if not isinstance(d, dict):
            raise SkillError("skill", "must be a JSON object")
        unknown = set(d) - {"id", "name", "robot", "motion_id", "interaction", "goal", "object",
                            "nominal", "reward_scale", "created_at", "updated_at"}
        if unknown:
            raise SkillError("skill", f"unknown field(s) {sorted(unknown)}")
        for key in ("name", "robot", "interaction"):
            if key not in d:
                raise SkillError(key, "is required")
        nominal = d.get("nominal")
        motion_id = d.get("motion_id")
        if motion_id is not None and (isinstance(motion_id, bool)
                                      or not isinstance(motion_id, int)):
            raise SkillError("motion_id", "must be an integer id")
        return cls(
            id=d.get("id"),
            name=d["name"],
            robot=d["robot"],
            motion_id=motion_id,
            interaction=InteractionWindow.from_dict(d["interaction"]),
            goal=GoalRegion.from_dict(d.get("goal")),
            object=SkillObject.from_dict(d.get("object")),
            nominal=None if nominal is None else NominalInteraction.from_dict(nominal),
            reward_scale=d.get("reward_scale", 1.0),
        )


# --- building a skill from its motion ----------------------------------------------------------


OBJECT_LINK = "object"  # the interaction "link" of a skill whose target is on its object


def check_against(interaction: InteractionWindow, robot: Robot, motion: Motion,
                  obj: SkillObject | None = None) -> None:
    """Refuse a window outside the motion, a link the robot lacks (``object`` only with an
    object), or a motion of another robot."""
    if motion.robot != robot.name:
        raise SkillError("robot", f"the motion is for robot {motion.robot!r}, not {robot.name!r}")
    if interaction.link == OBJECT_LINK:
        if obj is None or obj.kind == "none":
            raise SkillError("interaction.link", "'object' targets the skill's object, and "
                             "this skill has none")
    elif interaction.link not in robot.interaction_links:
        have = ", ".join(sorted(robot.interaction_links)) or "none"
        raise SkillError("interaction.link",
                         f"robot {robot.name!r} has no link {interaction.link!r} (has: {have})")
    interaction.check_motion(motion.num_frames)


HAND_LINKS = ("left_hand", "right_hand")


def check_object(obj: SkillObject, robot: Robot, motion: Motion) -> None:
    """An object needs a robot with hands (the contact sensors and the interaction graph use
    them) and a reference: the motion's object channel or a placement."""
    if obj.kind == "none":
        return
    missing = [h for h in HAND_LINKS if h not in robot.interaction_links]
    if missing:
        raise SkillError("object", f"robot {robot.name!r} has no hand link(s) {missing}: "
                         "an object skill needs both hands")
    if not motion.has_object and obj.position is None:
        raise SkillError("object.position", "is required: the motion has no object channel, "
                         "so place the object (motion coordinates, at the contact frame)")


def object_trajectory(motion: Motion, obj: SkillObject
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pos [T,3], rotmat [T,3,3], lin_vel [T,3]) of the object in the reference: its channel,
    or the coach's placement held still."""
    from scipy.spatial.transform import Rotation

    T = motion.num_frames
    if motion.has_object:
        pos = np.asarray(motion.object_pos, dtype=np.float64)
        quat = (np.tile([1.0, 0, 0, 0], (T, 1)) if motion.object_quat is None
                else np.asarray(motion.object_quat, dtype=np.float64))
        vel = (np.gradient(pos, 1.0 / motion.fps, axis=0) if motion.object_lin_vel is None
               else np.asarray(motion.object_lin_vel, dtype=np.float64))
        return pos, Rotation.from_quat(quat[:, [1, 2, 3, 0]]).as_matrix(), vel
    pos = np.tile(np.asarray(obj.position, dtype=np.float64), (T, 1))
    return pos, np.tile(np.eye(3), (T, 1, 1)), np.zeros((T, 3))


def nominal_interaction(robot: Robot, motion: Motion, interaction: InteractionWindow,
                        obj: SkillObject | None = None) -> NominalInteraction:
    """Read the link's (or the object's) position, velocity direction and axis off the motion
    at t* (MuJoCo kinematics for a link)."""
    from skills.kinematics import link_trajectory  # robots engineer's module, MuJoCo based

    check_against(interaction, robot, motion, obj)
    if interaction.link == OBJECT_LINK:
        pos, rotmat, lin_vel = object_trajectory(motion, obj)
    else:
        pos, rotmat, lin_vel = link_trajectory(robot, motion, interaction.link)
    t = interaction.contact_frame
    v = np.asarray(lin_vel[t], dtype=np.float64)
    speed = float(np.linalg.norm(v))
    axis = np.asarray(rotmat[t][:, LINK_AXIS], dtype=np.float64)
    if speed >= MIN_SPEED:
        direction = v / speed
    else:
        # a link at rest (a grasp): the direction of travel across the window, else the axis
        first, last = interaction.window
        travel = np.asarray(pos[last] - pos[first], dtype=np.float64)
        dist = float(np.linalg.norm(travel))
        direction = travel / dist if dist >= 1e-4 else axis
    return NominalInteraction(position=np.asarray(pos[t], dtype=np.float64), direction=direction,
                              axis=axis, time_s=t / motion.fps, frame=t, speed=speed)


def build_skill(name: str, robot: Robot, motion: Motion, interaction: InteractionWindow | dict,
                goal: GoalRegion | dict | None = None, obj: SkillObject | dict | None = None,
                reward_scale: float = 1.0, motion_id: int | None = None,
                skill_id: int | None = None) -> Skill:
    """Validate a skill against its robot and motion and compute its nominal interaction."""
    if isinstance(interaction, dict):
        interaction = InteractionWindow.from_dict(interaction)
    if not isinstance(goal, GoalRegion):
        goal = GoalRegion.from_dict(goal)
    if not isinstance(obj, SkillObject):
        obj = SkillObject.from_dict(obj)
    check_object(obj, robot, motion)
    skill = Skill(name=name, robot=robot.name, interaction=interaction, goal=goal, object=obj,
                  motion_id=motion_id, reward_scale=reward_scale, id=skill_id)
    skill.nominal = nominal_interaction(robot, motion, interaction, obj)
    return skill
