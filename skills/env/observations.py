"""Observation terms: pure functions of the observation context (``docs/environment.md``)
returning [N, d], declared per group (actor, critic) in ``EnvConfig.observations``. A group is
its terms concatenated in declaration order; the layout stored in checkpoints (names and
sizes) is derived from the declaration."""

from __future__ import annotations

import torch

from skills.env.math import mat_6d, mm, yaw_mat
from skills.env.terms import Context, term


def in_anchor_frame(ctx: Context, v: torch.Tensor) -> torch.Tensor:
    """World vectors [N, 3] or [N, B, 3] in the robot anchor's frame (v @ R = R^T v)."""
    if v.dim() == 2:
        return mm(v[:, None, :], ctx["anchor_rot"])[:, 0]
    return mm(v, ctx["anchor_rot"])


@term
def joint_pos_rel(ctx: Context) -> torch.Tensor:
    """Joint angles as the encoders read them (with their bias), less the default pose."""
    return ctx["joint_pos"] + ctx["encoder_bias"] - ctx["default_joint_pos"]


@term
def joint_vel(ctx: Context) -> torch.Tensor:
    return ctx["joint_vel"]


@term
def base_ang_vel(ctx: Context) -> torch.Tensor:
    return in_anchor_frame(ctx, ctx["anchor_ang_vel"])


@term
def base_lin_vel(ctx: Context) -> torch.Tensor:
    return in_anchor_frame(ctx, ctx["anchor_lin_vel"])


@term
def projected_gravity(ctx: Context) -> torch.Tensor:
    """R^T (0, 0, -1)."""
    return -ctx["anchor_rot"][:, 2, :]


@term
def last_action(ctx: Context) -> torch.Tensor:
    return ctx["action"]


@term
def ref_joint_pos_next(ctx: Context) -> torch.Tensor:
    return ctx["ref_joint_pos_next"]


@term
def ref_joint_vel_next(ctx: Context) -> torch.Tensor:
    return ctx["ref_joint_vel_next"]


@term
def ref_anchor_pos_rel(ctx: Context) -> torch.Tensor:
    return in_anchor_frame(ctx, ctx["ref_anchor_pos"] - ctx["anchor_pos"])


@term
def ref_anchor_ori_6d(ctx: Context) -> torch.Tensor:
    return mat_6d(mm(ctx["anchor_rot"].transpose(1, 2), ctx["ref_anchor_rot"]))


@term
def skill_onehot(ctx: Context) -> torch.Tensor:
    return ctx["skill_onehot"]


@term
def target_pos_anchor(ctx: Context) -> torch.Tensor:
    return in_anchor_frame(ctx, ctx["target_pos"] - ctx["anchor_pos"])


@term
def target_dir_anchor(ctx: Context) -> torch.Tensor:
    return in_anchor_frame(ctx, ctx["target_dir"])


@term
def target_axis_anchor(ctx: Context) -> torch.Tensor:
    return in_anchor_frame(ctx, ctx["target_axis"])


@term
def target_offset(ctx: Context) -> torch.Tensor:
    """The target less the skill's nominal contact (motion coordinates)."""
    return ctx["target_offset"]


@term
def time_to_contact(ctx: Context) -> torch.Tensor:
    return ctx["time_to_contact"][:, None]


@term
def in_window(ctx: Context) -> torch.Tensor:
    return ctx["in_window"].float()[:, None]


@term
def body_pos_anchor(ctx: Context) -> torch.Tensor:
    """Tracked bodies relative to the anchor, in its frame, flattened."""
    rel = in_anchor_frame(ctx, ctx["body_pos"] - ctx["anchor_pos"][:, None, :])
    return rel.reshape(rel.shape[0], -1)


@term
def body_ori_6d(ctx: Context) -> torch.Tensor:
    r = mm(ctx["anchor_rot"].transpose(1, 2)[:, None], ctx["body_rot"])
    return mat_6d(r).reshape(r.shape[0], -1)


# --- the object (SkillMimic's object observation, in the anchor's heading frame) -------------


def heading_state(ctx: Context, pos: torch.Tensor, rot: torch.Tensor, lin: torch.Tensor,
                  ang: torch.Tensor) -> torch.Tensor:
    """A body's position (from the anchor), 6D rotation, linear and angular velocity in the
    anchor's heading (yaw-only) frame: [N, 15]."""
    h = yaw_mat(ctx["anchor_rot"])
    vec = mm(torch.stack((pos - ctx["anchor_pos"], lin, ang), dim=1), h)  # rows: R_h^T v
    return torch.cat((vec[:, 0], mat_6d(mm(h.transpose(1, 2), rot)), vec[:, 1], vec[:, 2]),
                     dim=-1)


@term
def object_state(ctx: Context) -> torch.Tensor:
    return heading_state(ctx, ctx["object_pos"], ctx["object_rot"], ctx["object_lin_vel"],
                         ctx["object_ang_vel"])


@term
def ref_object_state(ctx: Context) -> torch.Tensor:
    """The reference object now (the critic's privileged view of where it should be)."""
    return heading_state(ctx, ctx["ref_object_pos"], ctx["ref_object_rot"],
                         ctx["ref_object_lin_vel"], ctx["ref_object_ang_vel"])


@term
def hand_contacts(ctx: Context) -> torch.Tensor:
    """Each hand touching the object (left, right)."""
    return ctx["hand_contact"].float()
