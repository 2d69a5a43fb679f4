"""A throw distribution and the tracker that watches it (``skills.throws``)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

from skills.planner.select import OUT_OF_REACH, TOO_LATE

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
