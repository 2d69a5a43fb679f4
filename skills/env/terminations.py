"""Termination terms (BeyondMimic's early terminations): pure functions of the step context
returning a bool per env, declared in ``EnvConfig.terminations.terms``. Any true term ends the
episode as a fall."""

from __future__ import annotations

import torch

from skills.env.terms import Context, term


@term
def end_effector_height(ctx: Context, threshold: float, follow_target: bool = False
                        ) -> torch.Tensor:
    """A foot or interaction-link body more than ``threshold`` m off the reference height.

    With ``follow_target`` the skill's own link is measured against the reference height
    plus the target's height offset, weighted as the target lead is (the context's
    ``aim_weight``, over ``EnvConfig.target_feedforward_ramp_s``): a hand
    sent to a target 0.3 m above the demonstrated contact is aiming, not falling. Configs of
    code before the parameter load without it."""
    ee = ctx["ee_body"]
    if not ee.numel():
        return torch.zeros_like(ctx["in_window"])
    ref_z = ctx["rel_ref_body_pos"][:, ee, 2]
    if follow_target:
        lift = (ctx["aim_weight"] * ctx["target_offset"][:, 2])[:, None]
        ref_z = ref_z + lift * ctx["link_ee"][ctx["skill"]]
    dz = torch.abs(ctx["body_pos"][:, ee, 2] - ref_z)
    return torch.any(dz > threshold, dim=-1)


@term
def anchor_height(ctx: Context, threshold: float) -> torch.Tensor:
    return torch.abs(ctx["anchor_pos"][:, 2] - ctx["ref_anchor_pos"][:, 2]) > threshold


@term
def anchor_ori(ctx: Context, threshold: float) -> torch.Tensor:
    """The anchor's tilt off the reference's: projected gravity z (= -R[2, 2]) differs by
    more than ``threshold``."""
    return torch.abs(ctx["anchor_rot"][:, 2, 2] - ctx["ref_anchor_rot"][:, 2, 2]) > threshold
