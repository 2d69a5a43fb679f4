"""Reward terms: small pure functions on batched tensors (mjlab style), one value per env.

Imitation terms are exp(-mean squared error / std^2) so that a zero error gives exactly 1.
Target terms use the same form and are multiplied by the in-window mask, so they are exactly 0
outside the interaction window. Penalties are non-negative magnitudes; their weights are negative.
"""

from __future__ import annotations

import torch

from skills.env.math import angle_between, mat_angle


def kernel(err: torch.Tensor, std: float) -> torch.Tensor:
    """exp(-err / std^2)."""
    return torch.exp(-err / std**2)


def stacked_kernel(err: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
    """exp(-err / var) for several terms at once: err [terms, N], var [terms, 1] (= std^2)."""
    return torch.exp(-err / var)


def sq_error(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Squared distance along the last dim (anchor position error)."""
    return torch.sum((a - b) ** 2, dim=-1)


def mean_sq_error(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """[..., B, 3] vectors: squared distance averaged over the bodies (positions, velocities)."""
    return torch.sum((a - b) ** 2, dim=-1).mean(dim=-1)


def ori_error(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Squared rotation angle between rotation matrices [..., 3, 3]."""
    return mat_angle(a, b) ** 2


def anchor_pos(robot_anchor_pos: torch.Tensor, ref_anchor_pos: torch.Tensor,
               std: float) -> torch.Tensor:
    return kernel(sq_error(robot_anchor_pos, ref_anchor_pos), std)


def anchor_ori(robot_anchor_rot: torch.Tensor, ref_anchor_rot: torch.Tensor,
               std: float) -> torch.Tensor:
    """Rotation matrices [N,3,3]."""
    return kernel(ori_error(robot_anchor_rot, ref_anchor_rot), std)


def body_pos(robot_body_pos: torch.Tensor, ref_body_pos: torch.Tensor, std: float) -> torch.Tensor:
    """[N,B,3] positions (the reference already re-expressed around the robot's anchor)."""
    return kernel(mean_sq_error(robot_body_pos, ref_body_pos), std)


def body_ori(robot_body_rot: torch.Tensor, ref_body_rot: torch.Tensor,
             std: float) -> torch.Tensor:
    """Rotation matrices [N,B,3,3]."""
    return kernel(ori_error(robot_body_rot, ref_body_rot).mean(dim=-1), std)


def body_vel(robot_vel: torch.Tensor, ref_vel: torch.Tensor, std: float) -> torch.Tensor:
    """Linear or angular body velocities [N,B,3]."""
    return kernel(mean_sq_error(robot_vel, ref_vel), std)


def action_rate(action: torch.Tensor, prev_action: torch.Tensor) -> torch.Tensor:
    return torch.sum((action - prev_action) ** 2, dim=-1)


def joint_limits(joint_pos: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor) -> torch.Tensor:
    """Sum of how far the joints are past their soft limits (rad)."""
    below = (lower - joint_pos).clamp(min=0.0)
    above = (joint_pos - upper).clamp(min=0.0)
    return torch.sum(below + above, dim=-1)


def self_collision(num_contacts: torch.Tensor) -> torch.Tensor:
    """1 where the robot touches itself (MuJoCo contact sensor count > 0)."""
    return (num_contacts > 0.5).float()


def target_pos(link_pos: torch.Tensor, target: torch.Tensor, in_window: torch.Tensor,
               std: float) -> torch.Tensor:
    err = torch.sum((link_pos - target) ** 2, dim=-1)
    return torch.exp(-err / std**2) * in_window.float()


def segment_distance(a: torch.Tensor, b: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """Distance from points p to the segments a->b [N,3] (a link's path over one step)."""
    ab = b - a
    t = (torch.sum((p - a) * ab, dim=-1) / torch.sum(ab * ab, dim=-1).clamp(min=1e-12))
    closest = a + t.clamp(0.0, 1.0)[:, None] * ab
    return torch.sqrt(torch.sum((p - closest) ** 2, dim=-1))


def target_pos_from_distance(dist: torch.Tensor, in_window: torch.Tensor,
                             std: float) -> torch.Tensor:
    """exp(-d^2 / std^2) inside the window, d the link-target distance (e.g. over a step)."""
    return torch.exp(-(dist**2) / std**2) * in_window.float()


def closest_approach_gain(best_before: torch.Tensor, dist: torch.Tensor,
                          in_window: torch.Tensor, var: float | torch.Tensor
                          ) -> tuple[torch.Tensor, torch.Tensor]:
    """K(best after) - K(best before), K(d) = exp(-d^2 / var) (``var`` = std^2, a float or a
    [terms, 1] tensor for several widths at once), the best being the closest approach of the
    link to the target so far inside the window (inf before it). Returns (gain, best after).

    Summed over a window this telescopes to K(closest approach): the target is paid once, for
    the best moment, as the success rule judges it. A per-frame kernel instead also pays for
    staying near the target at the window's other frames, which bends a fast swing (the
    TaskNPoint ablation: spreading the target reward over more frames degrades targeting).
    """
    best = torch.where(in_window, torch.minimum(best_before, dist), best_before)
    gain = torch.exp(-(best**2) / var) - torch.exp(-(best_before**2) / var)
    return gain, best


def target_direction(link_vel: torch.Tensor, target_dir: torch.Tensor, in_window: torch.Tensor,
                     std: float) -> torch.Tensor:
    """Alignment of the link's velocity direction with the target direction."""
    ang = angle_between(link_vel, target_dir)
    return torch.exp(-(ang**2) / std**2) * in_window.float()


def target_axis(link_axis: torch.Tensor, target_axis: torch.Tensor, in_window: torch.Tensor,
                std: float) -> torch.Tensor:
    ang = angle_between(link_axis, target_axis)
    return torch.exp(-(ang**2) / std**2) * in_window.float()
