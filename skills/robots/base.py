"""The Robot: an MJCF model plus the profile the studio needs to imitate and interact with it."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class RobotError(ValueError):
    """A robot is unknown, unavailable, or its profile does not match its model."""


@dataclass
class Robot:
    """A simulated robot. ``mjcf_xml`` is the full model text (floating base, actuators)."""

    name: str
    mjcf_xml: str
    joint_names: list[str]  # actuated hinge joints, in qpos order (after the free joint)
    body_names: list[str]  # bodies tracked for imitation (first is the anchor's parent chain root)
    anchor_body: str  # pelvis/torso: the frame observations are expressed in
    root_body: str  # the body that carries the free joint
    interaction_links: dict[str, str]  # link name (e.g. "right_hand") -> site name in the MJCF
    default_joint_pos: np.ndarray  # [J]
    kp: np.ndarray  # [J] N m / rad
    kd: np.ndarray  # [J] N m s / rad
    effort_limit: np.ndarray  # [J]
    action_scale: np.ndarray  # [J] rad per unit action (mjlab: 0.25 * effort / kp)
    default_root_height: float
    foot_sites: list[str] = field(default_factory=list)  # sites under the soles (floor contact)
    keypoint_map: dict[str, str] = field(default_factory=dict)  # keypoint name -> body or site
    height: float = 1.75  # standing height, for scaling humans onto the robot
    description: str = ""

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)
