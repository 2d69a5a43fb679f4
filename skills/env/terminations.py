"""Termination terms (BeyondMimic's early terminations): pure functions of the step context
returning a bool per env, declared in ``EnvConfig.terminations.terms``. Any true term ends the
episode as a fall."""

from __future__ import annotations

import torch

from skills.env.terms import Context, term


@term
def end_effector_height(ctx: Context, threshold: float) -> torch.Tensor:
    """A foot or interaction-link body more than ``threshold`` m off the reference height."""
    ee = ctx["ee_body"]
    if not ee.numel():
        return torch.zeros_like(ctx["in_window"])
    dz = torch.abs(ctx["body_pos"][:, ee, 2] - ctx["rel_ref_body_pos"][:, ee, 2])
    return torch.any(dz > threshold, dim=-1)


@term
def anchor_height(ctx: Context, threshold: float) -> torch.Tensor:
    return torch.abs(ctx["anchor_pos"][:, 2] - ctx["ref_anchor_pos"][:, 2]) > threshold


@term
def anchor_ori(ctx: Context, threshold: float) -> torch.Tensor:
    """The anchor's tilt off the reference's: projected gravity z (= -R[2, 2]) differs by
    more than ``threshold``."""
    return torch.abs(ctx["anchor_rot"][:, 2, 2] - ctx["ref_anchor_rot"][:, 2, 2]) > threshold
