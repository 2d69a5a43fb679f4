"""One batch of throws, one per env: the ball's flight, the tracker, the planner driving
the policy, the link's contact (``run_throws``)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np
import torch

from skills.env.backend import STATE_SPEC
from skills.evaluate import actor_obs
from skills.planner.ballistics import Flight, calibrated
from skills.planner.filter import BallFilter, FilterConfig
from skills.planner.select import OUT_OF_REACH, TOO_LATE, Planner, SkillOption
from skills.robots.scene import OBJECT_JOINT, build_object_scene
from skills.skill import Skill
from skills.throws.config import (
    AFTER_CONTACT_S,
    BALL,
    FELL,
    NO_CONTACT,
    ThrowConfig,
    TrackerConfig,
)
from skills.throws.launcher import Launch


class _Ball:
    """A ball flying in the floor-and-ball scene before the robot is in play."""

    def __init__(self, model: mujoco.MjModel, launch: Launch) -> None:
        self.model, self.data = model, mujoco.MjData(model)
        j = model.joint(OBJECT_JOINT).id
        self.qa, self.da = int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j])
        self.data.qpos[self.qa:self.qa + 3] = launch.pos
        self.data.qpos[self.qa + 3:self.qa + 7] = [1, 0, 0, 0]
        self.data.qvel[self.da:self.da + 3] = launch.vel
        mujoco.mj_forward(model, self.data)

    def step(self, n: int) -> np.ndarray:
        """``n`` physics steps: the positions [n, 3] after each."""
        out = np.empty((n, 3))
        for i in range(n):
            mujoco.mj_step(self.model, self.data)
            out[i] = self.data.qpos[self.qa:self.qa + 3]
        return out

    @property
    def pos(self) -> np.ndarray:
        return self.data.qpos[self.qa:self.qa + 3].copy()

    @property
    def vel(self) -> np.ndarray:
        return self.data.qvel[self.da:self.da + 3].copy()


class _Tracker:
    """Fixes at the tracker's rate from the ball's sampled path: noise, dropouts, latency."""

    def __init__(self, cfg: TrackerConfig, rng: np.random.Generator) -> None:
        self.cfg, self.rng = cfg, rng
        self.next_t = 0.0
        self.pending: list[tuple[float, np.ndarray | None]] = []
        self.seen: list[tuple[float, list[float] | None]] = []  # for the replay

    def sample(self, times: np.ndarray, pos: np.ndarray) -> None:
        """The ball was at ``pos`` [k, 3] at ``times`` [k]: capture what falls between."""
        period = 1.0 / self.cfg.rate_hz
        while self.next_t <= times[-1] + 1e-12:
            t = self.next_t
            p = np.array([np.interp(t, times, pos[:, k]) for k in range(3)])
            fix = None if self.rng.random() < self.cfg.dropout else \
                p + self.rng.normal(0.0, self.cfg.noise_m, 3)
            self.pending.append((t, fix))
            self.seen.append((t, None if fix is None else fix.tolist()))
            self.next_t += period

    def arrived(self, now: float) -> list[tuple[float, np.ndarray | None]]:
        """The fixes whose latency has passed by ``now``, in capture order."""
        cut = 0
        while cut < len(self.pending) and self.pending[cut][0] + self.cfg.latency_s <= now:
            cut += 1
        out, self.pending = self.pending[:cut], self.pending[cut:]
        return out


@dataclass
class _Throw:
    """One throw's running state."""

    launch: Launch
    ball: _Ball
    tracker: _Tracker
    filt: BallFilter
    planner: Planner
    skill: int | None = None  # the env's skill index once locked
    lock_t: float | None = None
    start_t: float | None = None  # when the skill's reference time 0 is, on the throw clock
    contact_t: float | None = None
    contact_pos: np.ndarray | None = None
    contact_error: float | None = None
    closest_link: float = math.inf
    fallen: bool = False
    target_met: bool = False
    outcome: dict[str, Any] | None = None
    done: bool = False
    reason: str | None = None
    refusals: set[str] = field(default_factory=set)  # reasons seen while the ball came
    predictions: list[tuple[float, float, np.ndarray]] = field(default_factory=list)
    flights: list[Flight] = field(default_factory=list)  # the prediction behind each
    path: list[list[float]] = field(default_factory=list)  # the true ball, per control step
    path_t: list[float] = field(default_factory=list)
    frames: list[dict[str, Any]] = field(default_factory=list)


def _motion_coords(env: Any, i: int, p: np.ndarray) -> np.ndarray:
    """A world point in env ``i``'s motion coordinates (the inverse of its alignment)."""
    rot = env.align_rot[i].double().cpu().numpy()
    pos = env.align_pos[i].double().cpu().numpy()
    return rot.T @ (p - pos)


def run_throws(env: Any, policy: Any, skills: list[Skill], cfg: ThrowConfig,
               launches: list[Launch], record: int = 0,
               cancelled: Callable[[], bool] | None = None,
               progress: Callable[[float, str], None] | None = None,
               indices: list[int] | None = None) -> list[dict[str, Any]]:
    """Every launch thrown at the library (``skills`` in the env's order; ``indices`` the
    ones the planner may choose, default all); each throw's outcome and, for the first
    ``record`` throws, the replay: true path, fixes, predictions, lock, contact."""
    chosen = list(range(len(skills))) if indices is None else list(indices)
    model = calibrated(cfg.ball, env.cfg.sim_dt)
    scene = build_object_scene(cfg.ball, env.cfg.sim_dt)
    dt, sub = env.step_dt, env.cfg.decimation
    rng = np.random.default_rng(cfg.seed + 7)
    options = [SkillOption.of(skills[k], lead_s=cfg.lead_s) for k in chosen]
    cols = env.link_contact_columns()
    radius = float(cfg.ball.get("radius", BALL["radius"]))
    results: list[dict[str, Any]] = []
    n = env.num_envs
    for lo in range(0, len(launches), n):
        batch = launches[lo:lo + n]
        fcfg = FilterConfig(meas_std=max(cfg.tracker.noise_m, 1e-4))
        throws = [_Throw(launch=la, ball=_Ball(scene, la),
                         tracker=_Tracker(cfg.tracker, np.random.default_rng(rng.integers(2**31))),
                         filt=BallFilter(model, fcfg),
                         planner=Planner(options, horizon=3.0, late_tol=dt, lock_tol=dt))
                  for la in batch]
        env.pop_completed()
        obs = env.get_observations()
        steps = int(cfg.max_s / dt)
        for step in range(steps):
            if cancelled is not None and cancelled():
                raise InterruptedError("cancelled")
            now = (step + 1) * dt
            running = [th.skill is not None and not th.done for th in throws]
            if any(running):
                with torch.inference_mode():
                    actions = policy(actor_obs(obs))
                obs, _, _, _ = env.step(actions)
                sub_pos = env.backend.substep_object_pos()
                sens = env.backend._out_sens
                link_pos = env.link_state()[0].cpu().numpy()
                comp = env.pop_completed()
                finished: dict[int, dict[str, Any]] = {} if comp is None else {
                    int(e): {k: comp[k][j] for k in comp} for j, e in enumerate(comp["env"])}
            times = now - dt + dt * (np.arange(sub) + 1) / sub
            for i, th in enumerate(throws):
                if th.done:
                    continue
                if th.skill is None:
                    pos = th.ball.step(sub)
                else:
                    pos = sub_pos[i].copy()
                    hits = sens[i, :, cols[int(env.skill_site[th.skill])]] > 0.5
                    _sense(env, i, th, pos, times, hits, link_pos[i], finished.get(i), radius,
                           cfg)
                _track(th, pos, times, now, dt)
                if not th.done and th.filt.settled:
                    _plan(env, i, th, chosen, options, now, dt, cfg)
            if record and lo == 0:
                for i, th in enumerate(throws[:record]):
                    if len(th.frames) < len(th.path):
                        th.frames.append(_frame(env, i, th, now))
            if all(th.done for th in throws):
                break
        for th in throws:
            results.append(_outcome(th, skills, cfg, record and len(results) < record))
        if progress is not None:
            progress(min(1.0, (lo + n) / len(launches)), f"{lo + len(batch)} throws")
    return results


def _sense(env: Any, i: int, th: _Throw, pos: np.ndarray, times: np.ndarray,
           hits: np.ndarray, link_pos: np.ndarray, finished: dict[str, Any] | None,
           radius: float, cfg: ThrowConfig) -> None:
    """A throw in play after a control step: the link's closest approach, its first contact
    with the ball (``hits`` per physics step), the episode's end."""
    gap = float(np.linalg.norm(link_pos - pos[-1])) - radius
    th.closest_link = min(th.closest_link, gap)
    if th.contact_t is None and bool(hits.any()):
        j = int(np.argmax(hits))
        th.contact_t = float(times[j])
        th.contact_pos = pos[j].copy()
        site_at = _site_at(env, i, j, env.sites[int(env.skill_site[th.skill])])
        th.contact_error = max(0.0, float(np.linalg.norm(site_at - pos[j])) - radius)
    if finished is not None:
        th.outcome = finished
        th.fallen = bool(finished["fallen"])
        md = float(finished["min_dist"])
        th.target_met = math.isfinite(md) and md < cfg.tolerance_m
        th.done = True


def _track(th: _Throw, pos: np.ndarray, times: np.ndarray, now: float, dt: float) -> None:
    """The ball's path of this control step to the tracker, the arrived fixes to the filter;
    a throw ends a moment after its contact."""
    prev = th.path[-1] if th.path else th.launch.pos.tolist()
    th.path.append(pos[-1].tolist())
    th.path_t.append(now)
    th.tracker.sample(np.concatenate([[now - dt], times]), np.concatenate([[prev], pos]))
    if th.contact_t is not None and now > th.contact_t + AFTER_CONTACT_S:
        th.done = True
    for t_c, fix in th.tracker.arrived(now):
        th.filt.update(t_c, fix)


def _plan(env: Any, i: int, th: _Throw, chosen: list[int], options: list[SkillOption],
          now: float, dt: float, cfg: ThrowConfig) -> None:
    """One planner step on the latest prediction: the lock starts the skill, after it the
    target follows; a ball no skill can answer ends the throw with the reason."""
    flight = th.filt.flight(3.0)
    decision = th.planner.step(flight, now)
    th.refusals.update(c.reason for c in decision.candidates
                       if c.reason and c.time > now + 1e-6)
    if decision.skill is not None and decision.contact_time is not None and th.contact_t is None:
        th.predictions.append((now, decision.contact_time - now, decision.target))
        th.flights.append(flight)
    if th.skill is None and decision.locked:
        _start(env, i, th, chosen[int(decision.skill)], decision, now, dt)
    elif th.skill is not None and th.contact_t is None:
        _follow(env, i, th, decision, now)
    if th.skill is None and (now > cfg.max_s - dt or _passed(th, options, now)):
        # too late if some skill could have reached it in time, else out of reach
        th.done = True
        th.reason = TOO_LATE if TOO_LATE in th.refusals or not th.refusals else OUT_OF_REACH


def _site_at(env: Any, i: int, substep: int, site: str) -> np.ndarray:
    """Where a site of env ``i`` was after physics step ``substep`` of the last control step
    (the contact happens between control steps: a racket moves 10 cm in one)."""
    b = env.backend
    m, d = b.model, b._scratch
    mujoco.mj_setState(m, d, b._out_state[i, substep], STATE_SPEC)
    if b.mocap:
        d.mocap_pos[0], d.mocap_quat[0] = b.mocap_pose[i, :3], b.mocap_pose[i, 3:]
    mujoco.mj_kinematics(m, d)
    return d.site(site).xpos.copy()


def _passed(th: _Throw, options: list[SkillOption], now: float) -> bool:
    """No skill can answer any more: the ball's closest approach to every contact point lies
    in the past (until then a better estimate may still make one feasible)."""
    d = th.planner.last
    if d is None or d.skill is not None:
        return False
    return all(c.time <= now + 1e-6 for c in d.candidates)


def _start(env: Any, i: int, th: _Throw, k: int, decision: Any, now: float, dt: float
           ) -> None:
    """The lock on env skill ``k``: its episode starts at the frame that puts its nominal
    contact at the predicted contact time; the ball moves into the robot's scene."""
    skill = env.skills[k]
    ttc = decision.contact_time - now
    start_s = max(0.0, skill.nominal.time_s - ttc)
    step0 = int(round(start_s / dt))
    ids = torch.tensor([i])
    target = torch.as_tensor(decision.target[None], dtype=torch.float32)
    offset = torch.tensor([decision.contact_time - (now - step0 * dt + skill.nominal.time_s)])
    env.set_goals(ids, k, target, torch.as_tensor(skill.nominal.direction[None],
                                                   dtype=torch.float32),
                  time_offset=offset, start_step=step0)
    # the ball into the robot's scene, in world coordinates of the env
    env.set_object_state(np.array([i]), th.ball.pos[None], th.ball.vel[None])
    th.skill, th.lock_t, th.start_t = k, now, now - step0 * dt


def _follow(env: Any, i: int, th: _Throw, decision: Any, now: float) -> None:
    """After the lock: the target and the timing follow the latest prediction."""
    skill = env.skills[th.skill]
    target = _motion_coords(env, i, decision.target)
    offset = decision.contact_time - (th.start_t + skill.nominal.time_s)
    env.update_goals(torch.tensor([i]), torch.as_tensor(target[None], dtype=torch.float32),
                     torch.as_tensor(skill.nominal.direction[None], dtype=torch.float32),
                     torch.tensor([float(offset)]))


def _frame(env: Any, i: int, th: _Throw, now: float) -> dict[str, Any]:
    """Env ``i`` for the replay: the robot once in play, the ball always."""
    frame: dict[str, Any] = {"t": now, "ball": th.path[-1] if th.path else None,
                             "locked": th.skill is not None}
    if th.skill is not None:
        frame["joint_pos"] = env.joint_pos[i].tolist()
        root = env.robot.root_body
        j = env.bodies.index(root) if root in env.bodies else 0
        frame["root_pos"] = env.body_pos[i, j].tolist()
        frame["root_quat"] = env.body_quat[i, j].tolist()
    return frame


def _outcome(th: _Throw, skills: list[Skill], cfg: ThrowConfig, record: bool
             ) -> dict[str, Any]:
    hit = th.contact_t is not None
    reason = None
    if not hit:
        reason = th.reason or (FELL if th.fallen else NO_CONTACT if th.skill is not None
                               else TOO_LATE)
    out: dict[str, Any] = {
        "launch_pos": th.launch.pos.tolist(), "launch_vel": th.launch.vel.tolist(),
        "speed": float(np.linalg.norm(th.launch.vel)),
        "aim": None if th.launch.aim is None else th.launch.aim.tolist(),
        "aimed_skill": None if th.launch.aimed_skill is None
        else skills[th.launch.aimed_skill].name,
        "skill": None if th.skill is None else skills[th.skill].name,
        "skill_index": th.skill, "hit": hit, "miss_reason": reason,
        "lock_t": th.lock_t, "contact_t": th.contact_t,
        "contact_pos": None if th.contact_pos is None else th.contact_pos.tolist(),
        "contact_error_m": th.contact_error if hit else
        (th.closest_link if math.isfinite(th.closest_link) else None),
        "target_met": th.target_met, "fallen": th.fallen,
    }
    # prediction error against time to contact: each prediction's position at the predicted
    # contact time against where the ball was then, or just before the real contact if that
    # came first (the physics step of the hit already moves the struck ball away)
    errs = []
    path, times = np.asarray(th.path), np.asarray(th.path_t)
    if th.contact_t is not None and len(path):
        path, times = path[times < th.contact_t], times[times < th.contact_t]
    if len(path) and th.predictions:
        end = times[-1]
        for (now, ttc, _), flight in zip(th.predictions, th.flights, strict=True):
            when = min(now + ttc, end)
            if when < now:
                continue
            true = np.array([np.interp(when, times, path[:, k]) for k in range(3)])
            errs.append((ttc, float(np.linalg.norm(true - flight.at(when)))))
    out["prediction_errors"] = errs
    if record:
        out["replay"] = {"path": th.path, "fixes": th.tracker.seen,
                         "predictions": [[p[0], p[1], p[2].tolist()] for p in th.predictions],
                         "frames": th.frames}
    return out
