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
