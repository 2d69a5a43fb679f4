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


@dataclass
class SkillObject:
    """The object a skill interacts with (used by object-interaction tasks; ``none`` otherwise)."""

    kind: str = "none"
    radius: float | None = None  # ball, m
    size: list[float] | None = None  # box full extents, m
    mass: float | None = None  # kg
    restitution: float | None = None  # 0..1

    def __post_init__(self) -> None:
        if self.kind not in OBJECT_KINDS:
            raise SkillError("object.kind", f"must be one of {list(OBJECT_KINDS)}, "
                             f"got {self.kind!r}")
        if self.kind == "none":
            self.radius = self.size = self.mass = self.restitution = None
            return
        self.mass = _bounded(self.mass, "object.mass", 1e-3, 100.0, default=0.5)
        self.restitution = _bounded(self.restitution, "object.restitution", 0.0, 1.0,
                                    default=0.5)
        if self.kind == "ball":
            self.size = None
            self.radius = _bounded(self.radius, "object.radius", 1e-3, 1.0, default=None)
        else:
            self.radius = None
            if self.size is None:
                raise SkillError("object.size", "is required for a box: [x, y, z] in metres")
            try:
                size = [float(s) for s in self.size]
            except (TypeError, ValueError) as exc:
                raise SkillError("object.size", "must be 3 numbers") from exc
            if len(size) != 3 or not all(math.isfinite(s) and 1e-3 <= s <= 2.0 for s in size):
                raise SkillError("object.size", "must be 3 numbers in [0.001, 2] m")
            self.size = size

    def to_dict(self) -> dict[str, Any]:
        if self.kind == "none":
            return {"kind": "none"}
        out: dict[str, Any] = {"kind": self.kind}
        if self.kind == "ball":
            out["radius"] = self.radius
        else:
            out["size"] = list(self.size or [])
        out["mass"] = self.mass
        out["restitution"] = self.restitution
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> SkillObject:
        if d is None:
            return cls()
        if not isinstance(d, dict):
            raise SkillError("object", "must be an object with a kind")
        unknown = set(d) - {"kind", "radius", "size", "mass", "restitution"}
        if unknown:
            raise SkillError("object", f"unknown field(s) {sorted(unknown)}")
        return cls(kind=d.get("kind", "none"), radius=d.get("radius"), size=d.get("size"),
                   mass=d.get("mass"), restitution=d.get("restitution"))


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


def check_against(interaction: InteractionWindow, robot: Robot, motion: Motion) -> None:
    """Refuse a window outside the motion, a link the robot lacks, or a motion of another robot."""
    if motion.robot != robot.name:
        raise SkillError("robot", f"the motion is for robot {motion.robot!r}, not {robot.name!r}")
    if interaction.link not in robot.interaction_links:
        have = ", ".join(sorted(robot.interaction_links)) or "none"
        raise SkillError("interaction.link",
                         f"robot {robot.name!r} has no link {interaction.link!r} (has: {have})")
    interaction.check_motion(motion.num_frames)


def nominal_interaction(robot: Robot, motion: Motion,
                        interaction: InteractionWindow) -> NominalInteraction:
    """Read the link's position, velocity direction and axis off the motion at t* (MuJoCo)."""
    from skills.kinematics import link_trajectory  # robots engineer's module, MuJoCo based

    check_against(interaction, robot, motion)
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
    skill = Skill(name=name, robot=robot.name, interaction=interaction, goal=goal, object=obj,
                  motion_id=motion_id, reward_scale=reward_scale, id=skill_id)
    skill.nominal = nominal_interaction(robot, motion, interaction)
    return skill
