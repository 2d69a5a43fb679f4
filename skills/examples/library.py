"""The bundled example library: forehand and backhand racket strikes, a kick, a ball pickup
and a ball bounce-and-catch, keyframed by this project.

So that a new user can train and replay without uploading anything. All are authored as
joint-angle keys for the studio humanoid (x forward, y left, z up; hip/knee/ankle pitch positive
backwards/flexed/toes-down, shoulder pitch negative forwards, right-side roll negative outwards)
and turned into Motions by MuJoCo through ``skills.kinematics.motion_from_qpos``. The two ball
clips add a ball whose channels follow from the hands and from ballistics (``ball``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from skills.examples.ball import (
    BALL,
    GRAVITY,
    BallClip,
    Grip,
    ball_motion,
    fit_keys,
    held_centre,
)
from skills.examples.keyframes import Key, flat_feet, keyed_motion
from skills.motion import Motion
from skills.robots import get_robot
from skills.robots.base import Robot
from skills.skill import Skill, build_skill

FPS = 50.0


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

# --- backhand strike (humanoid_racket, racket_sweet_spot) -------------------------------------

# one-handed: the torso turns left and the racket is taken back across the body, the left hand
# at its throat; it swings out and up to meet the ball in front of the left hip, the mirror of
# the forehand's contact, and finishes high on the right
BACKHAND_CONTACT_S = 1.22
BACKHAND_KEYS = [
    Key(0.0),
    Key(0.4),
    Key(0.9, {"waist_yaw": 0.9, "waist_pitch": 0.1,
              "right_shoulder_pitch": -0.5, "right_shoulder_roll": 0.7,
              "right_shoulder_yaw": 0.5, "right_elbow": 0.9, "right_wrist_pitch": 0.0,
              "left_shoulder_pitch": -0.6, "left_shoulder_roll": 0.1, "left_elbow": 1.2}),
    Key(1.2, {"waist_yaw": 0.4, "waist_pitch": 0.1,
              "right_shoulder_pitch": -1.1, "right_shoulder_roll": 0.3,
              "right_shoulder_yaw": 0.2, "right_elbow": 0.2, "right_wrist_pitch": 0.0,
              "left_shoulder_pitch": -0.2, "left_shoulder_roll": 0.6, "left_elbow": 0.6}),
    # follow-through high on the right, the left arm opening behind
    Key(1.5, {"waist_yaw": -0.2, "waist_pitch": 0.05,
              "right_shoulder_pitch": -1.7, "right_shoulder_roll": -0.7,
              "right_shoulder_yaw": 0.0, "right_elbow": 0.3, "right_wrist_pitch": -0.2,
              "left_shoulder_pitch": 0.2, "left_shoulder_roll": 0.9, "left_elbow": 0.4}),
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


# --- ball pickup and bounce-and-catch (humanoid, both hands) ----------------------------------

def _arms(pitch: float, elbow: float, wrist: float) -> dict[str, float]:
    """Both arms alike in the sagittal plane (the shoulder roll closes the hands: ``ball``)."""
    return {f"{s}_{j}": v for s in ("left", "right")
            for j, v in (("shoulder_pitch", pitch), ("elbow", elbow), ("wrist_pitch", wrist))}


BALL_BASE: dict[str, float] = {**_legs(-0.1, 0.2)}
# standing with the ball in front of the lower chest, elbows bent, palms on its sides
CHEST = {**_legs(-0.1, 0.2), "waist_pitch": -0.05, **_arms(-0.25, 1.2, -0.4)}
# deep squat, pelvis and trunk leaning forwards (centre of mass over the feet), arms straight
# down to a ball on the floor in front of the toes
GRASP = {**_legs(-1.9, 1.9), "waist_pitch": 0.74, **_arms(-1.47, 0.22, 0.32)}
GRASP_PITCH = 0.47
PICKUP_GRASP_S = 1.7
PICKUP_KEYS = [
    Key(0.0),
    Key(0.3),
    # bending down, hands forwards and open above the ball
    Key(1.0, {**_legs(-1.3, 1.4), "waist_pitch": 0.5, **_arms(-1.3, 0.4, 0.2)}, root_pitch=0.3),
    Key(1.45, GRASP, root_pitch=GRASP_PITCH),  # palms either side of the ball, open
    Key(PICKUP_GRASP_S, GRASP, root_pitch=GRASP_PITCH),  # closed on it
    # standing up with the ball, bringing it to the chest
    Key(2.15, {**_legs(-1.0, 1.2), "waist_pitch": 0.4, **_arms(-1.0, 0.9, 0.0)},
        root_pitch=0.25),
    Key(2.7, CHEST),
    Key(3.3, CHEST),
]
# holding, the palms press this far into the ball, as hands do: the tracking servos then
# push on it and friction carries it. A hold at gap 0 has no normal force, and at -8 mm the
# compliant wrists leave ~6 N per palm: the ball slips out of a robot that tracks the
# reference exactly (it tops out at 0.6 m); at -25 mm the same tracking lifts it above 1 m
SQUEEZE = -0.025
SQUEEZE_S = 0.1  # from touching to the full squeeze (and back before a release)
PICKUP_GRIP = [Grip(0.0, None), Grip(0.3, None), Grip(1.0, 0.08), Grip(1.45, 0.04),
               Grip(PICKUP_GRASP_S, 0.0), Grip(PICKUP_GRASP_S + SQUEEZE_S, SQUEEZE),
               Grip(3.3, SQUEEZE)]


# both clips hold the ball at the chest at the height whose drop rebounds to its apex
# ``FLIGHT_S`` after the release: the bounce-and-catch drops it from there
RELEASE_S = 0.6
FLIGHT_S = 0.82  # release to catch: fall and rebound at restitution e take (1 + e) sqrt(2h/g)
CATCH_S = RELEASE_S + FLIGHT_S


def _drop(clip: BallClip) -> float:
    """How far the ball's centre falls to the floor for its bounce to peak ``FLIGHT_S`` after
    the release: the height of the chest hold above z = radius."""
    return 0.5 * GRAVITY * (FLIGHT_S / (1.0 + clip.restitution)) ** 2


def pickup_clip(robot: Robot) -> BallClip:
    """The pickup, its grasp pose fitted so that the hands close on a ball resting on the
    floor, its chest pose so that it ends at the chest height of the bounce-and-catch."""
    clip = BallClip(base=BALL_BASE, keys=PICKUP_KEYS, grip=PICKUP_GRIP,
                    holds=[(PICKUP_GRASP_S, PICKUP_KEYS[-1].time_s)])
    clip = fit_keys(robot, clip, [3, 4], ["shoulder_pitch"], PICKUP_GRASP_S, {2: clip.radius})
    return fit_keys(robot, clip, [6, 7], ["shoulder_pitch"], PICKUP_KEYS[-1].time_s,
                    {2: clip.radius + _drop(clip)})


# drop from the chest, one bounce, catch at the top of the rebound, back to the chest
# squatting a little and leaning, hands lower in front of the body
CATCH = {**_legs(-0.9, 1.0), "waist_pitch": 0.3, **_arms(-0.9, 0.3, 0.2)}
CATCH_PITCH = 0.3
BOUNCE_KEYS = [
    Key(0.0, CHEST),
    Key(RELEASE_S, CHEST),
    Key(1.0, {**_legs(-0.5, 0.6), "waist_pitch": 0.15, **_arms(-0.6, 0.8, -0.1)},
        root_pitch=0.15),
    Key(CATCH_S - 0.16, CATCH, root_pitch=CATCH_PITCH),  # waiting, palms open
    Key(CATCH_S, CATCH, root_pitch=CATCH_PITCH),  # closed on the ball at its apex
    Key(1.9, {**_legs(-0.5, 0.6), "waist_pitch": 0.15, **_arms(-0.6, 1.0, -0.2)},
        root_pitch=0.15),
    Key(2.35, CHEST),
    Key(2.9, CHEST),
]
# (the palms touch the ball without the pickup's squeeze: opening a squeeze before the release
# moves the hands' midpoint, which throws the ball off the catch)
BOUNCE_GRIP = [Grip(0.0, 0.0), Grip(RELEASE_S, 0.0), Grip(RELEASE_S + 0.12, 0.06),
               Grip(CATCH_S - 0.12, 0.05), Grip(CATCH_S, 0.0), Grip(2.9, 0.0)]


def bounce_catch_clip(robot: Robot) -> BallClip:
    """The bounce-and-catch: the chest pose fitted to the drop height whose bounce peaks
    ``FLIGHT_S`` after the release, the catch pose to that peak."""
    clip = BallClip(base=BALL_BASE, keys=BOUNCE_KEYS, grip=BOUNCE_GRIP,
                    holds=[(0.0, RELEASE_S), (CATCH_S, BOUNCE_KEYS[-1].time_s)])
    r, e, drop = clip.radius, clip.restitution, _drop(clip)
    clip = fit_keys(robot, clip, [0, 1, 6, 7], ["shoulder_pitch"], RELEASE_S, {2: r + drop})
    release = held_centre(robot, clip, RELEASE_S)
    return fit_keys(robot, clip, [3, 4], ["shoulder_pitch", "elbow"], CATCH_S,
                    {0: float(release[0]), 2: r + e**2 * drop})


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
    obj: dict[str, Any] | None = None  # the skill's object (``SkillObject`` layout)
    ball: Callable[[Robot], BallClip] | None = None  # a ball clip: its keys fitted to the ball

    def motion(self) -> Motion:
        robot = get_robot(self.robot)
        meta = {"source": "skills.examples", "example": self.name,
                "description": self.description}
        if self.ball is not None:
            return ball_motion(robot, self.ball(robot), FPS, meta)
        return keyed_motion(robot, self.base, self.keys, FPS, meta=meta, feet=flat_feet)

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
                           goal=self.goal, obj=self.obj, motion_id=motion_id)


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
    Example(
        name="example-ball-pickup", robot="humanoid", link="right_hand",
        base=BALL_BASE, keys=PICKUP_KEYS, contact_s=PICKUP_GRASP_S, half_window=5,
        goal={"offset_std": [0.05, 0.05, 0.01], "cone_deg": 15.0, "time_jitter_s": 0.05},
        obj={**BALL, "success": "pickup"}, ball=pickup_clip,
        description="keyframed two-hand ball pickup: squat, grasp the ball on the floor, "
                    "stand up holding it at the chest",
    ),
    Example(
        name="example-ball-bounce-catch", robot="humanoid", link="right_hand",
        base=BALL_BASE, keys=BOUNCE_KEYS, contact_s=CATCH_S, half_window=5,
        goal={"offset_std": [0.04, 0.04, 0.04], "cone_deg": 15.0, "time_jitter_s": 0.04},
        obj={**BALL, "success": "none"}, ball=bounce_catch_clip,
        description="keyframed two-hand bounce and catch: drop the ball from the chest, "
                    "catch it at the top of its bounce, back to the chest",
    ),
    Example(
        name="example-backhand", robot="humanoid_racket", link="racket_sweet_spot",
        base=STRIKE_BASE, keys=BACKHAND_KEYS, contact_s=BACKHAND_CONTACT_S, half_window=2,
        goal={"offset_std": [0.08, 0.08, 0.06], "cone_deg": 10.0, "time_jitter_s": 0.04},
        description="keyframed one-handed backhand: turn, racket back across the body, "
                    "contact in front of the left hip, follow-through high",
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

