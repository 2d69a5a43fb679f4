"""The per-step task math as pure functions of batched tensors (no state, no Python per env).

``TaskEnv.step`` makes one call after the physics, ``step``: the step context, the declared
reward / termination / outcome terms on it, the resets and new chained motions of the step
(masked over all envs), the observation terms and what the next physics step needs besides
the action (``controls``). Before the physics only ``targets = base + scale * action`` is left.
The state is a dict of named tensors (``TASK_FIELDS`` and the sensor blocks' fields); the
terms are the ``Term`` tuples of ``StepConsts``. Being pure, ``step`` can be compiled
(``skills.env.compiled``), which packs the state into flat tensors around it: term authors
never see that. ``docs/environment.md`` describes the context keys.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import torch

from skills.env import objects
from skills.env.math import aim_weight, mm, quat_mul, relative_yaw, yaw_mat
from skills.env.rewards import closest_approach, segment_distance
from skills.env.schema import BlockSpec, SensorLayout, read_blocks
from skills.env.schema import state_fields as sensor_fields
from skills.env.terms import Context, Term
from skills.skill import LINK_AXIS


def read_state(sens: torch.Tensor, joints: torch.Tensor, blocks: BlockSpec,
               num_joints: int) -> dict[str, torch.Tensor]:
    """Float64 sensor block [N, size] and joint state [N, 2J] -> the float32 state fields
    read from the physics: joint pos/vel and every sensor block's fields (``schema``)."""
    joints = joints.to(torch.float32)
    return {"joint_pos": joints[:, :num_joints], "joint_vel": joints[:, num_joints:],
            **read_blocks(sens.to(torch.float32), blocks)}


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


def skill_link(state: dict[str, torch.Tensor], skill: torch.Tensor,
               tab: dict[str, torch.Tensor], with_object: bool
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Each env's interaction link: its skill's site or, for a skill whose link is the object
    (``skills.skill.OBJECT_LINK``: a target for the ball, say its apex), the object."""
    pos, vel, axis = link_state(state["site_pos"], state["site_lin_vel"], state["site_rot"],
                                tab["skill_site"][skill])
    if not with_object:
        return pos, vel, axis
    on = tab["link_is_object"][skill][:, None]
    return (torch.where(on, state["object_pos"][:, 0], pos),
            torch.where(on, state["object_lin_vel"][:, 0], vel),
            torch.where(on, state["object_rot"][:, 0, :, LINK_AXIS], axis))


class StepConsts(NamedTuple):
    """What the fused step needs besides tensors (fixed for one environment; plain values and
    the bound terms, which a compiled graph specialises on)."""

    num_joints: int
    anchor: int
    fixed: bool
    residual: bool
    push: bool
    chain: bool
    step_dt: float
    decimation: int
    target_lead: bool  # residual targets carry the target offset's joint offset
    # s: its fade in before the target time and out after the window (also the context's
    # ``aim_weight``, how far the link's termination height follows the target)
    target_lead_ramp: float
    target_lead_drift: bool  # less the root's drift from the reference
    lead_body: int  # the root body's index (the anchor where the root is not sensed)
    max_episode_length: int
    ttc_clip: float
    chain_pause: int
    blocks: BlockSpec
    object: bool  # the scene has a free object (skills.env.objects)
    rewards: tuple[Term, ...]
    terminations: tuple[Term, ...]
    observations: tuple[tuple[str, tuple[Term, ...]], ...]
    outcomes: tuple[Term, ...]


# --- the per-env state ------------------------------------------------------------------------
# Per-env shapes use J (joints), R (reward terms) and the blocks' count symbols (B bodies,
# S sites); ``terms`` and ``episode_sums`` are [R, N] (term-major). The sensor blocks add
# their fields (``schema.state_fields``). The initial value is 0 unless given.

F32, I64, BOOL = 0, 1, 2
TASK_FIELDS: tuple[tuple[str, int, tuple[Any, ...], Any], ...] = (
    ("align_pos", F32, (3,), 0.0), ("align_rot", F32, (3, 3), "eye"),
    ("align_yaw", F32, (), 0.0),  # heading-only alignment of the reference (re-anchoring)
    ("target_pos", F32, (3,), 0.0), ("target_dir", F32, (3,), 0.0),
    ("target_axis", F32, (3,), 0.0),
    ("target_offset", F32, (3,), 0.0),  # target - nominal, motion coordinates
    ("t_contact", F32, (), 0.0), ("win_lo", F32, (), 0.0), ("win_hi", F32, (), 0.0),
    ("action", F32, ("J",), 0.0), ("prev_action", F32, ("J",), 0.0),
    ("encoder_bias", F32, ("J",), 0.0), ("push_timer", F32, (), 0.0),
    # the outcome of the current motion
    ("min_dist", F32, (), float("inf")), ("contact_dist", F32, (), float("nan")),
    ("prev_link_pos", F32, (3,), 0.0), ("step_dist", F32, (), 0.0),
    ("joint_pos", F32, ("J",), 0.0), ("joint_vel", F32, ("J",), 0.0),
    ("terms", F32, ("R",), 0.0), ("episode_sums", F32, ("R",), 0.0),
    ("skill", I64, (), 0), ("step_idx", I64, (), 0), ("pause", I64, (), 0),
    ("episode_length_buf", I64, (), 0), ("motion_start", I64, (), 0),
    ("explicit_goal", BOOL, (), False),
    ("hold", BOOL, (), False),  # explicit goal, motion done
    ("contact_seen", BOOL, (), False), ("fallen", BOOL, (), False),
    # the object's accumulators of the current motion (skills.env.objects.accumulate)
    ("obj_max_z", F32, (), float("-inf")), ("obj_valid_steps", F32, (), 0.0),
)
TERM_MAJOR = ("terms", "episode_sums")
# state that is not per env (failure bins, goal-block cursors, the step's mean terms, how many
# envs each declared termination ended this step)
GLOBAL_FIELDS = ("bin_fail", "goal_cursor", "term_means", "termination_hits")
GROUP_DTYPES = (torch.float32, torch.int64, torch.bool)


def state_fields(layout: SensorLayout, num_joints: int, num_terms: int
                 ) -> tuple[tuple[str, int, tuple[int, ...], Any], ...]:
    """Every per-env state field with its dtype group, concrete shape and initial value."""
    dims = {"J": num_joints, "R": num_terms}
    out = [(name, group, tuple(dims.get(d, d) for d in shape), init)
           for name, group, shape, init in TASK_FIELDS]
    out.extend((name, F32, shape, 0.0) for name, shape in sensor_fields(layout))
    return tuple(out)


def initial_state(fields: tuple[tuple[str, int, tuple[int, ...], Any], ...], n: int,
                  device: torch.device) -> dict[str, torch.Tensor]:
    out = {}
    for name, group, shape, init in fields:
        dtype = GROUP_DTYPES[group]
        if init == "eye":
            t = torch.eye(shape[0], dtype=dtype, device=device).repeat(n, 1, 1)
        else:
            t = torch.full((n, *shape), init, dtype=dtype, device=device)
        out[name] = t.transpose(0, 1).contiguous() if name in TERM_MAJOR else t
    return out


def step_context(st: dict[str, torch.Tensor], robot: dict[str, torch.Tensor],
                 step_idx: torch.Tensor, pause: torch.Tensor, action: torch.Tensor,
                 tab: dict[str, torch.Tensor], c: StepConsts) -> Context:
    """What the reward, termination and outcome terms see after the physics: the robot state
    read from it, the reference at the new step moved by the env's alignment (and around the
    robot's anchor), the interaction link, the window, the target and its distances."""
    a = c.anchor
    skill = st["skill"]
    rows = ref_rows(step_idx, skill, tab["ref_offset"], tab["ref_length"])
    r_pos, r_rot, r_lin, r_ang = reference_world(tab["ref_vec"][rows], tab["ref_body_rot"][rows],
                                                 st["align_rot"], st["align_pos"],
                                                 robot["body_pos"].shape[1])
    rel_pos, rel_rot = relative_reference(robot["body_pos"], robot["body_rot"], r_pos, r_rot, a)
    link_pos, link_vel, link_axis = skill_link(robot, skill, tab, c.object)
    t = step_idx.to(torch.float32) * c.step_dt
    win = in_window(t, st["win_lo"], st["win_hi"], pause)
    # a fast link moves several cm per policy step: use the path since the last step
    step_dist = segment_distance(st["prev_link_pos"], link_pos, st["target_pos"])
    ref_joint = tab["ref_joint"][rows]
    ctx: Context = dict(st)
    ctx.update(robot)
    if c.object:
        ctx.update(objects.object_context(robot, rows, skill, st, tab))
    ctx.update(
        ref_joint_pos=ref_joint[:, :c.num_joints], ref_joint_vel=ref_joint[:, c.num_joints:],
        step_idx=step_idx, pause=pause, t=t, in_window=win, action=action,
        aim_weight=aim_weight(t, st["t_contact"], st["win_hi"], c.target_lead_ramp),
        prev_action=st["action"], anchor_pos=robot["body_pos"][:, a],
        anchor_rot=robot["body_rot"][:, a], ref_body_pos=r_pos, ref_body_rot=r_rot,
        ref_body_lin_vel=r_lin, ref_body_ang_vel=r_ang, ref_anchor_pos=r_pos[:, a],
        ref_anchor_rot=r_rot[:, a], rel_ref_body_pos=rel_pos, rel_ref_body_rot=rel_rot,
        link_pos=link_pos, link_vel=link_vel, link_axis=link_axis, step_dist=step_dist,
        best=closest_approach(st["min_dist"], step_dist, win),
        reward_scale=tab["reward_scale"][skill], joint_mid=tab["joint_mid"],
        joint_half=tab["joint_half"], joint_limited=tab["joint_limited"], ee_body=tab["ee_body"],
        link_ee=tab["link_ee"])
    return ctx


def evaluate_terms(terms: tuple[Term, ...], ctx: Context) -> list[torch.Tensor]:
    return [t(ctx) for t in terms]


def observation_context(st: dict[str, torch.Tensor], tab: dict[str, torch.Tensor],
                        c: StepConsts) -> Context:
    """What the observation terms see: the state, the reference rows of this and the next
    step moved by the alignment, the time to contact and the window flag."""
    step_idx, skill = st["step_idx"], st["skill"]
    rows = ref_rows(step_idx, skill, tab["ref_offset"], tab["ref_length"])
    nxt = ref_rows(step_idx + 1, skill, tab["ref_offset"], tab["ref_length"])
    t = step_idx.to(torch.float32) * c.step_dt
    a = c.anchor
    align_rot = st["align_rot"]
    ref_joint = tab["ref_joint"][nxt]
    ctx: Context = dict(st)
    if c.object:
        ctx.update(objects.object_context(st, rows, skill, st, tab))
    ctx.update(
        anchor_pos=st["body_pos"][:, a], anchor_rot=st["body_rot"][:, a],
        anchor_lin_vel=st["body_lin_vel"][:, a], anchor_ang_vel=st["body_ang_vel"][:, a],
        ref_anchor_pos=mm(align_rot, tab["ref_vec"][rows, a][:, :, None])[..., 0]
        + st["align_pos"],
        ref_anchor_rot=mm(align_rot, tab["ref_body_rot"][rows, a]),
        ref_joint_pos_next=ref_joint[:, :c.num_joints],
        ref_joint_vel_next=ref_joint[:, c.num_joints:],
        time_to_contact=(st["t_contact"] - t).clamp(-c.ttc_clip, c.ttc_clip),
        in_window=in_window(t, st["win_lo"], st["win_hi"], st["pause"]),
        skill_onehot=tab["onehot"][skill], default_joint_pos=tab["default_joint_pos"])
    return ctx


def observe(st: dict[str, torch.Tensor], tab: dict[str, torch.Tensor],
            c: StepConsts) -> dict[str, torch.Tensor]:
    """Every observation group: its declared terms concatenated in order (a term declared
    alike in several groups, as the critic repeats the actor's, is computed once)."""
    ctx = observation_context(st, tab, c)
    done: dict[Term, torch.Tensor] = {}
    out = {}
    for group, terms in c.observations:
        parts = []
        for t in terms:
            if t not in done:
                done[t] = t(ctx)
            parts.append(done[t])
        out[group] = torch.cat(parts, dim=-1)
    return out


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


def root_drift(st: dict[str, torch.Tensor], rows: torch.Tensor, tab: dict[str, torch.Tensor],
               body: int) -> torch.Tensor:
    """[N, 3] how far the robot's ``body`` (its root) is from the aligned reference's, in
    motion coordinates (the alignment undone: R^T (p - t) - p_ref)."""
    here = torch.einsum("nji,nj->ni", st["align_rot"], st["body_pos"][:, body] - st["align_pos"])
    return here - tab["ref_body_pos"][rows, body]


def lattice_offsets(grid: torch.Tensor, lo: torch.Tensor, step: torch.Tensor,
                    skill: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
    """[N, J] the joint offsets of ``skills.env.target_lead``'s lattice [K, G, G, G, J] at
    each env's target offset [N, 3], trilinear between the 8 lattice points around it
    (outside the lattice: its nearest face)."""
    g = grid.shape[1]
    x = ((offset - lo[skill]) / step[skill].clamp(min=1e-9)).clamp(0.0, g - 1.0)
    i0 = x.floor().clamp(max=g - 2.0)
    f = x - i0
    i0 = i0.to(torch.long)
    out = torch.zeros(offset.shape[0], grid.shape[-1], dtype=grid.dtype, device=grid.device)
    for corner in range(8):
        d = [(corner >> a) & 1 for a in range(3)]
        w = torch.ones_like(f[:, 0])
        for a in range(3):
            w = w * (f[:, a] if d[a] else 1.0 - f[:, a])
        out = out + w[:, None] * grid[skill, i0[:, 0] + d[0], i0[:, 1] + d[1], i0[:, 2] + d[2]]
    return out


def target_lead(st: dict[str, torch.Tensor], t: torch.Tensor, tab: dict[str, torch.Tensor],
                ramp: float, offset: torch.Tensor) -> torch.Tensor:
    """[N, J] the joint offset that moves each env's link by ``offset`` [N, 3] (the target's
    offset from the nominal contact, less the root's drift): the skill's lattice at it,
    weighted 0 -> 1 over a raised cosine in the ``ramp`` s before the target time, 1 until
    the window closes, back to 0 over ``ramp`` s after it."""
    w = aim_weight(t, st["t_contact"], st["win_hi"], ramp)
    return w[:, None] * lattice_offsets(tab["lead_grid"], tab["lead_lo"], tab["lead_step"],
                                        st["skill"], offset)


def controls(st: dict[str, torch.Tensor], u: torch.Tensor, tab: dict[str, torch.Tensor],
             c: StepConsts, e: EventConsts) -> dict[str, torch.Tensor]:
    """What the next physics step needs besides the action, computed at the end of a step
    (so that ``TaskEnv.step`` turns the policy's action into PD targets with one op): the
    target base (the next reference frame in residual mode plus its lead, ``ref_lead``:
    kd / kp times its velocity, and the inverse-dynamics torque / kp with
    ``torque_feedforward``, and the target's joint offset with ``target_feedforward``; else
    the default pose; less the encoder bias), the pinned root's
    substep poses (fixed root) and the pushes that are due (their velocity change; the timers
    restart)."""
    step_idx, skill = st["step_idx"], st["skill"]
    nxt = ref_rows(step_idx + 1, skill, tab["ref_offset"], tab["ref_length"])
    if c.residual:  # ref_lead: zero without EnvConfig's velocity / torque feedforward
        base = tab["ref_joint"][nxt][:, :c.num_joints] + tab["ref_lead"][nxt]
    else:
        base = tab["default_joint_pos"]
    if c.target_lead:
        offset = st["target_offset"]
        if c.target_lead_drift:  # the link rides on the root: aim from where the root is
            now = ref_rows(step_idx, skill, tab["ref_offset"], tab["ref_length"])
            offset = offset - root_drift(st, now, tab, c.lead_body)
        base = base + target_lead(st, (step_idx + 1).to(torch.float32) * c.step_dt, tab,
                                  c.target_lead_ramp, offset)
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


def outcome_context(ctx: Context, bad: torch.Tensor, contact_dist: torch.Tensor,
                    motion_start: torch.Tensor, c: StepConsts) -> Context:
    """The outcome terms' context: the step's (extended in place) with the fall flag, the
    distance at the contact time and the motion's start time."""
    ctx.update(bad=bad, contact_dist=contact_dist,
               t_start=motion_start.to(torch.float32) * c.step_dt)
    return ctx


def _checked(kind: str, t: Term, ctx: Context, n: int) -> torch.Tensor:
    """A term's value on a context, or a ValueError that names the term and the problem."""
    try:
        v = t(ctx)
    except KeyError as exc:
        raise ValueError(f"{kind} term {t.name!r} ({t.func.__qualname__}) reads {exc}, which "
                         f"the {kind} context does not have (docs/environment.md)") from exc
    except TypeError as exc:
        raise ValueError(f"{kind} term {t.name!r}: {exc} (parameters {dict(t.params)})") from exc
    if not isinstance(v, torch.Tensor) or v.dim() < 1 or v.shape[0] != n:
        shape = tuple(v.shape) if isinstance(v, torch.Tensor) else type(v).__name__
        raise ValueError(f"{kind} term {t.name!r} must return one value per env ([{n}, ...]), "
                         f"not {shape}")
    return v


def check_terms(sens: torch.Tensor, joints: torch.Tensor, st: dict[str, torch.Tensor],
                tab: dict[str, torch.Tensor], c: StepConsts
                ) -> tuple[list[int], dict[str, list[tuple[str, int]]]]:
    """Evaluate every declared term once on the current state, so that a term that reads a
    missing key or returns the wrong shape fails when the env is built, naming the term.
    Returns the width of each outcome (its columns in the outcome record) and the
    observation layout (each group's term names and sizes, what checkpoints store)."""
    n = sens.shape[0]
    robot = read_state(sens, joints, c.blocks, c.num_joints)
    ctx = step_context(st, robot, st["step_idx"], st["pause"], st["action"], tab, c)
    for t in c.rewards:
        if _checked("reward", t, ctx, n).shape != (n,):
            raise ValueError(f"reward term {t.name!r} must return [{n}]")
    for t in c.terminations:
        v = _checked("termination", t, ctx, n)
        if v.shape != (n,) or v.dtype != torch.bool:
            raise ValueError(f"termination term {t.name!r} must return [{n}] booleans")
    ctx = outcome_context(ctx, st["fallen"], st["contact_dist"], st["motion_start"], c)
    widths = [int(_checked("outcome", t, ctx, n).reshape(n, -1).shape[1]) for t in c.outcomes]
    octx = observation_context(st, tab, c)
    layout: dict[str, list[tuple[str, int]]] = {}
    for group, terms in c.observations:
        layout[group] = []
        for t in terms:
            v = _checked("observation", t, octx, n)
            if v.dim() != 2:
                raise ValueError(f"observation term {t.name!r} must return [{n}, d]")
            layout[group].append((t.name, int(v.shape[1])))
    return widths, layout


def advance(sens: torch.Tensor, joints: torch.Tensor, st: dict[str, torch.Tensor],
            action: torch.Tensor, tab: dict[str, torch.Tensor],
            c: StepConsts) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """The step's physics result turned into task state: advance the reference clock, read
    the state, evaluate the declared rewards and terminations, track the motion's outcome,
    decide dones and start the pause of the motions that end (chaining). Returns the new
    state and the step's results (reward, dones, bad, time_out, due, ended, and the outcome
    ``record`` of every env: skill, then the declared outcomes)."""
    episode_length = st["episode_length_buf"] + 1
    paused = st["pause"] > 0
    pause = torch.where(paused, st["pause"] - 1, st["pause"])
    step_idx = torch.where(paused, st["step_idx"], st["step_idx"] + 1)
    skill = st["skill"]
    robot = read_state(sens, joints, c.blocks, c.num_joints)
    ctx = step_context(st, robot, step_idx, pause, action, tab, c)
    terms = torch.stack(evaluate_terms(c.rewards, ctx))
    weighted = terms * tab["reward_weights"][:, None]
    bad = torch.zeros_like(ctx["in_window"])
    hits = evaluate_terms(c.terminations, ctx)
    for hit in hits:
        bad = bad | hit
    termination_hits = (torch.stack(hits).sum(dim=1).to(torch.float32) if hits
                        else st["termination_hits"])
    # the plain distance at the contact time
    t, target_pos, best = ctx["t"], st["target_pos"], ctx["best"]
    dist = torch.sqrt(torch.sum((ctx["link_pos"] - target_pos) ** 2, dim=-1))
    contact_seen = st["contact_seen"]
    at_contact = (t >= st["t_contact"]) & ~contact_seen & (pause == 0)
    time_out = episode_length >= c.max_episode_length
    ref_length = tab["ref_length"]
    length = ref_length[skill]
    hold, explicit_goal = st["hold"], st["explicit_goal"]
    active = (step_idx <= length - 1) & ~hold
    motion_end = (step_idx >= length - 1) & ~paused & active
    if not c.chain:
        time_out = time_out | (motion_end & ~explicit_goal)
    dones = bad | time_out
    ended = (motion_end | bad | time_out) & active
    if c.object:  # the record below reads this step's accumulators
        acc = objects.accumulate(st, ctx)
        ctx.update(acc)
    # the outcome of each motion that ends now (completed, fell or timed out)
    contact_dist = torch.where(at_contact, dist, st["contact_dist"])
    octx = outcome_context(ctx, bad, contact_dist, st["motion_start"], c)
    record = torch.cat([skill.to(torch.float32)[:, None]]
                       + [v.to(torch.float32).reshape(v.shape[0], -1)
                          for v in evaluate_terms(c.outcomes, octx)], dim=-1)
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
    out = dict(st)
    out.update(robot)
    out.update(
        episode_length_buf=episode_length, pause=pause, step_idx=step_idx, hold=hold,
        terms=terms, term_means=terms.mean(dim=1), termination_hits=termination_hits,
        episode_sums=st["episode_sums"] + weighted,
        step_dist=ctx["step_dist"], min_dist=best, prev_link_pos=ctx["link_pos"],
        contact_dist=contact_dist, contact_seen=contact_seen | at_contact,
        fallen=st["fallen"] | bad, prev_action=st["action"], action=action)
    if c.object:
        out.update(acc)
    if c.push:
        out["push_timer"] = st["push_timer"] - c.step_dt
    return out, {"reward": weighted.sum(dim=0), "dones": dones, "bad": bad,
                 "time_out": time_out, "due": due, "ended": ended, "record": record}


def step(sens: torch.Tensor, state: torch.Tensor, st: dict[str, torch.Tensor],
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
                 e: EventConsts) -> dict[str, Any]:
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
    robot = read_state(torch.where(reset[:, None], tab["ref_sens"][rows], sens),
                       torch.where(reset[:, None], tab["ref_joints"][rows], joints),
                       c.blocks, c.num_joints)
    out.update(robot)
    body_pos, body_rot = robot["body_pos"], robot["body_rot"]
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
    if c.object:
        out.update(objects.restart(new, st))
    # goals
    goal, out["goal_cursor"] = take_goals(tab["goal_bank"], st["goal_cursor"], skill, new)
    goals_low = torch.any(out["goal_cursor"] > tab["goal_bank"].shape[1] - n)
    fresh = goal_frame(goal, skill, align_rot, align_pos, tab["nominal_pos"], tab["t_contact0"],
                       tab["win_lo0"], tab["win_hi0"])
    for name, value in fresh.items():
        old = st[name]
        out[name] = torch.where(new.view(-1, *([1] * (old.dim() - 1))), value, old)
    link_pos = skill_link(robot, skill, tab, c.object)[0]
    out["prev_link_pos"] = torch.where(rm, link_pos, st["prev_link_pos"])
    return {**finish(out, u, tab, c, e), "rows": rows, "goals_low": goals_low, "log": log}


def finish(st: dict[str, torch.Tensor], u: torch.Tensor, tab: dict[str, torch.Tensor],
           c: StepConsts, e: EventConsts) -> dict[str, Any]:
    """The end of a step or of resets: the observations and the next step's controls."""
    obs = observe(st, tab, c)
    ctl = controls(st, u, tab, c, e)
    if c.push:
        st = {**st, "push_timer": ctl.pop("push_timer")}
    return {"st": st, "obs": obs, **ctl}
