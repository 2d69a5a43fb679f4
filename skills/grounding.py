"""Standing a recorded robot motion on the floor: the root height made consistent with the feet.

A robot's own recording (the G1 CSV layout) carries its state estimator's root height, which
drifts by centimetres: the shared G1 throw has its soles 1.6 cm inside the floor on some
frames and 2.6 cm above it on others. Trained from such a reference, a floating-base robot
starts episodes with its feet inside the floor (the contact solver kicks them out) or in the
air, and the plausibility check reads a standing robot as held up. Here each frame whose
lowest sole is within ``contact_gap_m`` of the floor (a foot on it) is moved vertically so that
the sole touches it; frames further off (a jump) keep their height relative to the frames
around them; the correction is smoothed so that the root does not jitter.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
from scipy.ndimage import gaussian_filter1d

from skills.kinematics import qpos_trajectory
from skills.retarget import floor_model, lowest_point, soles_by_site
from skills.robots.base import Robot

CONTACT_GAP_M = 0.03  # a lowest sole this close to the floor (either side) is on it
SMOOTH_S = 0.1  # the correction's Gaussian smoothing (sigma)


def sole_heights(robot: Robot, root_pos: np.ndarray, root_quat: np.ndarray,
                 joint_pos: np.ndarray) -> np.ndarray:
    """[T, F] the signed height of each foot site's sole above the floor per frame (MuJoCo;
    2 m for a foot without collision geoms)."""
    model = floor_model(robot)
    data = mujoco.MjData(model)
    soles = list(soles_by_site(model, robot).values())
    q = qpos_trajectory(robot, root_pos, root_quat, joint_pos)
    out = np.zeros((len(q), len(soles)))
    for t, qt in enumerate(q):
        data.qpos[:] = qt
        mujoco.mj_kinematics(model, data)
        out[t] = [lowest_point(model, data, g) for g in soles]
    return out


def lowest_sole(robot: Robot, root_pos: np.ndarray, root_quat: np.ndarray,
                joint_pos: np.ndarray) -> np.ndarray:
    """[T] the signed height of the lowest sole above the floor on each frame."""
    return sole_heights(robot, root_pos, root_quat, joint_pos).min(axis=1)


def ground_root(robot: Robot, root_pos: np.ndarray, root_quat: np.ndarray,
                joint_pos: np.ndarray, fps: float, contact_gap_m: float = CONTACT_GAP_M,
                smooth_s: float = SMOOTH_S) -> tuple[np.ndarray, dict[str, Any]]:
    """(root positions [T, 3] with the soles on the floor, a report of what moved).

    Without a frame near the floor (a motion recorded in the air) nothing moves.
    """
    root = np.array(root_pos, dtype=np.float64)
    low = lowest_sole(robot, root, np.asarray(root_quat, np.float64),
                      np.asarray(joint_pos, np.float64))
    on = np.abs(low) < contact_gap_m
    report = {"ground_contact_frames": int(on.sum()),
              "sole_penetration_before_mm": float(1000.0 * max(0.0, -low.min())),
              "sole_hover_before_mm": float(1000.0 * max(0.0, low[on].max())) if on.any()
              else 0.0}
    if not on.any():
        report.update(ground_offset_max_m=0.0, sole_penetration_after_mm=report[
            "sole_penetration_before_mm"])
        return root, report
    t = np.arange(len(low))
    offset = np.interp(t, t[on], -low[on])  # flight keeps its height over the frames around it
    if smooth_s > 0:
        offset = gaussian_filter1d(offset, smooth_s * fps, mode="nearest")
    offset = np.maximum(offset, -low)  # smoothing never pushes a sole into the floor
    root[:, 2] += offset
    after = low + offset
    report.update(ground_offset_max_m=float(np.abs(offset).max()),
                  sole_penetration_after_mm=float(1000.0 * max(0.0, -after.min())),
                  sole_hover_after_mm=float(1000.0 * max(0.0, after[on].max())))
    return root, report
