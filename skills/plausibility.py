"""Is a motion physically trackable by a floating-base robot? A check run after reconstruction.

A retargeted motion can look right and still be impossible: feet that slide while carrying the
weight, a body held in the air, a centre of mass far outside the feet. A floating-base policy
trained on it falls, and training is the expensive place to find out. This check simulates the
robot in MuJoCo tracking the motion with its own PD servos (the gains and effort limits of the
training environment, as ``skills.env.backend.build_model`` sets them, their targets led as
training leads them: by the reference's velocity and by the stance torques, the joints' share
of moving the body with the soles on the floor carrying it) while a weak virtual spring-damper
on the root body (``xfrc_applied``) holds it near the reference, and measures per frame:

* the help the root needs: the spring's force relative to the robot's weight (a motion the
  robot can do needs little; a root lifted into the air needs the whole weight);
* whether the reference's centre of mass projects outside the support polygon of the feet on
  the floor (kinematics of the reference);
* whether feet on the floor slide in the reference (a stance foot must hold);
* the external force the motion itself needs, robot aside: MuJoCo's inverse dynamics of the
  reference (contacts off) gives the wrench on the root that moving the whole body this way
  takes; the part of it that the feet on the floor cannot push (forces inside a friction
  pyramid at the corners of their soles, by non-negative least squares) is help no controller
  can supply. The PD tracking's help also counts servos that cannot follow (a fast or deep
  move at the robot's gains); this one is the motion's physics alone;
* from the same inverse dynamics, with the floor's push on the stance soles, the joint
  torques the motion needs against the motors' effort limits: a release faster than the
  robot's waist and shoulder can move is a frame no policy follows, whatever its base; the
  sentence names the joints and suggests slowing those frames down (Mend: *Retime range*).

The verdict is "yes", "doubtful" or "no" with sentences saying which frames fail and why.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from typing import Any

import mujoco
import numpy as np
from scipy.optimize import nnls

from skills.contacts import runs
from skills.kinematics import joint_dof_indices, qpos_trajectory
from skills.motion import Motion, MotionError
from skills.plain import plain
from skills.retarget import soles_by_site
from skills.robots.base import Robot
from skills.robots.scene import FLOOR_GEOM, add_pd_servos, build_scene_spec
from skills.support import FOOT_HALF_WIDTH_M, footprint, outside

GRAVITY = 9.81


@dataclass
class PlausibilityConfig:
    """Thresholds and the virtual spring; the defaults suit 20-60 fps motions."""

    sim_dt: float = 0.005  # the training environment's physics step
    spring_support_m: float = 0.1  # root offset at which the spring carries the full weight
    spring_turn_rad: float = 0.5  # root tilt at which its torque tips the full weight
    damping_ratio: float = 0.5
    # PD servos at the reference sag under load (a squat's knees carry the body) where a
    # trained policy offsets its targets: the check adds the integral of the joint error with
    # this time constant, each offset capped where it asks for the joint's effort limit
    integral_s: float = 0.5
    help_doubtful: float = 0.25  # share of the body weight the root may need before doubt
    help_no: float = 0.5  # ... and before "no"
    smooth_s: float = 0.1  # help is averaged over this window (a landing's spike is not help)
    min_bad_s: float = 0.1  # a failure must last this long to count
    contact_height_m: float = 0.01  # a sole this close to the floor is on it
    stand_frames: int = 4  # ... and stands on it after this many frames in a row
    slip_doubtful_mps: float = 0.1  # a standing foot sliding this fast
    slip_no_mps: float = 0.25
    com_margin_m: float = 0.02  # outside the support polygon by more than this
    com_min_s: float = 0.3  # ... for this long (walking passes the COM between the feet)
    foot_half_width_m: float = FOOT_HALF_WIDTH_M  # the support polygon: soles this wide
    friction: float = 0.8  # the feet's friction pyramid for the external-force figure
    hover_max_m: float = 0.04  # a sole above the floor by contact_height_m to this ...
    hover_min_s: float = 0.3  # ... this long while another foot stands: hovering (a hint)
    hover_speed_mps: float = 0.2  # ... moving slower than this on average over hover_min_s
    # (not a step skimming the floor)
    # the servos also lead by the stance torques / kp (the training env's torque_feedforward
    # on a floating base): a soft knee under the body's weight holds where a policy trained
    # with that lead would hold it, and the root's help is what the floor cannot give
    torque_lead: bool = True


def _smooth(x: np.ndarray, n: int) -> np.ndarray:
    if n <= 1:
        return x
    return np.convolve(x, np.ones(n) / n, mode="same")


def _long_runs(mask: np.ndarray, min_len: int) -> list[tuple[int, int]]:
    return [(a, b) for a, b in runs(mask) if b - a + 1 >= min_len]


def _mask(rs: list[tuple[int, int]], n: int) -> np.ndarray:
    out = np.zeros(n, bool)
    for a, b in rs:
        out[a:b + 1] = True
    return out


def ranges_text(rs: list[tuple[int, int]]) -> str:
    """Frame ranges as a coach reads them: ``3-68, 71``."""
    return ", ".join(f"{a}-{b}" if b > a else f"{a}" for a, b in rs)


def reference_figures(robot: Robot, motion: Motion, model: mujoco.MjModel,
                      cfg: PlausibilityConfig) -> dict[str, np.ndarray]:
    """Per frame of the reference: feet on the floor [T, F], their soles' height [T, F] (m),
    their horizontal speed [T, F] (m/s) and that of the standing ones (``slip``), centre of
    mass outside the support polygon (m, NaN with no foot down)."""
    q = qpos_trajectory(robot, motion.root_pos.astype(float), motion.root_quat.astype(float),
                        motion.joint_pos.astype(float))
    data = mujoco.MjData(model)
    feet = soles_by_site(model, robot)
    floor = model.geom(FLOOR_GEOM).id
    T, F = len(q), len(robot.foot_sites)
    down = np.zeros((T, F), bool)
    height = np.zeros((T, F))
    xy = np.zeros((T, F, 2))
    com_out = np.full(T, np.nan)
    root = model.body(robot.root_body).id
    nq = q.shape[1]
    for t in range(T):
        data.qpos[:nq] = q[t]
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        corners = []
        for i, s in enumerate(robot.foot_sites):
            low = min((mujoco.mj_geomDistance(model, data, g, floor, 1.0, None)
                       for g in feet[s]), default=1.0)
            down[t, i] = low < cfg.contact_height_m
            height[t, i] = low
            xy[t, i] = data.site_xpos[model.site(s).id][:2]
            if down[t, i]:
                corners.append(footprint(data, model, s, cfg.foot_half_width_m))
        if corners:
            com_out[t] = outside(data.subtree_com[root][:2], np.concatenate(corners))
    speed = np.zeros((T, F))
    slip = np.zeros((T, F))
    if T > 1:
        speed[1:] = np.linalg.norm(np.diff(xy, axis=0), axis=-1) * motion.fps
        # a standing foot: on the floor for ``stand_frames`` frames in a row (a swinging foot
        # that skims the floor as it lands or lifts off is not standing on it)
        n = max(2, cfg.stand_frames)
        for i in range(F):
            standing = np.zeros(T, bool)
            for a, b in runs(down[:, i]):
                if b - a + 1 >= n:
                    standing[a + 1:b + 1] = True
            slip[:, i] = speed[:, i] * standing
    return {"down": down, "height": height, "speed": speed, "slip": slip, "com_out": com_out}


def finite_qvel_qacc(model: mujoco.MjModel, q: np.ndarray, fps: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """[T, nv] velocities and accelerations of a qpos trajectory by central differences
    (``mj_differentiatePos``: the free joint's rotation on the manifold)."""
    T, dt = len(q), 1.0 / fps
    qvel = np.zeros((T, model.nv))
    for t in range(T):
        a, b = max(0, t - 1), min(T - 1, t + 1)
        if b > a:
            mujoco.mj_differentiatePos(model, qvel[t], (b - a) * dt, q[a], q[b])
    qacc = np.zeros_like(qvel)
    for t in range(T):
        a, b = max(0, t - 1), min(T - 1, t + 1)
        if b > a:
            qacc[t] = (qvel[b] - qvel[a]) / ((b - a) * dt)
    return qvel, qacc



def inverse_frames(model: mujoco.MjModel, data: mujoco.MjData, q: np.ndarray, fps: float,
                   root_still: bool = False) -> Iterator[int]:
    """MuJoCo's inverse dynamics of a qpos trajectory, one frame at a time, contacts off:
    yields each frame index with ``data`` holding that frame's state and ``qfrc_inverse``.
    ``root_still``: the free joint's velocity and acceleration read as zero, as a mocap root
    moves (the training env's fixed root is placed, not driven: it carries no inertia)."""
    qvel, qacc = finite_qvel_qacc(model, q, fps)
    if root_still:
        qvel[:, :6] = 0.0
        qacc[:, :6] = 0.0
    flags = model.opt.disableflags
    model.opt.disableflags = flags | mujoco.mjtDisableBit.mjDSBL_CONTACT
    try:
        for t in range(len(q)):
            data.qpos[:q.shape[1]], data.qvel[:], data.qacc[:] = q[t], qvel[t], qacc[t]
            mujoco.mj_inverse(model, data)
            yield t
    finally:
        model.opt.disableflags = flags


def reference_torques(robot: Robot, motion: Motion, sim_dt: float, root_still: bool = False
                      ) -> np.ndarray:
    """[T, J] the joint torques that move the robot as ``motion`` does (Nm): MuJoCo's inverse
    dynamics on the training scene's model, contacts off, the root following the reference
    (``root_still``: placed frame by frame, as the training env's fixed root is, so its
    motion exerts no inertial forces on the limbs). With a floating root the stance legs'
    loads are missing."""
    model = sim_model(robot, PlausibilityConfig(sim_dt=sim_dt))
    data = mujoco.MjData(model)
    dof = joint_dof_indices(model, robot.joint_names)
    q = qpos_trajectory(robot, motion.root_pos.astype(float), motion.root_quat.astype(float),
                        motion.joint_pos.astype(float))
    tau = np.zeros((len(q), len(dof)))
    for t in inverse_frames(model, data, q, float(motion.fps), root_still):
        tau[t] = data.qfrc_inverse[dof]
    return tau


def friction_edges(mu: float) -> np.ndarray:
    """[4, 3] unit edges of the floor's friction pyramid (a sole corner pushes along a
    non-negative mix of them)."""
    edges = np.array([[mu * np.cos(a), mu * np.sin(a), 1.0] for a in np.arange(4) * np.pi / 2])
    return edges / np.linalg.norm(edges, axis=1, keepdims=True)


def floor_push_basis(data: mujoco.MjData, model: mujoco.MjModel, robot: Robot,
                     down_t: np.ndarray, edges: np.ndarray, half_width: float, root: int
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The floor's pushes available in one frame: [6, 4C] the root wrench (force, torque
    about the root) of a unit push along each friction edge at each of the C corners of the
    soles that are down, the corners [C, 3] (on the floor, z = 0) and each corner's foot body
    [C]. Empty when no foot is down."""
    corners, bodies = [], []
    for i, s in enumerate(robot.foot_sites):
        if down_t[i]:
            c = footprint(data, model, s, half_width)
            corners.append(np.column_stack([c, np.zeros(len(c))]))
            bodies += [int(model.site_bodyid[model.site(s).id])] * len(c)
    if not corners:
        return np.zeros((6, 0)), np.zeros((0, 3)), np.zeros(0, int)
    pts = np.concatenate(corners)
    arm = pts - data.xpos[root]
    torques = np.cross(arm[:, None, :], edges[None, :, :]).reshape(-1, 3)
    forces = np.broadcast_to(edges, (len(pts), len(edges), 3)).reshape(-1, 3)
    return np.concatenate([forces, torques], axis=1).T, pts, np.asarray(bodies)


def _root_wrench(data: mujoco.MjData, root: int) -> np.ndarray:
    """The free joint's share of the inverse dynamics as a world wrench about the root (its
    rotational coordinates are in the root's frame)."""
    R = data.xmat[root].reshape(3, 3)
    return np.concatenate([data.qfrc_inverse[0:3], R @ data.qfrc_inverse[3:6]])


@dataclass
class FloorDynamics:
    """The reference's inverse dynamics with the floor's push at the soles it has down, per
    frame (see ``floor_dynamics``)."""

    external_force: np.ndarray  # [T] root force the feet cannot push / body weight
    external_torque: np.ndarray  # [T] ... its torque / (weight x COM height)
    stance_torques: np.ndarray  # [T, J] joint torques with the floor's push on the soles (Nm)
    unsupported: np.ndarray  # [T] the root force left after the evenly spread push / weight


def floor_dynamics(robot: Robot, motion: Motion, model: mujoco.MjModel, down: np.ndarray,
                   cfg: PlausibilityConfig, spread: float = 0.05) -> FloorDynamics:
    """One pass of MuJoCo's inverse dynamics over the reference (contacts off), and per frame
    the floor's pushes at the corners of the soles ``down`` [T, F] (on the floor, z = 0,
    non-negative along the friction pyramid's edges). Twice: the pushes that best supply the
    root wrench (non-negative least squares), whose remainder is the external help the motion
    needs, robot aside (see the module doc); and the same spread as evenly as they can be
    (``spread``: a small ridge on their size, so two planted feet share the weight rather
    than one corner taking it), which come off every joint (``mj_applyFT``: through the
    corners' Jacobians) as the stance legs' load. A foot in the air carries only its own limb;
    what the floor cannot supply (a jump, a lean past the soles) stays on the root."""
    q = qpos_trajectory(robot, motion.root_pos.astype(float), motion.root_quat.astype(float),
                        motion.joint_pos.astype(float))
    T, nq = q.shape
    data = mujoco.MjData(model)
    root = model.body(robot.root_body).id
    weight = float(model.body_subtreemass[root]) * GRAVITY
    data.qpos[:nq] = q[0]
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    height = max(0.3, float(data.subtree_com[root][2]))
    edges = friction_edges(cfg.friction)
    dof = joint_dof_indices(model, robot.joint_names)
    out = FloorDynamics(np.zeros(T), np.zeros(T), np.zeros((T, len(dof))), np.zeros(T))
    floor = np.zeros(model.nv)
    no_torque = np.zeros(3)
    for t in inverse_frames(model, data, q, float(motion.fps)):
        qfrc = data.qfrc_inverse.copy()
        wrench = _root_wrench(data, root)
        rest, left = wrench, wrench
        A, pts, bodies = floor_push_basis(data, model, robot, down[t], edges,
                                          cfg.foot_half_width_m, root)
        if A.shape[1]:
            x, _ = nnls(A, wrench)
            rest = wrench - A @ x
            m = A.shape[1]
            x, _ = nnls(np.vstack([A, spread * np.eye(m)]), np.concatenate([wrench, np.zeros(m)]))
            left = wrench - A @ x
            push = (x.reshape(len(pts), len(edges))[:, :, None] * edges[None]).sum(axis=1)
            floor[:] = 0.0
            for p, b, f in zip(pts, bodies, push, strict=True):
                mujoco.mj_applyFT(model, data, f, no_torque, p, int(b), floor)
            qfrc -= floor
        out.stance_torques[t] = qfrc[dof]
        out.external_force[t] = float(np.linalg.norm(rest[:3])) / weight
        out.external_torque[t] = float(np.linalg.norm(rest[3:])) / (weight * height)
        out.unsupported[t] = float(np.linalg.norm(left[:3])) / weight
    return out


def stance_torques(robot: Robot, motion: Motion, sim_dt: float, spread: float = 0.05
                   ) -> tuple[np.ndarray, np.ndarray]:
    """[T, J] the joint torques that move a floating-base robot as ``motion`` does, the
    stance legs' load included (Nm; ``floor_dynamics`` on the training scene, the soles the
    reference has within ``contact_height_m`` of the floor carrying it), and the root force
    the floor cannot supply per frame [T] over the body weight (the policy's to handle)."""
    cfg = PlausibilityConfig(sim_dt=sim_dt)
    model = sim_model(robot, cfg)
    down = reference_figures(robot, motion, model, cfg)["down"]
    dyn = floor_dynamics(robot, motion, model, down, cfg, spread)
    return dyn.stance_torques, dyn.unsupported


def _sim_model(robot: Robot, dt: float) -> mujoco.MjModel:
    """The scene with the training env's PD servos (``add_pd_servos``), built without the
    training environment, whose import costs a second (torch) on every reconstruct job."""
    spec = build_scene_spec(robot, timestep=dt)
    add_pd_servos(spec, robot)
    return spec.compile()


_sim_models: dict[tuple, mujoco.MjModel] = {}


def sim_model(robot: Robot, cfg: PlausibilityConfig) -> mujoco.MjModel:
    """The training scene's model (robot, floor, PD servos), cached per robot and step."""
    key = (robot.name + str(hash(robot.mjcf_xml)), cfg.sim_dt)
    if key not in _sim_models:
        _sim_models[key] = _sim_model(robot, cfg.sim_dt)
    return _sim_models[key]


def simulate_help(robot: Robot, motion: Motion, cfg: PlausibilityConfig,
                  lead_torques: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray, float]:
    """Track ``motion`` with the PD servos and the root spring; per frame the spring's mean
    force over the frame / the body weight, and its torque / (weight x COM height). Returns
    those and the robot's mass. The servos' targets are the reference, led by kd / kp times
    its velocity as in training, plus a slow, capped integral of the joint error
    (``integral_s``): the corrections a tracking policy learns. ``lead_torques`` [T, J] (Nm,
    the stance torques of ``floor_dynamics``): added as torque / kp, capped at the effort
    limit, as the training env's torque lead adds them.

    The spring is a force on the root body (``xfrc_applied``): full body weight at
    ``spring_support_m`` from the reference, critically damped for the whole robot's mass;
    its torque tips the weight at ``spring_turn_rad``, its angular damping capped for
    stability on the root body's own inertia (explicit at the training step).
    """
    model = sim_model(robot, cfg)
    data = mujoco.MjData(model)
    q_ref = qpos_trajectory(robot, motion.root_pos.astype(float), motion.root_quat.astype(float),
                            motion.joint_pos.astype(float))
    T, nq = q_ref.shape
    root = model.body(robot.root_body).id
    mass = float(model.body_subtreemass[root])
    weight = mass * GRAVITY
    data.qpos[:nq] = q_ref[0]
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    height = max(0.3, float(data.subtree_com[root][2]))
    kp = weight / cfg.spring_support_m
    kd = min(2.0 * cfg.damping_ratio * np.sqrt(kp * mass),
             0.5 * float(model.body_mass[root]) / cfg.sim_dt)
    kr = weight * height / cfg.spring_turn_rad
    kdr = min(2.0 * cfg.damping_ratio * np.sqrt(kr * mass * height ** 2 / 3.0),
              0.5 * float(model.body_inertia[root].min()) / cfg.sim_dt)
    jq = np.array([model.jnt_qposadr[model.joint(n).id] for n in robot.joint_names])
    dof = joint_dof_indices(model, robot.joint_names)
    data.qvel[:3] = motion.root_lin_vel[0]
    data.qvel[dof] = motion.joint_vel[0]
    lin_ref = motion.root_lin_vel.astype(float)
    ang_ref = motion.root_ang_vel.astype(float)
    sub = max(1, int(round(1.0 / (motion.fps * cfg.sim_dt))))
    force = np.zeros(T)
    torque = np.zeros(T)
    err = np.zeros(3)
    rot = np.zeros(9)
    bias = np.zeros(len(jq))
    gain = cfg.sim_dt / cfg.integral_s if cfg.integral_s > 0 else 0.0
    cap = np.asarray(robot.effort_limit, float) / np.asarray(robot.kp, float)
    # the training env's velocity lead (EnvConfig.velocity_feedforward): a PD on the
    # reference's velocity too, not damping toward rest
    lead = np.asarray(robot.kd, float) / np.asarray(robot.kp, float)
    qd_ref = motion.joint_vel.astype(float)
    effort = np.asarray(robot.effort_limit, float)
    tau_lead = (np.zeros((T, len(jq))) if lead_torques is None
                else np.clip(lead_torques, -effort, effort) / np.asarray(robot.kp, float))
    for t in range(T):
        nxt = q_ref[min(t + 1, T - 1)]
        f_sum, tau_sum = 0.0, 0.0
        for k in range(sub):
            a = k / sub
            target = (1 - a) * q_ref[t, jq] + a * nxt[jq]
            qd = (1 - a) * qd_ref[t] + a * qd_ref[min(t + 1, T - 1)]
            ff = (1 - a) * tau_lead[t] + a * tau_lead[min(t + 1, T - 1)]
            bias = np.clip(bias + gain * (target - data.qpos[jq]), -cap - ff, cap - ff)
            data.ctrl[:] = target + bias + lead * qd + ff
            p_ref = (1 - a) * q_ref[t, :3] + a * nxt[:3]
            f = kp * (p_ref - data.qpos[:3]) + kd * (lin_ref[t] - data.qvel[:3])
            mujoco.mju_subQuat(err, q_ref[t, 3:7], data.qpos[3:7])  # in the root's frame
            mujoco.mju_quat2Mat(rot, data.qpos[3:7])
            R = rot.reshape(3, 3)
            tau = kr * (R @ err) + kdr * (ang_ref[t] - R @ data.qvel[3:6])
            data.xfrc_applied[root, :3] = f
            data.xfrc_applied[root, 3:] = tau
            mujoco.mj_step(model, data)
            f_sum += float(np.linalg.norm(f))
            tau_sum += float(np.linalg.norm(tau))
        force[t] = f_sum / sub / weight
        torque[t] = tau_sum / sub / (weight * height)
    return force, torque, mass


def hover_hints(robot: Robot, ref: dict[str, np.ndarray], fps: float,
                cfg: PlausibilityConfig) -> list[str]:
    """Sentences naming the frames on which a sole hovers just above the floor (from
    ``contact_height_m`` to ``hover_max_m``), nearly still (``hover_speed_mps``), for
    ``hover_min_s`` or more while another foot stands (``reference_figures``' ``down``,
    ``height``, ``speed``): a recording whose root is a centimetre high, or a foot the
    retargeting lifted.
    Not a reason against the motion (a foot may really be held up), but the stance torques
    then put all the weight on the other leg: if it stands there, Mend's *Mark planted*
    puts it down."""
    out = []
    down, height = ref["down"], ref["height"]
    n = max(1, int(round(cfg.hover_min_s * fps)))
    for i, site in enumerate(robot.foot_sites):
        others = np.delete(down, i, axis=1).any(axis=1)
        still = _smooth(ref["speed"][:, i], n) < cfg.hover_speed_mps  # over hover_min_s
        hover = (height[:, i] >= cfg.contact_height_m) & (height[:, i] < cfg.hover_max_m)
        # a run of frames near the floor and nearly still, touching it now and then: one
        # stand to plant, if it hovers on hover_min_s of them while the other foot stands
        near = (height[:, i] < cfg.hover_max_m) & still & (others | down[:, i])
        rs = []
        for a, b in runs(near):
            up = np.flatnonzero(hover[a:b + 1] & others[a:b + 1])
            if len(up) >= n:  # from the first frame it hovers on to the last
                rs.append((a + int(up[0]), a + int(up[-1])))
        if rs:
            h = np.concatenate([height[a:b + 1, i][hover[a:b + 1]] for a, b in rs])
            out.append(f"the {site.replace('_', ' ')} hovers {100 * h.min():.1f}-"
                       f"{100 * h.max():.1f} cm above the floor on frames {ranges_text(rs)} "
                       "while the other foot carries the body: if it stands there, put it "
                       "down (Mend: Mark planted)")
    return out


MAX_CHECK_S = 120.0  # longer motions are not checked where they are stored (trim them first)


def summary(robot: Robot, motion: Motion) -> dict[str, Any]:
    """The check as stored with a motion (``meta["plausibility"]``, its report's
    ``plausibility``): the verdict, reasons, hints and figures, its config left out, as plain
    JSON. A motion it cannot judge gets the verdict ``unknown`` and the reason, never an
    error: the check is advice, the motion is kept."""
    if motion.duration_s > MAX_CHECK_S:
        return {"verdict": "unknown", "reasons": [
            f"not checked: {motion.duration_s:.0f} s is longer than the {MAX_CHECK_S:.0f} s "
            "the check runs on where a motion is stored (trim it)"], "frames_failing": []}
    try:
        result = check_motion(robot, motion)
    except Exception as exc:  # noqa: BLE001  advice on any motion, never a failed import
        return {"verdict": "unknown", "reasons": [f"not checked: {exc}"], "frames_failing": []}
    return plain({k: v for k, v in result.items() if k != "config"})


def check_motion(robot: Robot, motion: Motion, config: PlausibilityConfig | None = None
                 ) -> dict[str, Any]:
    """The plausibility verdict of ``motion`` on ``robot`` (see the module doc)."""
    cfg = config or PlausibilityConfig()
    if motion.robot != robot.name:
        raise MotionError(f"the motion is for robot {motion.robot!r}, not {robot.name!r}")
    if motion.num_frames < 2:
        raise MotionError("a plausibility check needs at least 2 frames")
    t0 = time.perf_counter()
    model = sim_model(robot, cfg)
    ref = reference_figures(robot, motion, model, cfg)
    dyn = floor_dynamics(robot, motion, model, ref["down"], cfg)
    force, torque, mass = simulate_help(robot, motion, cfg,
                                        dyn.stance_torques if cfg.torque_lead else None)
    ext_f, ext_t = dyn.external_force, dyn.external_torque
    # what the motors must give on a floating base: the stance legs carry the body
    effort = (np.abs(dyn.stance_torques)
              / np.maximum(np.asarray(robot.effort_limit, float), 1e-9))
    fps = float(motion.fps)
    n_smooth = max(1, int(round(cfg.smooth_s * fps)))
    external = np.maximum(_smooth(ext_f, n_smooth), _smooth(ext_t, n_smooth))
    n_bad = max(1, int(round(cfg.min_bad_s * fps)))
    help_ = np.maximum(_smooth(force, n_smooth), _smooth(torque, n_smooth))
    help_ = np.where(np.isfinite(help_), help_, 10.0)  # a simulation that blew up: no help holds
    slip = ref["slip"].max(axis=1) if ref["slip"].size else np.zeros(len(force))
    slip_s = _smooth(slip, n_smooth)
    com_out = np.nan_to_num(ref["com_out"], nan=0.0)
    no_foot = ~ref["down"].any(axis=1) if ref["down"].size else np.ones(len(force), bool)
    reasons: list[str] = []
    failing: list[tuple[int, int]] = []
    verdict = "yes"

    def flag(level: str, rs: list[tuple[int, int]], sentence: str) -> None:
        nonlocal verdict
        if not rs:
            return
        failing.extend(rs)
        reasons.append(sentence.format(frames=ranges_text(rs)))
        if level == "no" or verdict == "yes":
            verdict = level

    hard = _long_runs(help_ >= cfg.help_no, n_bad)
    peak = float(help_.max())
    flag("no", hard, f"the root needs up to {100 * peak:.0f} % of body weight of help on "
                     "frames {frames}")
    soft = _long_runs((help_ >= cfg.help_doubtful) & ~_mask(hard, len(help_)), n_bad)
    flag("doubtful", soft, f"the root needs {100 * cfg.help_doubtful:.0f}-"
                           f"{100 * cfg.help_no:.0f} % of body weight of help on frames {{frames}}")
    ext_no = _long_runs(external >= cfg.help_no, n_bad)
    flag("no", ext_no, f"the motion itself needs up to {100 * float(external.max()):.0f} % of "
                       "body weight of external force (more than the feet on the floor can "
                       "push: a centre of mass the feet cannot hold, or a body held up) on "
                       "frames {frames}")
    ext_soft = _long_runs((external >= cfg.help_doubtful) & ~_mask(ext_no, len(external)),
                          n_bad)
    flag("doubtful", ext_soft, f"the motion itself needs {100 * cfg.help_doubtful:.0f}-"
                               f"{100 * cfg.help_no:.0f} % of body weight of external force on "
                               "frames {frames}")
    slide = _long_runs(slip_s >= cfg.slip_no_mps, n_bad)
    flag("no", slide, f"a foot on the floor slides at up to {slip.max():.2f} m/s on frames "
                      "{frames}: a stance foot must hold")
    slow = _long_runs((slip_s >= cfg.slip_doubtful_mps) & ~_mask(slide, len(slip_s)), n_bad)
    flag("doubtful", slow, "a foot on the floor slides (over "
                           f"{cfg.slip_doubtful_mps:.2f} m/s) on frames {{frames}}")
    out = _long_runs(com_out > cfg.com_margin_m, max(1, int(round(cfg.com_min_s * fps))))
    flag("doubtful", out, f"the centre of mass is up to {100 * com_out.max():.0f} cm outside "
                          "the feet on the floor on frames {frames}")
    strained = runs(effort.max(axis=1) > 1.0)  # even one frame: a motor cannot give it
    if strained:
        worst = effort.max(axis=0)
        names = [robot.joint_names[j] for j in np.argsort(-worst)[:3] if worst[j] > 1.0]
        flag("doubtful", strained, f"the joints need up to {float(effort.max()):.1f}x their "
                                   f"effort limits ({', '.join(names)}) on frames {{frames}}: "
                                   "slow these frames down (Mend: Retime range)")
    air = _long_runs(no_foot, max(1, int(round(0.5 * fps))))
    if air and hard:
        reasons.append(f"no foot touches the floor on frames {ranges_text(air)}")
    merged: list[list[int]] = []
    hints = hover_hints(robot, ref, fps, cfg)
    for a, b in sorted(failing):
        if merged and a <= merged[-1][1] + 1:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    return {
        "verdict": verdict,
        "reasons": reasons,
        "frames_failing": merged,
        "hints": hints,
        "root_help_max": peak,
        "root_help_mean": float(help_.mean()),
        "root_help_p95": float(np.percentile(help_, 95)),
        "root_force_max": float(force.max()),
        "root_torque_max": float(torque.max()),
        "external_force_max": float(external.max()),
        "external_force_mean": float(external.mean()),
        "external_force_p95": float(np.percentile(external, 95)),
        "torque_over_effort_max": float(effort.max()),
        "frames_over_effort": int((effort.max(axis=1) > 1.0).sum()),
        "foot_slip_max_mps": float(slip.max()),
        "com_outside_max_m": float(com_out.max()),
        "com_outside_frames": int((com_out > cfg.com_margin_m).sum()),
        "frames_without_foot_on_floor": int(no_foot.sum()),
        "mass_kg": mass,
        "frames": int(motion.num_frames),
        "seconds": float(time.perf_counter() - t0),
        "config": asdict(cfg),
    }
