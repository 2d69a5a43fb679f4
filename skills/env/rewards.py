"""Reward terms: small pure functions of the step context (``docs/environment.md``) returning
one value per env, declared with their weights in ``EnvConfig.rewards``.

Imitation terms are exp(-mean squared error / std^2), so a zero error gives exactly 1. Target
terms have the same form and are gated by the interaction window, so they are exactly 0
outside it. Penalties are non-negative magnitudes; their weights are negative.
"""

from __future__ import annotations

import torch

from skills.env.math import angle_between, mat_angle
from skills.env.terms import Context, term


def kernel(err: torch.Tensor, std: float) -> torch.Tensor:
    """exp(-err / std^2) (two kernels: a multiply by a constant, the exponential)."""
    return torch.exp(err * (-1.0 / std**2))


def sq_error(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Squared distance along the last dim."""
    return torch.sum((a - b) ** 2, dim=-1)


def mean_sq_error(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """[..., B, 3] vectors: squared distance averaged over the bodies."""
    return torch.sum((a - b) ** 2, dim=-1).mean(dim=-1)


def ori_error(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Squared rotation angle between rotation matrices [..., 3, 3]."""
    return mat_angle(a, b) ** 2


def segment_distance(a: torch.Tensor, b: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """Distance from points p to the segments a->b [N,3] (a link's path over one step)."""
    ab = b - a
    t = (torch.sum((p - a) * ab, dim=-1) / torch.sum(ab * ab, dim=-1).clamp(min=1e-12))
    closest = a + t.clamp(0.0, 1.0)[:, None] * ab
    return torch.sqrt(torch.sum((p - closest) ** 2, dim=-1))


def closest_approach(best_before: torch.Tensor, dist: torch.Tensor,
                     in_window: torch.Tensor) -> torch.Tensor:
    """The link's closest approach to the target so far inside the window (inf before it)."""
    return torch.where(in_window, torch.minimum(best_before, dist), best_before)


def closest_approach_gain(best_before: torch.Tensor, best: torch.Tensor,
                          std: float) -> torch.Tensor:
    """K(best) - K(best before), K(d) = exp(-d^2 / std^2), ``best`` being the closest approach
    after this step (``closest_approach``) and ``best_before`` the one before it.

    Summed over a window this telescopes to K(closest approach): the target is paid once, for
    the best moment, as the success rule judges it. A per-frame kernel instead also pays for
    staying near the target at the window's other frames, which bends a fast swing (the
    TaskNPoint ablation: spreading the target reward over more frames degrades targeting).
    """
    return kernel(best**2, std) - kernel(best_before**2, std)


# --- imitation (BeyondMimic) --------------------------------------------------------------------


@term
def anchor_pos(ctx: Context, std: float) -> torch.Tensor:
    """The anchor body's position against the (re-anchored) reference."""
    return kernel(sq_error(ctx["anchor_pos"], ctx["ref_anchor_pos"]), std)


@term
def anchor_ori(ctx: Context, std: float) -> torch.Tensor:
    return kernel(ori_error(ctx["anchor_rot"], ctx["ref_anchor_rot"]), std)


@term
def body_pos(ctx: Context, std: float) -> torch.Tensor:
    """Tracked bodies against the reference re-expressed around the robot's anchor (a drift
    the anchor terms already see is not punished twice)."""
    return kernel(mean_sq_error(ctx["body_pos"], ctx["rel_ref_body_pos"]), std)


@term
def body_ori(ctx: Context, std: float) -> torch.Tensor:
    return kernel(ori_error(ctx["body_rot"], ctx["rel_ref_body_rot"]).mean(dim=-1), std)


@term
def body_lin_vel(ctx: Context, std: float) -> torch.Tensor:
    return kernel(mean_sq_error(ctx["body_lin_vel"], ctx["ref_body_lin_vel"]), std)


@term
def body_ang_vel(ctx: Context, std: float) -> torch.Tensor:
    return kernel(mean_sq_error(ctx["body_ang_vel"], ctx["ref_body_ang_vel"]), std)


# --- regularisation ---------------------------------------------------------------------------


@term
def action_rate(ctx: Context) -> torch.Tensor:
    return torch.sum((ctx["action"] - ctx["prev_action"]) ** 2, dim=-1)


@term
def joint_limit(ctx: Context, soft: float) -> torch.Tensor:
    """How far the joints are past ``soft`` times their range (around its middle), summed
    (rad); unlimited joints never count."""
    excess = (torch.abs(ctx["joint_pos"] - ctx["joint_mid"]) - soft * ctx["joint_half"])
    return torch.sum(torch.where(ctx["joint_limited"], excess.clamp(min=0.0), 0.0), dim=-1)


@term
def self_collision(ctx: Context) -> torch.Tensor:
    """1 where the robot touches itself (MuJoCo contact sensor count > 0)."""
    return (ctx["self_contacts"] > 0.5).float()


# --- the target (TaskNPoint), inside the interaction window only ------------------------------


@term
def target_pos(ctx: Context, std: float) -> torch.Tensor:
    """The gain of the window's closest approach of the link to the target
    (``closest_approach_gain``), times the skill's reward scale."""
    return closest_approach_gain(ctx["min_dist"], ctx["best"], std) * ctx["reward_scale"]


@term
def target_pos_frame(ctx: Context, std: float) -> torch.Tensor:
    """The per-frame form of the target reward (the TaskNPoint paper's): exp(-d^2 / std^2) of
    the link's distance to the target over the last step (its segment, ``step_dist``) at
    every window frame, times the skill's reward scale. Paid at each in-window frame, so a
    wider window also pays for staying near the target (the window ablation's variable)."""
    return kernel(ctx["step_dist"] ** 2, std) * (ctx["reward_scale"]
                                                 * ctx["in_window"].float())


@term
def target_dir(ctx: Context, std: float) -> torch.Tensor:
    """Alignment of the link's velocity with the target direction, every window frame."""
    ang = angle_between(ctx["link_vel"], ctx["target_dir"])
    return kernel(ang**2, std) * (ctx["reward_scale"] * ctx["in_window"].float())


@term
def target_axis(ctx: Context, std: float) -> torch.Tensor:
    """Alignment of the link's axis (a racket face, a foot) with the target axis."""
    ang = angle_between(ctx["link_axis"], ctx["target_axis"])
    return kernel(ang**2, std) * (ctx["reward_scale"] * ctx["in_window"].float())


# --- the object, additively (imitation of the reference object and its contacts) ------------


@term
def object_pos(ctx: Context, std: float) -> torch.Tensor:
    """The object's position against the reference object's."""
    return kernel(sq_error(ctx["object_pos"], ctx["ref_object_pos"]), std)


@term
def object_contact(ctx: Context) -> torch.Tensor:
    """1 where the hands touch the object exactly when the reference's do (and the rest of
    the body does not touch it)."""
    return ((ctx["hands_object"] == ctx["ref_contact"]) & ~ctx["body_object"]).float()


# --- human-object interaction (SkillMimic): a product of exp(-lambda * error) factors ----------


def factor(err: torch.Tensor, lam: float) -> torch.Tensor:
    """exp(-lambda * err): 1 at zero error; lambda 0 switches the factor off."""
    return torch.exp(err * (-lam))


def hoi_body(ctx: Context, lambda_p: float, lambda_r: float, lambda_pv: float = 0.0,
             lambda_rv: float = 0.0) -> torch.Tensor:
    """r_b: body positions (world, mean over the tracked bodies), joint angles ("DOF
    rotations"), body velocities and joint velocities against the reference."""
    r = factor(mean_sq_error(ctx["body_pos"], ctx["ref_body_pos"]), lambda_p)
    r = r * factor(torch.mean((ctx["joint_pos"] - ctx["ref_joint_pos"]) ** 2, dim=-1), lambda_r)
    if lambda_pv:
        r = r * factor(mean_sq_error(ctx["body_lin_vel"], ctx["ref_body_lin_vel"]), lambda_pv)
    if lambda_rv:
        r = r * factor(torch.mean((ctx["joint_vel"] - ctx["ref_joint_vel"]) ** 2, dim=-1),
                       lambda_rv)
    return r


def hoi_object(ctx: Context, lambda_op: float, lambda_or: float = 0.0,
               lambda_opv: float = 0.0, lambda_orv: float = 0.0) -> torch.Tensor:
    """r_o: the object's position, rotation, linear and angular velocity against the
    reference."""
    r = factor(sq_error(ctx["object_pos"], ctx["ref_object_pos"]), lambda_op)
    if lambda_or:
        r = r * factor(ori_error(ctx["object_rot"], ctx["ref_object_rot"]), lambda_or)
    if lambda_opv:
        r = r * factor(sq_error(ctx["object_lin_vel"], ctx["ref_object_lin_vel"]), lambda_opv)
    if lambda_orv:
        r = r * factor(sq_error(ctx["object_ang_vel"], ctx["ref_object_ang_vel"]), lambda_orv)
    return r


def hoi_interaction(ctx: Context, lambda_ig: float) -> torch.Tensor:
    """r_ig: the interaction graph, the offsets from the tracked bodies (root included) to the
    object, against the reference's."""
    rel = ctx["body_pos"] - ctx["object_pos"][:, None, :]
    ref = ctx["ref_body_pos"] - ctx["ref_object_pos"][:, None, :]
    return factor(mean_sq_error(rel, ref), lambda_ig)


def hoi_contact(ctx: Context, lambda_hands: float, lambda_body: float,
                lambda_floor: float = 0.0) -> torch.Tensor:
    """r_cg: the contact graph's edges, exp(-sum lambda_k e_k): hands-object against the
    reference contact flag, rest of the body on the object (unwanted) and, with
    ``lambda_floor``, the body (feet excepted) on the floor (unwanted)."""
    err = lambda_hands * (ctx["hands_object"] != ctx["ref_contact"]).to(torch.float32)
    err = err + lambda_body * ctx["body_object"].to(torch.float32)
    if lambda_floor:
        err = err + lambda_floor * ctx["body_floor"].to(torch.float32)
    return torch.exp(-err)


@term
def hoi(ctx: Context, lambda_p: float, lambda_r: float, lambda_op: float, lambda_ig: float,
        lambda_hands: float, lambda_body: float, lambda_floor: float = 0.0,
        lambda_pv: float = 0.0, lambda_rv: float = 0.0, lambda_or: float = 0.0,
        lambda_opv: float = 0.0, lambda_orv: float = 0.0) -> torch.Tensor:
    """SkillMimic's HOI imitation reward r = r_b * r_o * r_ig * r_cg: no factor can be traded
    for another (a body imitated well with the ball dropped earns little)."""
    return (hoi_body(ctx, lambda_p, lambda_r, lambda_pv, lambda_rv)
            * hoi_object(ctx, lambda_op, lambda_or, lambda_opv, lambda_orv)
            * hoi_interaction(ctx, lambda_ig)
            * hoi_contact(ctx, lambda_hands, lambda_body, lambda_floor))
