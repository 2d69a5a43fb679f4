"""Motion outcomes: what is recorded for each motion when it ends (completed, fell or timed
out), as pure functions of the step context, declared in ``EnvConfig.outcomes``. Success rules
are outcomes of kind "bool"; ``TaskEnv.pop_completed`` returns them by name."""

from __future__ import annotations

import torch

from skills.env.terms import Context, term


@term
def target_error(ctx: Context) -> torch.Tensor:
    """The window's closest approach of the link to the target (m; inf if never inside)."""
    return ctx["best"]


@term
def dist_at_contact_time(ctx: Context) -> torch.Tensor:
    """The link-target distance at the (jittered) contact time (nan before it)."""
    return ctx["contact_dist"]


@term
def fallen(ctx: Context) -> torch.Tensor:
    return ctx["bad"]


@term
def point_target(ctx: Context, tol: float) -> torch.Tensor:
    """TaskNPoint's success: the link came within ``tol`` m of the target inside the window
    and the robot did not fall."""
    return (ctx["best"] < tol) & ~ctx["bad"]


@term
def target(ctx: Context) -> torch.Tensor:
    """The target (world) of the motion."""
    return ctx["target_pos"]


@term
def decided(ctx: Context) -> torch.Tensor:
    """The motion started before its window and fell or got past the window (an RSI start
    after the window, or a time-out inside it, decides nothing)."""
    return (ctx["t_start"] <= ctx["win_lo"]) & (ctx["bad"] | (ctx["t"] >= ctx["win_hi"]))


# --- object success rules (SkillMimic, section 3.4); TaskEnv declares them with an object ----


@term
def pickup(ctx: Context, height: float) -> torch.Tensor:
    """The object is above ``height`` m when the motion ends, the robot standing."""
    return (ctx["object_pos"][:, 2] > height) & ~ctx["bad"]


@term
def layup(ctx: Context, tol: float, root_height: float) -> torch.Tensor:
    """The object's highest point in the motion within ``tol`` m of the reference's apex,
    the root above ``root_height``."""
    apex = torch.abs(ctx["obj_max_z"] - ctx["ref_object_apex"]) < tol
    return apex & (ctx["anchor_pos"][:, 2] > root_height) & ~ctx["bad"]


@term
def dribble(ctx: Context) -> torch.Tensor:
    """The share of the motion's frames that were valid dribble frames
    (``skills.env.objects.accumulate``)."""
    steps = (ctx["step_idx"] - ctx["motion_start"]).clamp(min=1).to(torch.float32)
    return (ctx["obj_valid_steps"] / steps).clamp(max=1.0)


@term
def placed(ctx: Context, tol: float) -> torch.Tensor:
    """The object ends within ``tol`` m of the reference's end position."""
    err = torch.sqrt(torch.sum((ctx["object_pos"] - ctx["ref_object_end"]) ** 2, dim=-1))
    return (err < tol) & ~ctx["bad"]


@term
def object_error(ctx: Context) -> torch.Tensor:
    """The object's distance from its reference when the motion ends (m)."""
    return torch.sqrt(torch.sum((ctx["object_pos"] - ctx["ref_object_pos"]) ** 2, dim=-1))


@term
def object_max_height(ctx: Context) -> torch.Tensor:
    """The object's highest point during the motion (m)."""
    return ctx["obj_max_z"]
