"""The per-step task math as pure functions of batched tensors (no state, no Python per env).

``TaskEnv.step`` makes one call after the physics, ``step``: rewards, terminations, outcomes,
the resets and new chained motions of the step (masked over all envs), the observations and
what the next physics step needs besides the action (``controls``). Before the physics only
``targets = base + scale * action`` is left. Being pure, the functions can be compiled
(``EnvConfig.compile``): each step's ~500 small torch kernels, whose fixed per-op cost
dominates a 16-env step on a CPU, then run as a few fused loops. ``step`` is compiled ahead
of time (``AotStep``, AOTInductor), which leaves one C++ call a step; the others, and
``step`` where that is not possible, go through ``torch.compile``, whose per-call cost
(guards, buffers, Python glue, all cold after the physics has run on both cores) is about
twice the kernels' own. The eager call is the same code, so every path gives the same
numbers (to float rounding).
"""

from __future__ import annotations

import hashlib
import logging
import os
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import torch
import torch.utils._pytree as pytree

from skills.env import rewards as R
from skills.env.math import (
    angle_between,
    mat_6d,
    mm,
    quat_mul,
    quat_to_mat,
    relative_yaw,
    yaw_mat,
)
from skills.skill import LINK_AXIS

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
    vec = mm(ref_vec, align_rot.transpose(1, 2))  # positions and velocities, one product
    return (vec[:, :nb] + align_pos[:, None, :], mm(align_rot[:, None], ref_rot),
            vec[:, nb:2 * nb], vec[:, 2 * nb:])


def relative_reference(body_pos: torch.Tensor, body_rot: torch.Tensor, ref_pos: torch.Tensor,
                       ref_rot: torch.Tensor, anchor: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Reference bodies re-expressed around the robot's anchor (xy, heading), as in
    BeyondMimic: body tracking does not punish a drift the anchor terms already see."""
    ra_p = ref_pos[:, anchor]
    a_p = body_pos[:, anchor]
    dq = relative_yaw(body_rot[:, anchor], ref_rot[:, anchor])
    centre = torch.cat((a_p[:, :2], ra_p[:, 2:]), dim=-1)[:, None, :]
    pos = mm(ref_pos - ra_p[:, None, :], dq.transpose(1, 2)) + centre
    return pos, mm(dq[:, None], ref_rot)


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
    ref_a_p = mm(align_rot, ref_anchor_pos[:, :, None])[..., 0] + align_pos
    ref_a_r = mm(align_rot, ref_anchor_rot)
    # world vectors (and the tracked bodies) into the anchor frame in one matmul: v @ R
    vecs = torch.stack((body_ang_vel[:, a], ref_a_p - a_p, target_pos - a_p, target_dir,
                        target_axis, body_lin_vel[:, a]), dim=1)
    vecs = mm(torch.cat((vecs, body_pos - a_p[:, None, :]), dim=1), r_a)
    local = vecs[:, :6].reshape(n, 18)
    actor = torch.cat((
        joint_pos_rel,
        joint_vel,
        local[:, 0:3],
        -r_a[:, 2, :],  # projected gravity R^T (0, 0, -1)
        action,
        ref_joint_next,
        local[:, 3:6],
        mat_6d(mm(r_a.transpose(1, 2), ref_a_r)),
        onehot,
        local[:, 6:15],
        target_offset,
        ttc[:, None],
        win.float()[:, None],
    ), dim=-1)
    body_rel = vecs[:, 6:].reshape(n, -1)
    body_ori = mat_6d(mm(r_a.transpose(1, 2)[:, None], body_rot)).reshape(n, -1)
    critic = torch.cat((actor, body_rel, body_ori, local[:, 15:18]), dim=-1)
    return actor, critic


class StepConsts(NamedTuple):
    """What the fused step functions need besides tensors (fixed for one environment; a
    tuple of plain values, which a compiled graph specialises on)."""

    num_bodies: int
    num_sites: int
    num_joints: int
    anchor: int
    fixed: bool
    residual: bool
    push: bool
    chain: bool
    step_dt: float
    decimation: int
    max_episode_length: int
    ee_height: float
    anchor_height: float
    anchor_ori: float
    ttc_clip: float
    chain_pause: int
    success_tol: float
    num_terms: int


# --- the per-env state, packed ----------------------------------------------------------------
# The env's state crosses each compiled call as three [N, width] tensors (float32, int64, bool)
# instead of ~45 named ones: a compiled call's fixed cost (guards, buffers, Python glue; cold
# after the physics) grows with the number of tensors in and out. Inside the kernels, and as
# ``TaskEnv`` attributes, the fields are named views. Per-env shapes use J (joints), B
# (tracked bodies), S (interaction sites) and R (reward terms); ``terms`` and
# ``episode_sums`` are [R, N] as views (stored env-major).

F32, I64, BOOL = 0, 1, 2
GROUP_DTYPES = (torch.float32, torch.int64, torch.bool)
STATE_FIELDS: tuple[tuple[str, int, tuple[Any, ...]], ...] = (
    ("align_pos", F32, (3,)), ("align_rot", F32, (3, 3)), ("align_yaw", F32, ()),
    ("target_pos", F32, (3,)), ("target_dir", F32, (3,)), ("target_axis", F32, (3,)),
    ("target_offset", F32, (3,)), ("t_contact", F32, ()), ("win_lo", F32, ()),
    ("win_hi", F32, ()), ("action", F32, ("J",)), ("prev_action", F32, ("J",)),
    ("encoder_bias", F32, ("J",)), ("push_timer", F32, ()), ("min_dist", F32, ()),
    ("contact_dist", F32, ()), ("prev_link_pos", F32, (3,)), ("step_dist", F32, ()),
    ("joint_pos", F32, ("J",)), ("joint_vel", F32, ("J",)), ("body_pos", F32, ("B", 3)),
    ("body_quat", F32, ("B", 4)), ("body_lin_vel", F32, ("B", 3)),
    ("body_ang_vel", F32, ("B", 3)), ("body_rot", F32, ("B", 3, 3)),
    ("site_rot", F32, ("S", 3, 3)), ("site_pos", F32, ("S", 3)), ("site_vel", F32, ("S", 3)),
    ("contacts", F32, ()), ("rel_ref_pos", F32, ("B", 3)), ("terms", F32, ("R",)),
    ("episode_sums", F32, ("R",)),
    ("skill", I64, ()), ("step_idx", I64, ()), ("pause", I64, ()),
    ("episode_length_buf", I64, ()), ("motion_start", I64, ()),
    ("explicit_goal", BOOL, ()), ("hold", BOOL, ()), ("contact_seen", BOOL, ()),
    ("fallen", BOOL, ()),
)
TERM_MAJOR = ("terms", "episode_sums")  # [R, N] as views
# state that is not per env (failure bins, goal-block cursors, the step's mean terms)
GLOBAL_FIELDS = ("bin_fail", "goal_cursor", "term_means")


class Field(NamedTuple):
    name: str
    group: int
    start: int
    shape: tuple[int, ...]  # per env

    @property
    def width(self) -> int:
        w = 1
        for d in self.shape:
            w *= d
        return w


def state_layout(c: StepConsts) -> tuple[tuple[Field, ...], tuple[int, int, int]]:
    """The fields of the packed state for these sizes, and the width of each group."""
    return _state_layout(c.num_joints, c.num_bodies, c.num_sites, c.num_terms)


# Layouts are plain Python data, which a compiled function would otherwise guard field by
# field on every call (~600 guards); ``assume_constant_result`` bakes them into the graph
# instead, keyed by arguments that are guarded (the sizes, a table layout's content key).
@torch._dynamo.assume_constant_result
def _state_layout(num_joints: int, num_bodies: int, num_sites: int,
                  num_terms: int) -> tuple[tuple[Field, ...], tuple[int, int, int]]:
    dims = {"J": num_joints, "B": num_bodies, "S": num_sites, "R": num_terms}
    widths = [0, 0, 0]
    fields = []
    for name, group, shape in STATE_FIELDS:
        f = Field(name, group, widths[group], tuple(dims.get(d, d) for d in shape))
        fields.append(f)
        widths[group] += f.width
    return tuple(fields), (widths[0], widths[1], widths[2])


def field_view(packed: tuple[torch.Tensor, ...], f: Field) -> torch.Tensor:
    """One named field of the packed state, as a view."""
    blk = packed[f.group]
    n = blk.shape[0]
    if not f.shape:
        return blk[:, f.start]
    v = blk[:, f.start:f.start + f.width].reshape(n, *f.shape)
    return v.transpose(0, 1) if f.name in TERM_MAJOR else v


def unpack(packed: tuple[torch.Tensor, ...], glob: dict[str, torch.Tensor],
           c: StepConsts) -> dict[str, torch.Tensor]:
    """The packed state as a dict of named views (and the global fields)."""
    fields, _ = state_layout(c)
    return {**{f.name: field_view(packed, f) for f in fields}, **glob}


def pack(st: dict[str, torch.Tensor], c: StepConsts
         ) -> tuple[tuple[torch.Tensor, torch.Tensor, torch.Tensor], dict[str, torch.Tensor]]:
    """A state dict packed again: the three group tensors and the global fields."""
    fields, _ = state_layout(c)
    parts: list[list[torch.Tensor]] = [[], [], []]
    for f in fields:
        x = st[f.name]
        if f.name in TERM_MAJOR:
            x = x.transpose(0, 1)
        parts[f.group].append(x.reshape(x.shape[0], -1).to(GROUP_DTYPES[f.group]))
    packed = (torch.cat(parts[0], dim=1), torch.cat(parts[1], dim=1),
              torch.cat(parts[2], dim=1))
    return packed, {k: st[k] for k in GLOBAL_FIELDS}


# the constant tables cross a call the same way: one flat tensor per dtype, named views inside
TABLE_DTYPES = (torch.float32, torch.float64, torch.int64, torch.bool)
TableLayout = tuple[tuple[str, int, int, tuple[int, ...]], ...]  # name, group, start, shape
_TABLE_LAYOUTS: dict[str, TableLayout] = {}


def pack_tables(tab: dict[str, torch.Tensor]) -> tuple[tuple[torch.Tensor, ...], str]:
    """Constant tensors -> one flat tensor per dtype, and the key of the layout of their
    views (``table_layout``; the key is the layout's content hash)."""
    parts: list[list[torch.Tensor]] = [[] for _ in TABLE_DTYPES]
    sizes = [0] * len(TABLE_DTYPES)
    layout = []
    for name, t in tab.items():
        g = TABLE_DTYPES.index(t.dtype)
        layout.append((name, g, sizes[g], tuple(t.shape)))
        parts[g].append(t.reshape(-1))
        sizes[g] += t.numel()
    flat = tuple(torch.cat(p) if p else torch.zeros(0, dtype=d)
                 for p, d in zip(parts, TABLE_DTYPES, strict=True))
    key = hashlib.sha1(repr(tuple(layout)).encode()).hexdigest()[:20]
    _TABLE_LAYOUTS[key] = tuple(layout)
    return flat, key


@torch._dynamo.assume_constant_result
def table_layout(key: str) -> TableLayout:
    return _TABLE_LAYOUTS[key]


def table_views(flat: tuple[torch.Tensor, ...], key: str) -> dict[str, torch.Tensor]:
    """The named tables, as views of the flat tensors."""
    out = {}
    for name, g, start, shape in table_layout(key):
        n = 1
        for d in shape:
            n *= d
        out[name] = flat[g][start:start + n].view(shape)
    return out


def ref_rows(step: torch.Tensor, skill: torch.Tensor, ref_offset: torch.Tensor,
             ref_length: torch.Tensor) -> torch.Tensor:
    """Rows of the stacked reference for each env's skill and step (held at the last frame)."""
    return ref_offset[skill] + torch.minimum(step, ref_length[skill] - 1)


def in_window(t: torch.Tensor, win_lo: torch.Tensor, win_hi: torch.Tensor,
              pause: torch.Tensor) -> torch.Tensor:
    """The reference phase is inside the env's interaction window (and not paused)."""
    return (t >= win_lo) & (t <= win_hi) & (pause == 0)


def link_state(site_pos: torch.Tensor, site_vel: torch.Tensor, site_rot: torch.Tensor,
               site: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Each env's interaction link (site index ``site`` [N]): position, velocity, axis."""
    ar = torch.arange(site_pos.shape[0], device=site_pos.device)
    return site_pos[ar, site], site_vel[ar, site], site_rot[ar, site, :, LINK_AXIS]


def observe(body_pos: torch.Tensor, body_rot: torch.Tensor, body_lin_vel: torch.Tensor,
            body_ang_vel: torch.Tensor, joint_pos: torch.Tensor, joint_vel: torch.Tensor,
            step_idx: torch.Tensor, pause: torch.Tensor, skill: torch.Tensor,
            ref_offset: torch.Tensor, ref_length: torch.Tensor, ref_vec: torch.Tensor,
            ref_rot: torch.Tensor, ref_joint: torch.Tensor, align_rot: torch.Tensor,
            align_pos: torch.Tensor, win_lo: torch.Tensor, win_hi: torch.Tensor,
            t_contact: torch.Tensor, onehot: torch.Tensor, target_pos: torch.Tensor,
            target_dir: torch.Tensor, target_axis: torch.Tensor, target_offset: torch.Tensor,
            encoder_bias: torch.Tensor, default_joint_pos: torch.Tensor, action: torch.Tensor,
            c: StepConsts) -> tuple[torch.Tensor, torch.Tensor]:
    """``observations`` from the env's buffers: the reference rows of this and the next step,
    the time to contact and the window flag (``finish``, and TaskEnv after set_goals)."""
    rows = ref_rows(step_idx, skill, ref_offset, ref_length)
    nxt = ref_rows(step_idx + 1, skill, ref_offset, ref_length)
    t = step_idx.to(torch.float32) * c.step_dt
    a = c.anchor
    return observations(
        body_pos, body_rot, body_lin_vel, body_ang_vel, ref_vec[rows, a], ref_rot[rows, a],
        align_rot, align_pos, (t_contact - t).clamp(-c.ttc_clip, c.ttc_clip), onehot[skill],
        target_pos, target_dir, target_axis, target_offset,
        joint_pos + encoder_bias - default_joint_pos, joint_vel, action, ref_joint[nxt],
        in_window(t, win_lo, win_hi, pause), a)


def root_substeps(ref_root_pos: torch.Tensor, ref_root_quat: torch.Tensor, r0: torch.Tensor,
                  r1: torch.Tensor, align_rot: torch.Tensor, align_pos: torch.Tensor,
                  align_yaw: torch.Tensor, decimation: int) -> torch.Tensor:
    """Fixed root: the reference root pose [N, decimation, 7] at each physics substep of a
    control step, linear / normalised-lerp between reference rows r0 and r1."""
    p0 = mm(align_rot, ref_root_pos[r0][:, :, None])[..., 0] + align_pos
    p1 = mm(align_rot, ref_root_pos[r1][:, :, None])[..., 0] + align_pos
    half = 0.5 * align_yaw
    zero = torch.zeros_like(half)
    yq = torch.stack((torch.cos(half), zero, zero, torch.sin(half)), dim=-1)
    q0 = quat_mul(yq, ref_root_quat[r0])
    q1 = quat_mul(yq, ref_root_quat[r1])
    q1 = torch.where((torch.sum(q0 * q1, -1) < 0)[:, None], -q1, q1)
    w = torch.arange(1, decimation + 1, dtype=torch.float32,
                     device=p0.device)[None, :, None] / decimation
    pos = p0[:, None] * (1 - w) + p1[:, None] * w
    quat = q0[:, None] * (1 - w) + q1[:, None] * w
    quat = quat / torch.linalg.vector_norm(quat, dim=-1, keepdim=True)
    return torch.cat((pos, quat), dim=-1)


def controls(st: dict[str, torch.Tensor], u: torch.Tensor, tab: dict[str, torch.Tensor],
             c: StepConsts, e: EventConsts) -> dict[str, torch.Tensor]:
    """What the next physics step needs besides the action, computed at the end of a step
    (so that ``TaskEnv.step`` turns the policy's action into PD targets with one op): the
    target base (the next reference frame in residual mode, else the default pose, less the
    encoder bias), the pinned root's substep poses (fixed root) and the pushes that are due
    (their velocity change; the timers restart)."""
    step_idx, skill = st["step_idx"], st["skill"]
    nxt = ref_rows(step_idx + 1, skill, tab["ref_offset"], tab["ref_length"])
    base = tab["ref_joint"][nxt, :c.num_joints] if c.residual else tab["default_joint_pos"]
    out = {"base": base - st["encoder_bias"]}
    if c.fixed:
        r0 = ref_rows(step_idx, skill, tab["ref_offset"], tab["ref_length"])
        r1 = torch.where(st["pause"] > 0, r0, nxt)
        out["root_pose"] = root_substeps(tab["ref_root_pos"], tab["ref_root_quat"], r0, r1,
                                         st["align_rot"], st["align_pos"], st["align_yaw"],
                                         c.decimation)
    if c.push:
        j = 4 + c.num_joints
        due = st["push_timer"] <= 0
        dv = (u[:, j:j + 3] * 2 - 1) * e.push_vel
        dv = torch.cat((dv[:, :2], torch.zeros_like(dv[:, 2:])), dim=-1)
        out["push_dv"] = torch.where(due[:, None], dv, torch.zeros_like(dv))
        out["push_due"] = torch.any(due)
        out["push_timer"] = torch.where(
            due, e.push_lo + (e.push_hi - e.push_lo) * u[:, j + 3], st["push_timer"])
    return out


def advance(sens: torch.Tensor, joints: torch.Tensor, st: dict[str, torch.Tensor],
            action: torch.Tensor, tab: dict[str, torch.Tensor],
            c: StepConsts) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """The step's physics result turned into task state: advance the reference clock, read
    the state, reward, track the motion's outcome, decide dones and start the pause of the
    motions that end (chaining). Returns the new state and the step's results (reward,
    dones, bad, time_out, due, ended, the packed outcome ``record`` of every env)."""
    out = dict(st)
    episode_length = st["episode_length_buf"] + 1
    paused = st["pause"] > 0
    pause = torch.where(paused, st["pause"] - 1, st["pause"])
    step_idx = torch.where(paused, st["step_idx"], st["step_idx"] + 1)
    skill = st["skill"]
    (joint_pos, joint_vel, body_pos, body_quat, body_lin_vel, body_ang_vel, body_rot, site_rot,
     site_pos, site_vel, contacts) = read_state(sens, joints, c.num_bodies, c.num_sites,
                                                c.num_joints)
    out.update(joint_pos=joint_pos, joint_vel=joint_vel, body_pos=body_pos, body_quat=body_quat,
               body_lin_vel=body_lin_vel, body_ang_vel=body_ang_vel, body_rot=body_rot,
               site_rot=site_rot, site_pos=site_pos, site_vel=site_vel, contacts=contacts)
    ref_length = tab["ref_length"]
    rows = ref_rows(step_idx, skill, tab["ref_offset"], ref_length)
    r_pos, r_rot, r_lin, r_ang = reference_world(tab["ref_vec"][rows], tab["ref_body_rot"][rows],
                                                 st["align_rot"], st["align_pos"], c.num_bodies)
    link_pos, link_vel, link_axis = link_state(site_pos, site_vel, site_rot,
                                               tab["skill_site"][skill])
    t = step_idx.to(torch.float32) * c.step_dt
    win = in_window(t, st["win_lo"], st["win_hi"], pause)
    target_pos = st["target_pos"]
    terms, bad, rel_pos, step_dist, best = step_terms(
        body_pos, body_rot, body_lin_vel, body_ang_vel, r_pos, r_rot, r_lin, r_ang, link_pos,
        link_vel, link_axis, st["prev_link_pos"], target_pos, st["target_dir"],
        st["target_axis"], st["min_dist"], win, tab["reward_scale"][skill], action,
        st["action"], joint_pos, tab["soft_lower"], tab["soft_upper"], contacts,
        tab["imitation_var"], tab["target_var"], tab["ee_body"], c.anchor, c.fixed,
        c.ee_height, c.anchor_height, c.anchor_ori)
    weighted = terms * tab["reward_weights"][:, None]
    # outcome of the current motion: the closest approach so far (from the target term) and
    # the plain distance at the contact time
    dist = torch.sqrt(torch.sum((link_pos - target_pos) ** 2, dim=-1))
    contact_seen = st["contact_seen"]
    at_contact = (t >= st["t_contact"]) & ~contact_seen & (pause == 0)
    time_out = episode_length >= c.max_episode_length
    length = ref_length[skill]
    hold, explicit_goal = st["hold"], st["explicit_goal"]
    active = (step_idx <= length - 1) & ~hold
    motion_end = (step_idx >= length - 1) & ~paused & active
    if not c.chain:
        time_out = time_out | (motion_end & ~explicit_goal)
    dones = bad | time_out
    ended = (motion_end | bad | time_out) & active
    # the outcome of each motion that ends now (completed, fell or timed out); decided: it
    # started before its window and fell or got past the window (an RSI start after the
    # window, or a time-out inside it, decides nothing). One [N, 9] row per env (RECORD).
    contact_dist = torch.where(at_contact, dist, st["contact_dist"])
    t_start = st["motion_start"].to(torch.float32) * c.step_dt
    record = torch.cat((
        skill.to(torch.float32)[:, None], best[:, None], contact_dist[:, None],
        bad.to(torch.float32)[:, None], ((best < c.success_tol) & ~bad).to(torch.float32)[:, None],
        target_pos, ((t_start <= st["win_lo"]) & (bad | (t >= st["win_hi"]))).to(
            torch.float32)[:, None]), dim=-1)
    hold = hold | (motion_end & explicit_goal)
    if c.chain:
        # a motion ended: the reference holds its last frame for a pause; when the pause is
        # over (``due``) a new skill starts re-anchored to the robot (events)
        chain = motion_end & ~dones & ~explicit_goal
        pause = torch.where(chain, c.chain_pause, pause)
        step_idx = torch.where(chain, length, step_idx)
        due = (pause == 0) & (step_idx >= length) & ~explicit_goal & ~dones
    else:
        due = torch.zeros_like(dones)
    out.update(
        episode_length_buf=episode_length, pause=pause, step_idx=step_idx, hold=hold,
        terms=terms, term_means=terms.mean(dim=1), episode_sums=st["episode_sums"] + weighted,
        rel_ref_pos=rel_pos, step_dist=step_dist, min_dist=best, prev_link_pos=link_pos,
        contact_dist=contact_dist, contact_seen=contact_seen | at_contact,
        fallen=st["fallen"] | bad, prev_action=st["action"], action=action)
    if c.push:
        out["push_timer"] = st["push_timer"] - c.step_dt
    return out, {"reward": weighted.sum(dim=0), "dones": dones, "bad": bad,
                 "time_out": time_out, "due": due, "ended": ended, "record": record}


def step_named(sens: torch.Tensor, state: torch.Tensor, st: dict[str, torch.Tensor],
               action: torch.Tensor, u: torch.Tensor, tab: dict[str, torch.Tensor],
               c: StepConsts, e: EventConsts) -> dict[str, Any]:
    """Everything between two physics calls in one function: ``advance``, then the resets
    and new chained motions of the step (``apply_events``, masked: on most steps it changes
    nothing; run eagerly, it is skipped when there are none), the observations and the next
    step's ``controls``. ``flags`` (any reset, any motion ended, goal blocks low, any push
    due) is all TaskEnv reads to decide what else to do in Python."""
    joints = state[:, tab["joint_cols"]]
    st, x = advance(sens, joints, st, action, tab, c)
    dones = x["dones"]
    if torch.compiler.is_compiling() or bool(torch.any(dones | x["due"])):
        ev = apply_events(sens, state, st, dones, x["due"], x["bad"], tab["no_force"],
                          tab["no_force"], u, tab, c, e)
        goals_low = ev["goals_low"]
    else:
        ev = finish(st, u, tab, c, e)
        goals_low = torch.zeros((), dtype=torch.bool, device=dones.device)
    push_due = ev["push_due"] if c.push else torch.zeros_like(goals_low)
    flags = torch.stack((torch.any(dones), torch.any(x["ended"]), goals_low, push_due))
    return {**ev, "reward": x["reward"], "dones": dones, "ended": x["ended"],
            "record": x["record"], "time_outs": x["time_out"] & ~x["bad"], "flags": flags}


def step(sens: torch.Tensor, state: torch.Tensor, packed: tuple[torch.Tensor, ...],
         glob: dict[str, torch.Tensor], action: torch.Tensor, u: torch.Tensor,
         tables: tuple[torch.Tensor, ...], tkey: str, c: StepConsts,
         e: EventConsts) -> dict[str, Any]:
    """``step_named`` on the packed state and the flat tables: the function TaskEnv
    compiles (run eagerly, the packing would cost more than it saves)."""
    out = step_named(sens, state, unpack(packed, glob, c), action, u,
                     table_views(tables, tkey), c, e)
    out["packed"], out["glob"] = pack(out.pop("st"), c)
    return out


# --- resets and chained motions ---------------------------------------------------------------


class EventConsts(NamedTuple):
    """The reset and chaining settings (``EnvConfig.commands`` / ``randomization``)."""

    num_skills: int
    bin_steps: int
    adaptive: bool
    adaptive_uniform: float
    adaptive_alpha: float
    encoder_bias: float
    push_lo: float
    push_hi: float
    push_vel: float
    episode_s: float
    align_body: int


def start_steps(skill: torch.Tensor, u_bin: torch.Tensor, u_within: torch.Tensor,
                bin_fail: torch.Tensor, bin_skill: torch.Tensor, bin_last: torch.Tensor,
                bin_offset: torch.Tensor, num_bins: torch.Tensor, ref_length: torch.Tensor,
                e: EventConsts) -> torch.Tensor:
    """Reference-state initialisation: a start step per env from its skill's start bins,
    biased towards bins that failed (a failure is often caused a little earlier, so each bin's
    rate is spread one bin backwards), with a uniform share; inverse-CDF sampling of the
    uniforms ``u_bin`` / ``u_within`` on all skills' bins at once (one sorted key per bin:
    skill index + the cumulative probability inside the skill)."""
    k = num_bins.shape[0]
    nb = num_bins[bin_skill].to(torch.float32)
    p = 1.0 / nb
    if e.adaptive:
        nxt = torch.cat((bin_fail[1:], bin_fail.new_zeros(1)))
        spread = bin_fail + 0.5 * torch.where(bin_last, torch.zeros_like(nxt), nxt)
        # per-skill sums as masked reductions, not index_add: inductor (torch 2.13) fails to
        # generate the scatter of a few bins into K = 1 sums
        of_skill = (bin_skill[None, :] == torch.arange(k, device=bin_skill.device)[:, None])
        fail_sum = torch.where(of_skill, bin_fail, 0.0).sum(dim=1)
        spread_sum = torch.where(of_skill, spread, 0.0).sum(dim=1)
        biased = (e.adaptive_uniform / nb + (1 - e.adaptive_uniform) * spread
                  / spread_sum[bin_skill].clamp(min=1e-12))
        p = torch.where(fail_sum[bin_skill] > 0, biased, p)
    cum = torch.cumsum(p, dim=0)
    before = (cum - p)[bin_offset]  # probability mass of the earlier skills' bins
    key = bin_skill.to(torch.float32) + (cum - before[bin_skill])
    idx = torch.searchsorted(key, skill.to(torch.float32) + u_bin)
    lo = bin_offset[skill]
    b = torch.minimum(torch.maximum(idx, lo), lo + num_bins[skill] - 1) - lo
    within = torch.clamp((u_within * e.bin_steps).to(torch.long), max=e.bin_steps - 1)
    return torch.minimum(b * e.bin_steps + within, torch.clamp(ref_length[skill] - 2, min=0))


def take_goals(bank: torch.Tensor, cursor: torch.Tensor, skill: torch.Tensor,
               mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The next draws of each skill's goal block (bank [K, M, 10]: position, direction, axis,
    time offset) for the envs in ``mask``, in env order, and the advanced cursors [K]. The
    caller keeps at least N draws left in every block."""
    k = cursor.shape[0]
    mine = (skill[:, None] == torch.arange(k, device=skill.device)) & mask[:, None]  # [N, K]
    rank = torch.cumsum(mine.to(torch.long), dim=0).gather(1, skill[:, None])[:, 0] - 1
    idx = torch.clamp(cursor[skill] + rank, min=0, max=bank.shape[1] - 1)
    return bank[skill, idx], cursor + mine.sum(dim=0)


def goal_frame(goal: torch.Tensor, skill: torch.Tensor, align_rot: torch.Tensor,
               align_pos: torch.Tensor, nominal_pos: torch.Tensor, t_contact0: torch.Tensor,
               win_lo0: torch.Tensor, win_hi0: torch.Tensor) -> dict[str, torch.Tensor]:
    """Goal draws (motion coordinates) as the env's target tensors: position, direction and
    axis moved by the alignment, the offset from the nominal contact, the shifted window."""
    pos, dt = goal[:, 0:3], goal[:, 9]
    world = mm(goal[:, :9].reshape(-1, 3, 3), align_rot.transpose(1, 2))  # rows R v
    return {"target_pos": world[:, 0] + align_pos, "target_dir": world[:, 1],
            "target_axis": world[:, 2], "target_offset": pos - nominal_pos[skill],
            "t_contact": t_contact0[skill] + dt, "win_lo": win_lo0[skill] + dt,
            "win_hi": win_hi0[skill] + dt}


def align_to(rob_p: torch.Tensor, rob_r: torch.Tensor, ref_p: torch.Tensor,
             ref_r: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Re-anchoring: the heading rotation, xy translation and yaw that map a reference anchor
    pose onto the robot's anchor pose."""
    rot = mm(yaw_mat(rob_r), yaw_mat(ref_r).transpose(1, 2))
    t = rob_p - mm(rot, ref_p[:, :, None])[..., 0]
    t = torch.cat((t[:, :2], torch.zeros_like(t[:, 2:])), dim=-1)
    return rot, t, torch.atan2(rot[:, 1, 0], rot[:, 0, 0])


def apply_events(sens: torch.Tensor, state: torch.Tensor, st: dict[str, torch.Tensor],
                 reset: torch.Tensor, due: torch.Tensor, fail: torch.Tensor,
                 force_skill: torch.Tensor, force_step: torch.Tensor, u: torch.Tensor,
                 tab: dict[str, torch.Tensor], c: StepConsts,
                 e: EventConsts) -> dict[str, torch.Tensor]:
    """Resets and new chained motions of one step, masked over all envs, in one call.

    ``reset`` envs (fell, timed out, or restarted by TaskEnv) get a skill (``force_skill``
    >= 0, else drawn), a start step (``force_step`` >= 0, else failure-biased RSI), the
    reference state (its precomputed sensor row ``tab['ref_sens']`` stands in for MuJoCo's,
    and TaskEnv writes the matching physics state), fresh randomisation and a goal; ``due``
    envs (their pause after a motion is over) get a new skill and goal, re-anchored to the
    robot. The failures (``fail``) update the RSI bins first, and the reset envs' episode
    reward sums are averaged (``log``) and cleared. ``u`` [N, 8 + J] holds the uniforms.
    Returns the new state (``st``), the reset envs' reference ``rows``, the observations and
    the next step's ``controls``."""
    joints = state[:, tab["joint_cols"]]
    out = dict(st)
    n = reset.shape[0]
    # failure estimate per start bin (EMA, on steps with failures)
    sk, idx = st["skill"], st["step_idx"]
    bins = tab["bin_offset"][sk] + torch.minimum(idx // e.bin_steps, tab["num_bins"][sk] - 1)
    in_bin = bins[:, None] == torch.arange(st["bin_fail"].shape[0], device=bins.device)
    counts = (in_bin & fail[:, None]).sum(dim=0).to(torch.float32)  # [bins]; see start_steps
    bin_fail = torch.where(torch.any(fail), st["bin_fail"] * (1 - e.adaptive_alpha)
                           + e.adaptive_alpha * counts, st["bin_fail"])
    out["bin_fail"] = bin_fail
    # episode sums of the envs that reset
    r = reset.to(torch.float32)
    log = (st["episode_sums"] * r).sum(dim=1) / r.sum().clamp(min=1) / e.episode_s
    out["episode_sums"] = st["episode_sums"] * (1 - r)
    # skills and steps
    new = reset | due
    drawn = torch.clamp((u[:, 0] * e.num_skills).to(torch.long), max=e.num_skills - 1)
    skill = torch.where(new, torch.where(force_skill >= 0, force_skill, drawn), sk)
    steps = start_steps(skill, u[:, 1], u[:, 2], bin_fail, tab["bin_skill"], tab["bin_last"],
                        tab["bin_offset"], tab["num_bins"], tab["ref_length"], e)
    steps = torch.where(force_step >= 0, force_step, steps)
    step_idx = torch.where(reset, steps, torch.where(due, torch.zeros_like(idx), idx))
    out["skill"], out["step_idx"] = skill, step_idx
    out["pause"] = torch.where(reset, torch.zeros_like(st["pause"]), st["pause"])
    rows = ref_rows(step_idx, skill, tab["ref_offset"], tab["ref_length"])
    # the reset envs' state: the reference's precomputed sensor rows
    (joint_pos, joint_vel, body_pos, body_quat, body_lin_vel, body_ang_vel, body_rot, site_rot,
     site_pos, site_vel, contacts) = read_state(
        torch.where(reset[:, None], tab["ref_sens"][rows], sens),
        torch.where(reset[:, None], tab["ref_joints"][rows], joints),
        c.num_bodies, c.num_sites, c.num_joints)
    out.update(joint_pos=joint_pos, joint_vel=joint_vel, body_pos=body_pos, body_quat=body_quat,
               body_lin_vel=body_lin_vel, body_ang_vel=body_ang_vel, body_rot=body_rot,
               site_rot=site_rot, site_pos=site_pos, site_vel=site_vel, contacts=contacts)
    # alignment: identity after a reset, the robot's anchor for a chained motion
    ab = e.align_body
    first = tab["ref_offset"][skill]
    rot, t, yaw = align_to(body_pos[:, ab], body_rot[:, ab], tab["ref_body_pos"][first, ab],
                           tab["ref_body_rot"][first, ab])
    eye = torch.eye(3, device=rot.device).expand(n, 3, 3)
    align_rot = torch.where(reset[:, None, None], eye,
                            torch.where(due[:, None, None], rot, st["align_rot"]))
    align_pos = torch.where(reset[:, None], torch.zeros_like(t),
                            torch.where(due[:, None], t, st["align_pos"]))
    align_yaw = torch.where(reset, torch.zeros_like(yaw), torch.where(due, yaw, st["align_yaw"]))
    out.update(align_rot=align_rot, align_pos=align_pos, align_yaw=align_yaw)
    # per-episode randomisation and buffers of the reset envs
    rm = reset[:, None]
    bias = (u[:, 4:4 + c.num_joints] * 2 - 1) * e.encoder_bias
    out["encoder_bias"] = torch.where(rm, bias, st["encoder_bias"])
    out["action"] = torch.where(rm, torch.zeros_like(st["action"]), st["action"])
    out["prev_action"] = torch.where(rm, torch.zeros_like(st["action"]), st["prev_action"])
    out["episode_length_buf"] = torch.where(reset, torch.zeros_like(st["episode_length_buf"]),
                                            st["episode_length_buf"])
    out["push_timer"] = torch.where(reset, e.push_lo + (e.push_hi - e.push_lo) * u[:, 3],
                                    st["push_timer"])
    out["explicit_goal"] = st["explicit_goal"] & ~reset
    out["hold"] = st["hold"] & ~reset
    # a new motion's outcome record
    out["motion_start"] = torch.where(new, step_idx, st["motion_start"])
    out["min_dist"] = torch.where(new, torch.full_like(st["min_dist"], float("inf")),
                                  st["min_dist"])
    out["contact_dist"] = torch.where(new, torch.full_like(st["min_dist"], float("nan")),
                                      st["contact_dist"])
    out["contact_seen"] = st["contact_seen"] & ~new
    out["fallen"] = st["fallen"] & ~new
    # goals
    goal, out["goal_cursor"] = take_goals(tab["goal_bank"], st["goal_cursor"], skill, new)
    goals_low = torch.any(out["goal_cursor"] > tab["goal_bank"].shape[1] - n)
    fresh = goal_frame(goal, skill, align_rot, align_pos, tab["nominal_pos"], tab["t_contact0"],
                       tab["win_lo0"], tab["win_hi0"])
    for name, value in fresh.items():
        old = st[name]
        out[name] = torch.where(new.view(-1, *([1] * (old.dim() - 1))), value, old)
    link_pos = link_state(site_pos, site_vel, site_rot, tab["skill_site"][skill])[0]
    out["prev_link_pos"] = torch.where(rm, link_pos, st["prev_link_pos"])
    return {**finish(out, u, tab, c, e), "rows": rows, "goals_low": goals_low, "log": log}


def finish(st: dict[str, torch.Tensor], u: torch.Tensor, tab: dict[str, torch.Tensor],
           c: StepConsts, e: EventConsts) -> dict[str, torch.Tensor]:
    """The end of a step or of resets: the observations and the next step's controls."""
    actor, critic = observe(
        st["body_pos"], st["body_rot"], st["body_lin_vel"], st["body_ang_vel"],
        st["joint_pos"], st["joint_vel"], st["step_idx"], st["pause"], st["skill"],
        tab["ref_offset"], tab["ref_length"], tab["ref_vec"], tab["ref_body_rot"],
        tab["ref_joint"], st["align_rot"], st["align_pos"], st["win_lo"], st["win_hi"],
        st["t_contact"], tab["onehot"], st["target_pos"], st["target_dir"], st["target_axis"],
        st["target_offset"], st["encoder_bias"], tab["default_joint_pos"], st["action"], c)
    ctl = controls(st, u, tab, c, e)
    if c.push:
        st = {**st, "push_timer": ctl.pop("push_timer")}
    return {"st": st, "actor": actor, "critic": critic, **ctl}


def events(sens: torch.Tensor, state: torch.Tensor, packed: tuple[torch.Tensor, ...],
           glob: dict[str, torch.Tensor], reset: torch.Tensor, due: torch.Tensor,
           fail: torch.Tensor, force_skill: torch.Tensor, force_step: torch.Tensor,
           u: torch.Tensor, tables: tuple[torch.Tensor, ...], tkey: str, c: StepConsts,
           e: EventConsts) -> dict[str, Any]:
    """``apply_events`` on the packed state (TaskEnv's resets outside a step, compiled)."""
    tab = table_views(tables, tkey)
    ev = apply_events(sens, state, unpack(packed, glob, c), reset, due, fail, force_skill,
                      force_step, u, tab, c, e)
    ev["packed"], ev["glob"] = pack(ev.pop("st"), c)
    return ev


class Kernels:
    """The functions above, eager or compiled; a compiled one that fails (no C++ compiler,
    an unsupported build) falls back to a plainer compile, then to its eager self, with a
    warning.

    Compiled graphs are specialised on their inputs' shapes and on the ``StepConsts`` values,
    so every environment size or configuration adds a graph to each function's cache; the
    cache limit is raised so that a long-lived worker that trains many jobs keeps compiled
    code (dynamo's default of 8 would quietly fall back to eager after a few envs)."""

    # the step's fused call, the resets TaskEnv also makes alone (reset_all, set_goals), and
    # the parts it calls for tests and evaluation; on the CPU ``step`` is compiled ahead of
    # time (``AotStep``) and these compiled functions are its fallback
    NAMES = ("step", "events", "read_state", "reference_world", "observe")
    # the same on named (unpacked) state and tables, for the eager path
    EAGER = ("step_named", "apply_events")
    # compiled with inductor's C++ wrapper: the per-call bookkeeping of these large graphs
    # (~60 buffers, ~150 views and checks at 16 envs) runs in C++ instead of Python, ~100 us a
    # call less when warm, more after the physics has evicted the caches; the first compile
    # takes ~35 s longer (then cached on disk). Without a working C++ toolchain: Python wrapper.
    CPP_WRAPPER = ("step", "events")
    RECOMPILE_LIMIT = 64

    def __init__(self, compile: bool) -> None:
        if compile:
            cfg = torch._dynamo.config
            cfg.recompile_limit = max(cfg.recompile_limit, self.RECOMPILE_LIMIT)
            cfg.accumulated_recompile_limit = max(cfg.accumulated_recompile_limit,
                                                  4 * self.RECOMPILE_LIMIT)
        self.packed = compile  # TaskEnv keeps its state packed for the compiled functions
        self._eager: set[str] = set()  # compiled functions that fell back to eager code
        for name in self.NAMES:
            fn = globals()[name]
            setattr(self, name, self._compiled(name, fn) if compile else fn)
        for name in self.EAGER:
            setattr(self, name, globals()[name])
        if compile:
            self._jit_step = self.step
            self._aot: AotStep | None = None
            self._aot_failed = False
            self.step = self._step_ahead_of_time

    @property
    def step_path(self) -> str:
        """How ``step`` ran (after the first one): "aot" (AOTInductor), "jit"
        (``torch.compile``) or "eager"."""
        if not self.packed or "step" in self._eager:
            return "eager"
        return "aot" if self._aot is not None else "jit"

    def _step_ahead_of_time(self, sens: torch.Tensor, state: torch.Tensor,
                            packed: tuple[torch.Tensor, ...], glob: dict[str, torch.Tensor],
                            action: torch.Tensor, u: torch.Tensor,
                            tables: tuple[torch.Tensor, ...], tkey: str, c: StepConsts,
                            e: EventConsts) -> dict[str, Any]:
        """``step`` through its AOTInductor build for these constants (built, or loaded from
        the disk cache, on the first call); the just-in-time compiled ``step`` where that is
        not possible (not on the CPU, no C++ toolchain)."""
        aot = self._aot
        if aot is None or not aot.serves(tkey, c, e):
            aot = None
            if not self._aot_failed and sens.device.type == "cpu":
                try:
                    aot = self._aot = AotStep((sens, state, packed, glob, action, u, tables),
                                              tkey, c, e)
                except Exception as exc:  # noqa: BLE001 - any export/compile failure
                    self._aot_failed = True
                    log.warning("ahead-of-time compile of the step failed (%s); using "
                                "torch.compile", exc)
            if aot is None:
                return self._jit_step(sens, state, packed, glob, action, u, tables, tkey, c, e)
        return aot(sens, state, packed, glob, action, u, tables)

    def _compiled(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        tries = [{"cpp_wrapper": True}, {}] if name in self.CPP_WRAPPER else [{}]
        compiled = [torch.compile(fn, dynamic=False, options=o) for o in tries]

        def call(*args: Any) -> Any:
            while compiled:
                try:
                    return compiled[0](*args)
                except Exception as exc:  # noqa: BLE001 - any compiler failure: next option
                    log.warning("torch.compile of %s with %s failed (%s); %s", name,
                                tries[len(tries) - len(compiled)], exc,
                                "trying without it" if len(compiled) > 1 else "running eagerly")
                    compiled.pop(0)
            self._eager.add(name)
            return fn(*args)

        return call


def _source_hash() -> str:
    """The source this process traces the step from, read at import (a file edited later
    must not name a package built from the code loaded before)."""
    from skills.env import math as env_math

    h = hashlib.sha256()
    for module in (__file__, R.__file__, env_math.__file__):
        h.update(Path(module).read_bytes())
    return h.hexdigest()


_SOURCE_HASH = _source_hash()


class AotStep:
    """``step`` for one environment's shapes and constants, compiled ahead of time with
    AOTInductor and called through its C++ runner with a flat list of 14 tensors.

    ``torch.compile``'s call path costs ~240 us more a step on 16 envs (dynamo's cache lookup
    and guards, the compiled region, the wrapper's bookkeeping), a third of the task's whole
    per-step cost. The package is cached on disk (``cache_dir``), keyed by everything the
    graph depends on: the torch version, the source of the kernels, the constants, the table
    layout and the input shapes, so a worker builds it once per env configuration (~1 min).
    """

    def __init__(self, example: tuple[Any, ...], tkey: str, c: StepConsts,
                 e: EventConsts) -> None:
        self.tkey, self.c, self.e = tkey, c, e
        glob = example[3]
        example = (*example[:3], {k: glob[k] for k in GLOBAL_FIELDS}, *example[4:])
        flat, in_spec = pytree.tree_flatten((example, {}))
        path = self.cache_dir() / f"step-{self.key(flat, tkey, c, e)}.pt2"
        if not path.is_file():
            self._build(example, tkey, c, e, path)
        with warnings.catch_warnings():  # torch's own spec loading warns of its deprecations
            warnings.simplefilter("ignore", FutureWarning)
            loader = torch._inductor.aoti_load_package(str(path)).loader
            stored_in, stored_out = (pytree.treespec_loads(s) for s in loader.get_call_spec())
        if stored_in != in_spec:
            raise RuntimeError(f"the cached step {path} takes other inputs; delete it")
        self._run = loader.run
        self._out_spec = stored_out
        self._strides = [t.stride() for t in flat]

    @staticmethod
    def cache_dir() -> Path:
        from torch._inductor.runtime.cache_dir_utils import cache_dir

        return Path(os.environ.get("STUDIO_AOT_CACHE", Path(cache_dir()) / "studio_aot"))

    @staticmethod
    def key(flat: list[Any], tkey: str, c: StepConsts, e: EventConsts) -> str:
        h = hashlib.sha256(torch.__version__.encode())
        h.update(_SOURCE_HASH.encode())
        h.update(repr((tkey, c, e)).encode())
        h.update(repr([(tuple(t.shape), t.stride(), t.dtype) for t in flat]).encode())
        return h.hexdigest()[:24]

    @staticmethod
    def _build(example: tuple[Any, ...], tkey: str, c: StepConsts, e: EventConsts,
               path: Path) -> None:
        """Export ``step`` with the constants bound, compile it, and move the package into
        place in one rename (concurrent builders of one key leave one good file)."""

        class Step(torch.nn.Module):
            def forward(self, sens, state, packed, glob, action, u, tables):  # noqa: ANN001
                return step(sens, state, packed, glob, action, u, tables, tkey, c, e)

        def plain(x: Any) -> Any:
            """Copies that are not inference tensors (export traces outside inference mode)
            with the inputs' strides: the sensor and state blocks are column slices of the
            backend's arrays, and the compiled code indexes with the strides it was built for
            (``clone`` would make them contiguous)."""
            return pytree.tree_map(
                lambda t: torch.empty_strided(t.shape, t.stride(), dtype=t.dtype).copy_(t), x)

        path.parent.mkdir(parents=True, exist_ok=True)
        with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # torch's own deprecations
            program = torch.export.export(Step(), plain(example), strict=False)
            fd, tmp = tempfile.mkstemp(suffix=".pt2", dir=path.parent)
            os.close(fd)
            try:
                torch._inductor.aoti_compile_and_package(program, package_path=tmp)
                os.chmod(tmp, 0o644)
                os.replace(tmp, path)
            finally:
                if os.path.exists(tmp):
                    os.unlink(tmp)

    def serves(self, tkey: str, c: StepConsts, e: EventConsts) -> bool:
        return c is self.c and e is self.e and tkey == self.tkey

    def __call__(self, sens: torch.Tensor, state: torch.Tensor,
                 packed: tuple[torch.Tensor, ...], glob: dict[str, torch.Tensor],
                 action: torch.Tensor, u: torch.Tensor,
                 tables: tuple[torch.Tensor, ...]) -> dict[str, Any]:
        flat = [sens, state, *packed, *(glob[k] for k in GLOBAL_FIELDS), action, u, *tables]
        # the runner does not check its inputs: other strides than it was built for (the
        # sensor and state blocks are column slices) would be read wrongly
        if [t.stride() for t in flat] != self._strides:
            raise RuntimeError(f"step inputs have strides {[t.stride() for t in flat]}, "
                               f"built for {self._strides}")
        return pytree.tree_unflatten(self._run(flat), self._out_spec)
