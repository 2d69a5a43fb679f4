"""The bundled example library: a forehand racket strike and a kick, keyframed by this project.

So that a new user can train and replay without uploading anything. Both are authored as
joint-angle keys for the studio humanoid (x forward, y left, z up; hip/knee/ankle pitch positive
backwards/flexed/toes-down, shoulder pitch negative forwards, right-side roll negative outwards)
and turned into Motions by MuJoCo through ``skills.kinematics.motion_from_qpos``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from skills.examples.keyframes import Key, keyed_motion
from skills.motion import Motion
from skills.robots import get_robot
from skills.skill import Skill, build_skill

FPS = 50.0


def flat_feet(names: list[str], q: np.ndarray, stance: list[str]) -> np.ndarray:
    """Keep each planted foot level: ankle pitch = -(hip + knee), ankle roll = -hip roll.

    Exact with the pelvis upright and no hip yaw up to the pitch/roll commutator (~ pitch x roll,
    under 3 mm at the heel for these clips).
    """
    q = q.copy()
    col = {n: i for i, n in enumerate(names)}
    for side in ("left", "right"):
        planted = np.array([s in (side, "both") for s in stance])
        hip, knee = q[:, col[f"{side}_hip_pitch"]], q[:, col[f"{side}_knee"]]
        q[planted, col[f"{side}_ankle_pitch"]] = -(hip + knee)[planted]
        q[planted, col[f"{side}_ankle_roll"]] = -q[planted, col[f"{side}_hip_roll"]]
    return q


def _legs(hip: float, knee: float, side: str = "both") -> dict[str, float]:
    """Sagittal leg pose with the foot flat (ankle = -(hip + knee))."""
    sides = ("left", "right") if side == "both" else (side,)
    out: dict[str, float] = {}
    for s in sides:
        out[f"{s}_hip_pitch"] = hip
        out[f"{s}_knee"] = knee
        out[f"{s}_ankle_pitch"] = -(hip + knee)
    return out


# --- forehand strike (humanoid_racket, racket_sweet_spot) --------------------------------------

STRIKE_BASE: dict[str, float] = {
    **_legs(-0.25, 0.5),
    "left_shoulder_pitch": -0.3, "left_shoulder_roll": 0.3, "left_elbow": 0.9,
    "right_shoulder_pitch": -0.4, "right_shoulder_roll": -0.35, "right_elbow": 0.7,
}
STRIKE_CONTACT_S = 1.26
STRIKE_KEYS = [
    Key(0.0),
    Key(0.4),
    # unit turn and backswing: torso turns right, racket taken back and up
    Key(0.9, {"waist_yaw": -0.75, "waist_pitch": 0.1,
              "right_shoulder_pitch": 0.35, "right_shoulder_roll": -1.0,
              "right_shoulder_yaw": 0.3, "right_elbow": 0.5, "right_wrist_pitch": -0.3,
              "left_shoulder_pitch": -1.0, "left_shoulder_roll": 0.4, "left_elbow": 0.5}),
    # contact in front of the right hip, racket moving forwards
    Key(1.2, {"waist_yaw": 0.15, "waist_pitch": 0.15,
                           "right_shoulder_pitch": -0.55, "right_shoulder_roll": -1.0,
                           "right_shoulder_yaw": 0.0, "right_elbow": 0.35,
                           "right_wrist_pitch": 0.0,
                           "left_shoulder_pitch": -0.4, "left_shoulder_roll": 0.5,
                           "left_elbow": 1.0}),
    # follow-through across the body
    Key(1.5, {"waist_yaw": 0.7, "waist_pitch": 0.1,
              "right_shoulder_pitch": -1.5, "right_shoulder_roll": -0.5,
              "right_shoulder_yaw": -0.4, "right_elbow": 1.3, "right_wrist_pitch": 0.3,
              "left_shoulder_pitch": -0.2, "left_shoulder_roll": 0.3, "left_elbow": 1.2}),
    Key(2.1),
    Key(2.4),
]

# --- kick (humanoid, right_foot) ---------------------------------------------------------------

SHIFT = 0.12  # rad of hip roll that puts the pelvis over the left foot
KICK_BASE: dict[str, float] = {
    **_legs(-0.1, 0.2),
    "left_shoulder_roll": 0.25, "right_shoulder_roll": -0.25,
    "left_elbow": 0.4, "right_elbow": 0.4,
}


def _shift(amount: float) -> dict[str, float]:
    """Lateral weight shift to the left: both hips roll, both ankles roll back (feet flat)."""
    return {"left_hip_roll": -amount, "right_hip_roll": -amount,
            "left_ankle_roll": amount, "right_ankle_roll": amount}


KICK_CONTACT_S = 1.5
_STANCE_LEFT = {**_shift(SHIFT), **_legs(-0.05, 0.1, "left"), "waist_roll": 0.06,
                "waist_pitch": 0.08, "left_shoulder_roll": 0.7, "left_elbow": 0.5}
KICK_KEYS = [
    Key(0.0),
    Key(0.3),
    # weight over the left foot; the right foot lifts from here on
    Key(0.8, {**_shift(SHIFT), **_legs(-0.05, 0.1), "waist_roll": 0.06, "waist_pitch": 0.05,
              "left_shoulder_roll": 0.6}, stance="left"),
    # draw the kicking leg back
    Key(1.0, {**_STANCE_LEFT, "right_hip_pitch": -0.4, "right_knee": 1.0,
              "right_ankle_pitch": -0.4}, stance="left"),
    Key(1.3, {**_STANCE_LEFT, "right_hip_pitch": 0.35, "right_knee": 1.5,
              "right_ankle_pitch": 0.4, "right_shoulder_pitch": -0.5,
              "left_shoulder_pitch": 0.3}, stance="left"),
    # swing through: the foot meets the ball in front of the stance foot, moving forwards
    Key(KICK_CONTACT_S, {**_STANCE_LEFT, "right_hip_pitch": -0.5, "right_knee": 0.9,
                         "right_ankle_pitch": -0.3, "right_shoulder_pitch": 0.3,
                         "left_shoulder_pitch": -0.4}, stance="left"),
    Key(1.65, {**_STANCE_LEFT, "right_hip_pitch": -1.0, "right_knee": 0.6,
               "right_ankle_pitch": 0.0, "right_shoulder_pitch": 0.4,
               "left_shoulder_pitch": -0.5}, stance="left"),
    # bring the foot back down beside the left one, then the weight back to the middle
    Key(2.05, {**_STANCE_LEFT, "right_hip_pitch": -0.35, "right_knee": 0.65,
               "right_ankle_pitch": -0.3}, stance="left"),
    Key(2.35, {**_shift(SHIFT), **_legs(-0.05, 0.1), "waist_roll": 0.06, "waist_pitch": 0.05,
               "left_shoulder_roll": 0.6}),
    Key(2.8),
    Key(3.1),
]


@dataclass
class Example:
    """One bundled skill: how to build its motion and the skill fields around it."""

    name: str
    robot: str
    link: str
    base: dict[str, float]
    keys: list[Key]
    contact_s: float
    half_window: int  # frames either side of the contact frame
    goal: dict[str, Any] = field(default_factory=dict)
    description: str = ""

    def motion(self) -> Motion:
        robot = get_robot(self.robot)
        return keyed_motion(robot, self.base, self.keys, FPS,
                            meta={"source": "skills.examples", "example": self.name,
                                  "description": self.description}, feet=flat_feet)

    @property
    def contact_frame(self) -> int:
        return int(round((self.contact_s - self.keys[0].time_s) * FPS))

    def interaction(self) -> dict[str, Any]:
        t = self.contact_frame
        return {"link": self.link, "contact_frame": t,
                "window": [t - self.half_window, t + self.half_window]}

    def skill(self, motion: Motion | None = None, motion_id: int | None = None) -> Skill:
        motion = motion if motion is not None else self.motion()
        return build_skill(self.name, get_robot(self.robot), motion, self.interaction(),
                           goal=self.goal, motion_id=motion_id)


EXAMPLES: list[Example] = [
    Example(
        name="example-forehand", robot="humanoid_racket", link="racket_sweet_spot",
        base=STRIKE_BASE, keys=STRIKE_KEYS, contact_s=STRIKE_CONTACT_S, half_window=2,
        goal={"offset_std": [0.08, 0.08, 0.06], "cone_deg": 10.0, "time_jitter_s": 0.04},
        description="keyframed forehand: unit turn, backswing, contact in front, follow-through",
    ),
    Example(
        name="example-kick", robot="humanoid", link="right_foot",
        base=KICK_BASE, keys=KICK_KEYS, contact_s=KICK_CONTACT_S, half_window=2,
        goal={"offset_std": [0.06, 0.06, 0.03], "cone_deg": 10.0, "time_jitter_s": 0.04},
        description="keyframed right-foot kick: weight shift, backswing, strike, return",
    ),
]


def get_example(name: str) -> Example:
    for ex in EXAMPLES:
        if ex.name == name:
            return ex
    raise KeyError(f"no example {name!r} (have: {[e.name for e in EXAMPLES]})")


def example_library() -> list[tuple[Example, Motion, Skill]]:
    """Every example with its motion and skill (nominal interaction computed)."""
    out = []
    for ex in EXAMPLES:
        motion = ex.motion()
        out.append((ex, motion, ex.skill(motion)))
    return out

