"""The per-step task math as pure functions of batched tensors (no state, no Python per env).

``TaskEnv`` reads its buffers, calls these and stores the results. Being pure, they can be
handed to ``torch.compile`` (``EnvConfig.compile``): each step's ~400 small torch kernels,
whose fixed per-op cost dominates a 16-env step on a CPU, then run as a few fused loops. The
eager call is the same code, so both paths give the same numbers.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import torch

from skills.env import rewards as R
from skills.env.math import angle_between, mat_6d, quat_to_mat, relative_yaw

log = logging.getLogger("studio.env")


def read_state(sens: torch.Tensor, joints: torch.Tensor, num_bodies: int, num_sites: int,
               num_joints: int) -> tuple[torch.Tensor, ...]:
    """Float64 sensor block [N, size] and joint state [N, 2J] -> float32 views:
    joint pos/vel, body pos/quat/lin vel/ang vel/rot, site rot/pos/vel, self-contacts."""
    n = sens.shape[0]
    sens = sens.to(torch.float32)
    joints = joints.to(torch.float32)
    nb, ns = num_bodies, num_sites
    body = sens[:, :nb * 13].reshape(n, nb, 13)
    site = sens[:, nb * 13:nb * 13 + ns * 10].reshape(n, ns, 10)
    body_quat = body[..., 3:7]
    rot = quat_to_mat(torch.cat((body_quat, site[..., 3:7]), dim=1))
    return (joints[:, :num_joints], joints[:, num_joints:], body[..., 0:3], body_quat,
            body[..., 7:10], body[..., 10:13], rot[:, :nb], rot[:, nb:], site[..., 0:3],
            site[..., 7:10], sens[:, -1])


def reference_world(ref_vec: torch.Tensor, ref_rot: torch.Tensor, align_rot: torch.Tensor,
                    align_pos: torch.Tensor, num_bodies: int) -> tuple[torch.Tensor, ...]:
    """Reference rows (positions and velocities stacked [N, 3B, 3], rotations [N, B, 3, 3])
    moved by each env's alignment: body pos, rot, lin vel, ang vel."""
    nb = num_bodies
    vec = ref_vec @ align_rot.transpose(1, 2)  # positions and velocities, one matmul
    return (vec[:, :nb] + align_pos[:, None, :], align_rot[:, None] @ ref_rot,
            vec[:, nb:2 * nb], vec[:, 2 * nb:])


def relative_reference(body_pos: torch.Tensor, body_rot: torch.Tensor, ref_pos: torch.Tensor,
                       ref_rot: torch.Tensor, anchor: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Reference bodies re-expressed around the robot's anchor (xy, heading), as in
    BeyondMimic: body tracking does not punish a drift the anchor terms already see."""
    ra_p = ref_pos[:, anchor]
    a_p = body_pos[:, anchor]
    dq = relative_yaw(body_rot[:, anchor], ref_rot[:, anchor])
    centre = torch.cat((a_p[:, :2], ra_p[:, 2:]), dim=-1)[:, None, :]
    pos = (ref_pos - ra_p[:, None, :]) @ dq.transpose(1, 2) + centre
    return pos, dq[:, None] @ ref_rot


def step_terms(body_pos: torch.Tensor, body_rot: torch.Tensor, body_lin_vel: torch.Tensor,
               body_ang_vel: torch.Tensor, ref_pos: torch.Tensor, ref_rot: torch.Tensor,
               ref_lin_vel: torch.Tensor, ref_ang_vel: torch.Tensor, link_pos: torch.Tensor,
               link_vel: torch.Tensor, link_axis: torch.Tensor, prev_link_pos: torch.Tensor,
               target_pos: torch.Tensor, target_dir: torch.Tensor, target_axis: torch.Tensor,
               min_dist: torch.Tensor, win: torch.Tensor, scale: torch.Tensor,
               action: torch.Tensor, prev_action: torch.Tensor, joint_pos: torch.Tensor,
               soft_lower: torch.Tensor, soft_upper: torch.Tensor, contacts: torch.Tensor,
               imitation_var: torch.Tensor, target_var: torch.Tensor, ee_body: torch.Tensor,
               anchor: int, fixed: bool, ee_height: float, anchor_height: float,
               anchor_ori: float) -> tuple[torch.Tensor, ...]:
    """All reward terms as one [terms, N] tensor (REWARD_TERMS order), the errors of same-kind
    terms stacked so that each kernel runs once for several terms, plus the early
    terminations. Returns (terms, bad, rel_pos, step_dist, best)."""
    a = anchor
    rel_pos, rel_rot = relative_reference(body_pos, body_rot, ref_pos, ref_rot, a)
    # a fast link moves several cm per policy step: use the path since the last step
    step_dist = R.segment_distance(prev_link_pos, link_pos, target_pos)
    body_err = R.mean_sq_error(torch.stack((body_pos, body_lin_vel, body_ang_vel)),
                               torch.stack((rel_pos, ref_lin_vel, ref_ang_vel)))  # [3, N]
    imitation = R.stacked_kernel(torch.stack((
        R.sq_error(body_pos[:, a], ref_pos[:, a]),
        R.ori_error(body_rot[:, a], ref_rot[:, a]),
        body_err[0],
        R.ori_error(body_rot, rel_rot).mean(dim=-1),
        body_err[1], body_err[2])), imitation_var)
    penalties = torch.stack((
        R.action_rate(action, prev_action),
        R.joint_limits(joint_pos, soft_lower, soft_upper),
        R.self_collision(contacts)))
    ang = angle_between(torch.stack((link_vel, link_axis)),
                        torch.stack((target_dir, target_axis)))  # [2, N]
    # position: the gain of the window's closest approach, coarse and fine width at once;
    # direction and axis: every frame inside the window
    gain, best = R.closest_approach_gain(min_dist, step_dist, win, target_var[:2])
    target = torch.cat((gain * scale,
                        R.stacked_kernel(ang**2, target_var[2:]) * (scale * win.float())))
    terms = torch.cat((imitation, penalties, target))
    bad = torch.zeros_like(win)
    if ee_body.numel():
        dz = torch.abs(body_pos[:, ee_body, 2] - rel_pos[:, ee_body, 2])
        bad = bad | torch.any(dz > ee_height, dim=-1)
    if not fixed:
        bad = bad | (torch.abs(body_pos[:, a, 2] - ref_pos[:, a, 2]) > anchor_height)
        # projected gravity z = -R[2, 2]
        bad = bad | (torch.abs(body_rot[:, a, 2, 2] - ref_rot[:, a, 2, 2]) > anchor_ori)
    return terms, bad, rel_pos, step_dist, best


def observations(body_pos: torch.Tensor, body_rot: torch.Tensor, body_lin_vel: torch.Tensor,
                 body_ang_vel: torch.Tensor, ref_anchor_pos: torch.Tensor,
                 ref_anchor_rot: torch.Tensor, align_rot: torch.Tensor,
                 align_pos: torch.Tensor, ttc: torch.Tensor, onehot: torch.Tensor,
                 target_pos: torch.Tensor, target_dir: torch.Tensor, target_axis: torch.Tensor,
                 target_offset: torch.Tensor, joint_pos_rel: torch.Tensor,
                 joint_vel: torch.Tensor, action: torch.Tensor, ref_joint_next: torch.Tensor,
                 win: torch.Tensor, anchor: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Actor and critic observations (TaskEnv.observation_layout order)."""
    n, a = body_pos.shape[0], anchor
    a_p, r_a = body_pos[:, a], body_rot[:, a]
    ref_a_p = (align_rot @ ref_anchor_pos[:, :, None])[..., 0] + align_pos
    ref_a_r = align_rot @ ref_anchor_rot
    # world vectors (and the tracked bodies) into the anchor frame in one matmul: v @ R
    vecs = torch.stack((body_ang_vel[:, a], ref_a_p - a_p, target_pos - a_p, target_dir,
                        target_axis, body_lin_vel[:, a]), dim=1)
    vecs = torch.cat((vecs, body_pos - a_p[:, None, :]), dim=1) @ r_a
    local = vecs[:, :6].reshape(n, 18)
    actor = torch.cat((
        joint_pos_rel,
        joint_vel,
        local[:, 0:3],
        -r_a[:, 2, :],  # projected gravity R^T (0, 0, -1)
        action,
        ref_joint_next,
        local[:, 3:6],
        mat_6d(r_a.transpose(1, 2) @ ref_a_r),
        onehot,
        local[:, 6:15],
        target_offset,
        ttc[:, None],
        win.float()[:, None],
    ), dim=-1)
    body_rel = vecs[:, 6:].reshape(n, -1)
    body_ori = mat_6d(r_a.transpose(1, 2)[:, None] @ body_rot).reshape(n, -1)
    critic = torch.cat((actor, body_rel, body_ori, local[:, 15:18]), dim=-1)
    return actor, critic


class Kernels:
    """The functions above, eager or compiled; a compiled one that fails (no C++ compiler,
    an unsupported build) falls back to its eager self once, with a warning."""

    NAMES = ("read_state", "reference_world", "step_terms", "observations")

    def __init__(self, compile: bool) -> None:
        for name in self.NAMES:
            fn = globals()[name]
            setattr(self, name, self._compiled(name, fn) if compile else fn)

    def _compiled(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        compiled = torch.compile(fn, dynamic=False)

        def call(*args: Any) -> Any:
            try:
                return compiled(*args)
            except Exception as exc:  # noqa: BLE001 - any compiler failure: run eagerly
                log.warning("torch.compile of %s failed (%s); running it eagerly", name, exc)
                setattr(self, name, fn)
                return fn(*args)

        return call
