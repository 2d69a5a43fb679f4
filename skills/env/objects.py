"""The free object (a ball, a box) in the step: its state and reference, the contact flags and
the per-motion accumulators the object success rules read (SkillMimic, section 3.4).

``step_context`` and ``observation_context`` (``skills.env.kernels``) extend their contexts
with ``object_context`` when the scene has an object (``StepConsts.object``); the keys are
listed in ``docs/environment.md``. Everything is batched over envs; the object is the
``object`` sensor block's only body and the contact counts are the ``contacts`` block's pairs
(``schema.CONTACT_PAIRS``).
"""

from __future__ import annotations

import torch

from skills.env.math import mm
from skills.env.terms import Context

# a dribble frame is valid with the root this high and the ball this close to it (SkillMimic)
DRIBBLE_ROOT_HEIGHT = 0.5
DRIBBLE_RADIUS = 1.5


def contact_flags(found: torch.Tensor) -> dict[str, torch.Tensor]:
    """The contact counts [N, P] of ``schema.CONTACT_PAIRS`` as flags: each hand on the object
    ([N, 2]: left, right), any hand, the rest of the body on the object, the object on the
    floor, and the body (feet excepted) on the floor."""
    hands = found[:, 0:2] > 0.5
    return {"hand_contact": hands, "hands_object": hands[:, 0] | hands[:, 1],
            "body_object": (found[:, 2] - found[:, 0] - found[:, 1]) > 0.5,
            "object_floor": found[:, 3] > 0.5,
            "body_floor": (found[:, 4] - found[:, 5] - found[:, 6]) > 0.5}


def reference_object(rows: torch.Tensor, tab: dict[str, torch.Tensor],
                     align_rot: torch.Tensor, align_pos: torch.Tensor
                     ) -> dict[str, torch.Tensor]:
    """The reference object at the given rows, moved by each env's alignment: position,
    rotation, linear and angular velocity (world), and the reference hand contact flag."""
    vec = mm(tab["ref_obj_vec"][rows], align_rot.transpose(1, 2))  # [N, 3, 3]: pos, lin, ang
    return {"ref_object_pos": vec[:, 0] + align_pos,
            "ref_object_rot": mm(align_rot, tab["ref_obj_rot"][rows]),
            "ref_object_lin_vel": vec[:, 1], "ref_object_ang_vel": vec[:, 2],
            "ref_contact": tab["ref_contact"][rows] > 0.5}


def object_context(robot: dict[str, torch.Tensor], rows: torch.Tensor, skill: torch.Tensor,
                   st: dict[str, torch.Tensor], tab: dict[str, torch.Tensor]) -> Context:
    """The object's state, its reference at ``rows``, the contact flags, the skill's reference
    apex and end position (world) for the success rules."""
    ctx: Context = {"object_pos": robot["object_pos"][:, 0],
                    "object_rot": robot["object_rot"][:, 0],
                    "object_lin_vel": robot["object_lin_vel"][:, 0],
                    "object_ang_vel": robot["object_ang_vel"][:, 0]}
    ctx.update(contact_flags(robot["contacts_found"][..., 0]))
    ctx.update(reference_object(rows, tab, st["align_rot"], st["align_pos"]))
    end = mm(st["align_rot"], tab["obj_end"][skill][:, :, None])[..., 0] + st["align_pos"]
    ctx.update(ref_object_apex=tab["obj_apex"][skill], ref_object_end=end)
    return ctx


def accumulate(st: dict[str, torch.Tensor], ctx: Context) -> dict[str, torch.Tensor]:
    """The motion's object accumulators after this step: the object's highest point and the
    number of valid dribble frames (root above ``DRIBBLE_ROOT_HEIGHT``, object within
    ``DRIBBLE_RADIUS`` of it)."""
    obj, anchor = ctx["object_pos"], ctx["anchor_pos"]
    near = torch.sqrt(torch.sum((obj - anchor) ** 2, dim=-1)) < DRIBBLE_RADIUS
    valid = (anchor[:, 2] > DRIBBLE_ROOT_HEIGHT) & near
    return {"obj_max_z": torch.maximum(st["obj_max_z"], obj[:, 2]),
            "obj_valid_steps": st["obj_valid_steps"] + valid.to(torch.float32)}


def restart(new: torch.Tensor, st: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The accumulators of the motions that start now (``new``): only simulated steps count
    (a reset's reference state is not the policy's doing)."""
    lo = torch.full_like(st["obj_max_z"], float("-inf"))
    return {"obj_max_z": torch.where(new, lo, st["obj_max_z"]),
            "obj_valid_steps": torch.where(new, torch.zeros_like(lo), st["obj_valid_steps"])}
