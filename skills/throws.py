"""Balls thrown at a trained library: the planner (``skills.planner``) picks and times the
skill, the policy plays it, MuJoCo says whether the interaction link met the ball.

One throw per env, all envs at once. A throw starts with the ball leaving the launcher; until
the planner locks a skill the ball flies in a scene of the floor and the ball alone (the robot
is not in play yet: it waits in the skill's start pose). At the lock the env starts the chosen
skill's episode at the frame that puts its nominal contact at the predicted contact time, and
the ball is handed over into the robot's scene. Every control step until contact the planner
moves the target (``TaskEnv.update_goals``). The tracker samples the ball at its own rate,
with noise, latency and dropouts; the planner only sees fixes that have arrived.

A miss says why: ``too late`` (no skill could start in time), ``out of reach`` (the ball passes
outside every skill's goal region), ``no contact`` (the link missed it) or ``fell``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import torch

from skills.env.backend import STATE_SPEC
from skills.evaluate import actor_obs, policy_env
from skills.motion import Motion
from skills.planner.ballistics import BallModel, calibrated, predict
from skills.planner.filter import BallFilter, FilterConfig
from skills.planner.select import OUT_OF_REACH, TOO_LATE, Planner, SkillOption, lead_time
from skills.robots.scene import OBJECT_JOINT, build_object_scene
from skills.skill import Skill

NO_CONTACT = "no contact"
FELL = "fell"
MISS_REASONS = (TOO_LATE, OUT_OF_REACH, NO_CONTACT, FELL)
BALL = {"kind": "ball", "radius": 0.0335, "mass": 0.058, "restitution": 0.75,
        "friction": 0.6}  # a tennis ball: the default incoming ball
AFTER_CONTACT_S = 0.3  # a throw ends this long after the contact
SETTLE_S = 0.2  # aimed throws fly at least a skill's lead time plus this (the filter settles)
TTC_BINS = (0.0, 0.1, 0.2, 0.4, 0.7, 1.0, 1.5, 2.5)  # s, prediction error by time to contact


@dataclass
class TrackerConfig:
    """The external tracker (defaults: a 240 Hz camera system)."""

    rate_hz: float = 240.0
    noise_m: float = 0.003  # per axis, Gaussian
    latency_s: float = 0.010  # a fix arrives this long after its capture
    dropout: float = 0.02  # share of fixes lost


@dataclass
class ThrowConfig:
    """The distribution of throws, in the skills' motion frame (the robot faces +x).

    ``aim``: "region" aims each throw at a point of a random skill's goal region (so that its
    closest approach lies inside it); "launcher" draws elevation and azimuth instead.
    ``bounce`` makes the ball bounce once on the way (aimed throws bounce at ``bounce_at`` of
    the horizontal way)."""

    throws: int = 20
    speed: tuple[float, float] = (3.0, 6.0)  # m/s at the launcher
    distance: tuple[float, float] = (1.5, 3.0)  # m in front (a 3 m/s toss carries ~1.5 m)
    height: tuple[float, float] = (1.0, 1.5)  # m
    lateral: tuple[float, float] = (-0.3, 0.3)  # m
    aim: str = "region"
    elevation_deg: tuple[float, float] = (0.0, 20.0)
    azimuth_deg: tuple[float, float] = (-5.0, 5.0)  # 0: straight at the robot
    bounce: bool = False
    bounce_at: tuple[float, float] = (0.5, 0.7)
    ball: dict[str, Any] = field(default_factory=lambda: dict(BALL))
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    lead_s: float = 0.5  # a skill's execution starts this long before its window
    tolerance_m: float = 0.1  # the seed's SR: the link within this of the target
    num_envs: int = 16
    seed: int = 0
    max_s: float = 4.0  # a throw ends this long after its launch at the latest

    def check(self) -> None:
        """Refuse a distribution that cannot be thrown, naming the field."""
        for name in ("speed", "distance", "height", "lateral", "elevation_deg", "azimuth_deg",
                     "bounce_at"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ValueError(f"throws.{name} must be a range [low, high], got {[lo, hi]}")
        if self.speed[0] <= 0 or self.speed[1] > 60:
            raise ValueError("throws.speed must lie in (0, 60] m/s")
        if self.distance[0] <= 0.5 or self.height[0] < 0.1:
            raise ValueError("throws.distance must exceed 0.5 m and throws.height 0.1 m")
        if not 0 < self.bounce_at[0] <= self.bounce_at[1] < 1:
            raise ValueError("throws.bounce_at must lie in (0, 1)")
        if self.aim not in ("region", "launcher"):
            raise ValueError(f"throws.aim must be region or launcher, got {self.aim!r}")
        if not 1 <= self.throws <= 2000:
            raise ValueError("throws.throws must be from 1 to 2000")
        t = self.tracker
        if not (10 <= t.rate_hz <= 2000 and 0 <= t.noise_m <= 0.1 and 0 <= t.latency_s <= 0.5
                and 0 <= t.dropout < 1):
            raise ValueError("throws.tracker: rate 10-2000 Hz, noise 0-0.1 m, latency 0-0.5 s, "
                             "dropout in [0, 1)")

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> ThrowConfig:
        d = dict(d or {})
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown throws fields {sorted(unknown)}")
        tracker = d.pop("tracker", None) or {}
        bad = set(tracker) - set(TrackerConfig.__dataclass_fields__)
        if bad:
            raise ValueError(f"unknown throws.tracker fields {sorted(bad)}")
        for k, v in list(d.items()):
            if k in ("speed", "distance", "height", "lateral", "elevation_deg", "azimuth_deg",
                     "bounce_at"):
                if not (isinstance(v, (list, tuple)) and len(v) == 2):
                    raise ValueError(f"throws.{k} must be [low, high]")
                d[k] = (float(v[0]), float(v[1]))
        try:
            cfg = cls(**d, tracker=TrackerConfig(**{k: float(v) for k, v in tracker.items()}))
            cfg.throws, cfg.num_envs = int(cfg.throws), int(cfg.num_envs)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"throws: {exc}") from exc
        cfg.check()
        return cfg

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class Launch:
    """Where and how one ball leaves the launcher (motion frame)."""

    pos: np.ndarray
    vel: np.ndarray
    aim: np.ndarray | None = None  # the point it was aimed at


# --- the launcher --------------------------------------------------------------------------------

def aim_direct(p0: np.ndarray, target: np.ndarray, speed: float, g: float,
               min_flight_s: float = 0.0) -> np.ndarray | None:
    """The launch velocity of ``speed`` that passes ``target``: the flatter of the two
    parabolas, the lofted one if the flat one arrives before ``min_flight_s``; None if it
    cannot reach it (in time)."""
    d = target - p0
    dd = float(d @ d)
    b = speed * speed - g * float(d[2])
    disc = b * b - g * g * dd
    if disc < 0:
        return None
    flights = [math.sqrt(u) for u in ((b - math.sqrt(disc)) / (0.5 * g * g),
                                      (b + math.sqrt(disc)) / (0.5 * g * g)) if u > 0]
    flights = [t for t in flights if t >= min_flight_s]
    if not flights:
        return None
    T = flights[0]
    v = d / T
    v[2] += 0.5 * g * T
    return v


def aim_bounce(start: np.ndarray, target: np.ndarray, frac: float, speed: float,
               model: BallModel) -> Launch | None:
    """A throw from ``start``'s height that bounces at ``frac`` of the horizontal way to
    ``target`` and then passes it, leaving at ``speed`` (searched over the time from the bounce
    to the target)."""
    g, rest = model.gravity, model.rest_z
    b = start + frac * (target - start)
    b[2] = rest

    def launch(t2: float) -> Launch | None:
        vp = (target - b) / t2
        vp[2] += 0.5 * g * t2
        if vp[2] <= 0.2:
            return None
        vn, vt = vp[2] / model.restitution, float(np.hypot(vp[0], vp[1]))
        keep = model.roll_ratio
        for _ in range(4):  # the ratios depend on the incoming speed and angle
            e, keep = model.ratios(vn, vt / keep / vn)
            vn = vp[2] / e
        vm = np.array([vp[0] / keep, vp[1] / keep, -vn])
        # back along the incoming parabola to the launch height h above the bounce:
        # z(-tau) = rest - vm_z tau - g tau^2 / 2 = rest + h  ->  g/2 tau^2 + vm_z tau + h = 0
        h = float(start[2]) - rest
        disc = vm[2] * vm[2] - 2.0 * g * h
        if disc < 0:
            return None
        tau = (-vm[2] - math.sqrt(disc)) / g
        if tau <= 0:
            return None
        pos = b - vm * tau
        pos[2] = start[2]
        vel = vm.copy()
        vel[2] += g * tau
        return Launch(pos=pos, vel=vel, aim=target.copy())

    best: Launch | None = None
    for t2 in np.linspace(0.15, 1.2, 64):
        got = launch(float(t2))
        if got is not None and (best is None or abs(np.linalg.norm(got.vel) - speed)
                                < abs(np.linalg.norm(best.vel) - speed)):
            best = got
    return best


def draw_launches(cfg: ThrowConfig, skills: list[Skill], model: BallModel,
                  rng: np.random.Generator) -> list[Launch]:
    """``cfg.throws`` launches from the distribution (aimed ones redrawn until reachable)."""
    out: list[Launch] = []
    tries = 0
    # a skill needs its lead time, and the tracker a few tenths of a second, before contact
    min_flight_s = {s.name: lead_time(s, cfg.lead_s) + SETTLE_S for s in skills}
    while len(out) < cfg.throws:
        tries += 1
        if tries > 50 * cfg.throws:
            raise ValueError("throws: no launch in this distribution reaches the skills "
                             "(speed too low for the distance?)")
        p0 = np.array([rng.uniform(*cfg.distance), rng.uniform(*cfg.lateral),
                       rng.uniform(*cfg.height)])
        speed = rng.uniform(*cfg.speed)
        if cfg.aim == "launcher":
            el, az = np.radians(rng.uniform(*cfg.elevation_deg)), np.radians(
                rng.uniform(*cfg.azimuth_deg))
            to = np.array([-math.cos(az), math.sin(az)]) * math.cos(el)
            out.append(Launch(pos=p0, vel=speed * np.array([to[0], to[1], math.sin(el)])))
            continue
        skill = skills[int(rng.integers(len(skills)))]
        target = skill.sample_goals(1, rng).position[0]
        if cfg.bounce:
            launch = aim_bounce(p0, target, rng.uniform(*cfg.bounce_at), speed, model)
            if launch is None or abs(np.linalg.norm(launch.vel) - speed) > 0.25 * speed:
                continue
            out.append(launch)
            continue
        v = aim_direct(p0, target, speed, model.gravity, min_flight_s.get(skill.name, 0.0))
        if v is None:
            continue
        out.append(Launch(pos=p0, vel=v, aim=target.copy()))
    return out


# --- one batch of throws -------------------------------------------------------------------------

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
                finished = {} if comp is None else {
                    int(e): {k: comp[k][j] for k in comp} for j, e in enumerate(comp["env"])}
            times = now - dt + dt * (np.arange(sub) + 1) / sub
            for i, th in enumerate(throws):
                if th.done:
                    continue
                if th.skill is None:
                    pos = th.ball.step(sub)
                else:
                    pos = sub_pos[i].copy()
                    k = th.skill
                    site = int(env.skill_site[k])
                    hit = sens[i, :, cols[site]] > 0.5
                    lp = link_pos[i]
                    gap = float(np.linalg.norm(lp - pos[-1])) - radius
                    th.closest_link = min(th.closest_link, gap)
                    if th.contact_t is None and bool(hit.any()):
                        j = int(np.argmax(hit))
                        th.contact_t = float(times[j])
                        th.contact_pos = pos[j].copy()
                        site_at = _site_at(env, i, j, env.sites[site])
                        th.contact_error = max(0.0, float(np.linalg.norm(site_at - pos[j]))
                                               - radius)
                    if i in finished:
                        r = finished[i]
                        th.outcome = r
                        th.fallen = bool(r["fallen"])
                        md = float(r["min_dist"])
                        th.target_met = math.isfinite(md) and md < cfg.tolerance_m
                        th.done = True
                prev = th.path[-1] if th.path else th.launch.pos.tolist()
                th.path.append(pos[-1].tolist())
                th.path_t.append(now)
                th.tracker.sample(np.concatenate([[now - dt], times]),
                                  np.concatenate([[prev], pos]))
                if th.contact_t is not None and now > th.contact_t + AFTER_CONTACT_S:
                    th.done = True
                for t_c, fix in th.tracker.arrived(now):
                    th.filt.update(t_c, fix)
                if th.done or not th.filt.settled:
                    continue
                flight = th.filt.flight(3.0)
                decision = th.planner.step(flight, now)
                th.refusals.update(c.reason for c in decision.candidates
                                   if c.reason and c.time > now + 1e-6)
                if decision.skill is not None and decision.contact_time is not None:
                    th.predictions.append((now, decision.contact_time - now, decision.target))
                if th.skill is None and decision.locked:
                    _start(env, i, th, chosen[int(decision.skill)], decision, now, dt)
                elif th.skill is not None and th.contact_t is None:
                    _follow(env, i, th, decision, now)
                if th.skill is None and (now > cfg.max_s - dt or _passed(th, options, now)):
                    # too late if some skill could have reached it in time, else out of reach
                    th.done = True
                    th.reason = TOO_LATE if TOO_LATE in th.refusals or not th.refusals \
                        else OUT_OF_REACH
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
        "skill": None if th.skill is None else skills[th.skill].name,
        "skill_index": th.skill, "hit": hit, "miss_reason": reason,
        "lock_t": th.lock_t, "contact_t": th.contact_t,
        "contact_pos": None if th.contact_pos is None else th.contact_pos.tolist(),
        "contact_error_m": th.contact_error if hit else
        (th.closest_link if math.isfinite(th.closest_link) else None),
        "target_met": th.target_met, "fallen": th.fallen,
    }
    # prediction error against time to contact: each prediction of the contact point against
    # where the ball was at the predicted time (its true path)
    errs = []
    path = np.asarray(th.path)
    if len(path) and th.predictions:
        times = np.asarray(th.path_t)
        for now, ttc, target in th.predictions:
            when = now + ttc
            if when <= times[-1]:
                true = np.array([np.interp(when, times, path[:, k]) for k in range(3)])
                errs.append((ttc, float(np.linalg.norm(true - target))))
    out["prediction_errors"] = errs
    if record:
        out["replay"] = {"path": th.path, "fixes": th.tracker.seen,
                         "predictions": [[p[0], p[1], p[2].tolist()] for p in th.predictions],
                         "frames": th.frames}
    return out


def summarize(outcomes: list[dict[str, Any]], skills: list[Skill]) -> dict[str, Any]:
    """Hit rate, the seed's SR (the link within tolerance of its target), contact error, the
    chosen-skill histogram, prediction error by time to contact, and the misses' reasons."""
    n = max(1, len(outcomes))
    hits = [o for o in outcomes if o["hit"]]
    errs = [o["contact_error_m"] for o in hits if o["contact_error_m"] is not None]
    chosen = {s.name: 0 for s in skills}
    chosen["none"] = 0
    for o in outcomes:
        chosen[o["skill"] or "none"] += 1
    misses = {r: 0 for r in MISS_REASONS}
    for o in outcomes:
        if not o["hit"]:
            misses[o["miss_reason"]] = misses.get(o["miss_reason"], 0) + 1
    pe = [e for o in outcomes for e in o["prediction_errors"]]
    bins = []
    for a, b in zip(TTC_BINS[:-1], TTC_BINS[1:], strict=True):
        sel = [e for t, e in pe if a <= t < b]
        bins.append({"ttc_from_s": a, "ttc_to_s": b, "n": len(sel),
                     "mean_m": float(np.mean(sel)) if sel else None,
                     "p90_m": float(np.percentile(sel, 90)) if sel else None})
    locked = [o for o in outcomes if o["skill"] is not None]
    return {"throws": len(outcomes), "hit_rate": len(hits) / n,
            "sr": float(np.mean([o["target_met"] for o in locked])) if locked else 0.0,
            "fall_rate": float(np.mean([o["fallen"] for o in outcomes])) if outcomes else 0.0,
            "contact_error_mean_m": float(np.mean(errs)) if errs else None,
            "chosen": chosen, "misses": misses, "prediction_error_by_ttc": bins}


def throws_env(checkpoint_path: str | Path, motion_of: Callable[[int], Motion],
               cfg: ThrowConfig) -> tuple[Any, Any, list[Skill]]:
    """The checkpoint's policy and env, with the incoming ball in the scene and each skill
    link's contact with it sensed (eager: a throw batch is short)."""
    return policy_env(checkpoint_path, motion_of, cfg.num_envs, seed=cfg.seed,
                      scene_object=cfg.ball, link_contacts=True)


def evaluate_throws(checkpoint_path: str | Path, motion_of: Callable[[int], Motion],
                    cfg: ThrowConfig, record: int = 1, indices: list[int] | None = None,
                    progress: Callable[[float, str], None] | None = None,
                    cancelled: Callable[[], bool] | None = None) -> dict[str, Any]:
    """``cfg.throws`` throws from the distribution at the checkpoint's library (``indices``:
    the skills the planner may choose, default all)."""
    cfg.check()
    env, policy, skills = throws_env(checkpoint_path, motion_of, cfg)
    try:
        chosen = list(range(len(skills))) if indices is None else list(indices)
        library = [skills[k] for k in chosen]
        model = calibrated(cfg.ball, env.cfg.sim_dt)
        launches = draw_launches(cfg, library, model, np.random.default_rng(cfg.seed))
        outcomes = run_throws(env, policy, skills, cfg, launches, record=record,
                              cancelled=cancelled, progress=progress, indices=chosen)
    finally:
        env.close()
    opts = [SkillOption.of(s, lead_s=cfg.lead_s) for s in library]
    return {**summarize(outcomes, library), "config": cfg.to_dict(),
            "robot": library[0].robot, "joint_names": list(env.robot.joint_names),
            "fps": 1.0 / env.step_dt, "sim_dt": env.cfg.sim_dt,
            "skills": [{"name": s.name, "skill_id": s.id, "link": s.interaction.link,
                        "contact": o.contact.tolist(), "lead_s": o.lead_s}
                       for s, o in zip(library, opts, strict=True)],
            "outcomes": outcomes}


def predicted_path(fixes: list[tuple[float, list[float] | None]], ball: dict[str, Any],
                   timestep: float, until: float, horizon: float = 2.0) -> dict[str, Any]:
    """The filter's estimate over the fixes up to ``until`` and its predicted flight (the
    replay draws them)."""
    f = BallFilter(calibrated(ball, timestep))
    for t, z in fixes:
        if t > until:
            break
        f.update(t, None if z is None else np.asarray(z))
    if not f.ready:
        return {"estimate": None, "path": [], "bounces": []}
    fl = predict(f.x[:3], f.x[3:], f.t, f.model, horizon)
    ts = np.linspace(f.t, f.t + horizon, 60)
    return {"estimate": f.position.tolist(), "path": fl.at(ts).tolist(),
            "bounces": [p.tolist() for _, p in fl.bounces]}
