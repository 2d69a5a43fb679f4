"""The launcher: throws aimed into the skills' goal regions (directly or bouncing once),
or drawn by elevation and azimuth."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from skills.planner.ballistics import BallModel
from skills.planner.select import lead_time
from skills.skill import Skill
from skills.throws.config import SETTLE_S, ThrowConfig


@dataclass
class Launch:
    """Where and how one ball leaves the launcher (motion frame)."""

    pos: np.ndarray
    vel: np.ndarray
    aim: np.ndarray | None = None  # the point it was aimed at
    aimed_skill: int | None = None  # the skill whose goal region holds ``aim``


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
               model: BallModel, min_flight_s: float = 0.0) -> Launch | None:
    """A throw from ``start``'s height that bounces at ``frac`` of the horizontal way to
    ``target`` and then passes it, leaving at ``speed`` (searched over the time from the bounce
    to the target) and reaching the target no sooner than ``min_flight_s``."""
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
        if tau <= 0 or tau + t2 < min_flight_s:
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
        k = int(rng.integers(len(skills)))
        skill = skills[k]
        target = skill.sample_goals(1, rng).position[0]
        if cfg.bounce:
            launch = aim_bounce(p0, target, rng.uniform(*cfg.bounce_at), speed, model,
                                min_flight_s.get(skill.name, 0.0))
            if launch is None or abs(np.linalg.norm(launch.vel) - speed) > 0.25 * speed:
                continue
            launch.aimed_skill = k
            out.append(launch)
            continue
        v = aim_direct(p0, target, speed, model.gravity, min_flight_s.get(skill.name, 0.0))
        if v is None:
            continue
        out.append(Launch(pos=p0, vel=v, aim=target.copy(), aimed_skill=k))
    return out
