"""The ball's state from a tracker's noisy, late and gappy position fixes: a Kalman filter.

State x = [position, velocity] (world, m and m/s); gravity is a known input; the process noise
is white-noise acceleration (spectral density ``accel_psd``, m^2/s^3), so over dt

    F = [[I, dt I], [0, I]],  Q = q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]].

Measurements are positions with ``meas_std`` noise. A missing fix (dropout: ``None`` or NaN)
only predicts; a fix farther than ``gate`` standard deviations from the prediction is an
outlier and is skipped, unless ``reseed_after`` of them come in a row: then the model is what
is off (a bounce it did not see coming) and the filter restarts its velocity. Each fix carries
the time it was captured, not the time it arrived, so a tracker's latency is the planner's to
predict across (``BallFilter.flight``). When the ball
reaches the floor between two fixes the mean follows the bounce of the ball model and the
covariance grows by ``bounce_pos_std`` and ``bounce_vel_std``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from skills.planner.ballistics import BallModel, Flight, hit_time, predict


@dataclass(frozen=True)
class FilterConfig:
    """Noise levels (defaults: a 240 Hz camera tracker with 3 mm noise)."""

    meas_std: float = 0.003  # m, per axis
    accel_psd: float = 0.002  # m^2/s^3, white-noise acceleration (spin, drag: unmodelled)
    init_vel_std: float = 10.0  # m/s: nothing known of the velocity before the second fix
    bounce_vel_std: float = 0.5  # m/s added at a bounce (its timing and the floor vary)
    bounce_pos_std: float = 0.01  # m added at a bounce (the contact lasts a step or two)
    gate: float = 6.0  # Mahalanobis distance above which a fix is an outlier
    reseed_after: int = 3  # outliers in a row mean the model is off (a missed bounce): reseed
    settled_vel_std: float = 0.1  # m/s: below this on every axis a plan may rely on it


class BallFilter:
    """Position and velocity of one ball; ``update`` with each fix in capture order.

    F, Q, H and R act on each axis alone and so does a bounce's linearisation, so the
    covariance is three independent 2x2 blocks: ``pp``, ``pv``, ``vv`` hold them per axis,
    as plain floats (scalar arithmetic instead of 6x6 products: a fix costs microseconds).
    """

    def __init__(self, model: BallModel, cfg: FilterConfig | None = None) -> None:
        self.model = model
        self.cfg = cfg or FilterConfig()
        self.t: float | None = None
        self.x = np.zeros(6)
        self.pp = [1.0] * 3  # per axis: var(position), cov(position, velocity), var(velocity)
        self.pv = [0.0] * 3
        self.vv = [1.0] * 3
        self.fixes = 0  # fixes used
        self.skipped = 0  # outliers rejected
        self.reseeds = 0  # times the filter gave up its velocity
        self._run = 0  # outliers in a row

    @property
    def ready(self) -> bool:
        """A velocity is known (two fixes)."""
        return self.fixes >= 2

    @property
    def settled(self) -> bool:
        """The velocity is known well enough to plan on (``settled_vel_std``): a choice
        locked on the first few fixes' velocity could be a metre off."""
        return self.ready and max(self.vv) < self.cfg.settled_vel_std ** 2

    @property
    def position(self) -> np.ndarray:
        return self.x[:3].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.x[3:].copy()

    @property
    def P(self) -> np.ndarray:
        """The full 6x6 covariance (position, velocity)."""
        out = np.zeros((6, 6))
        i = np.arange(3)
        out[i, i], out[i, i + 3] = self.pp, self.pv
        out[i + 3, i], out[i + 3, i + 3] = self.pv, self.vv
        return out

    def _propagate(self, dt: float) -> None:
        """Predict the mean and covariance ``dt`` ahead (a bounce on the way included)."""
        if dt <= 0:
            return
        m, q = self.model, self.cfg.accel_psd
        g = m.gravity
        px, py, pz, vx, vy, vz = self.x.tolist()
        hit = hit_time(pz, vz, g, m.rest_z) if pz > m.rest_z - 0.05 else math.inf
        extra = extra_p = 0.0
        bp = bv = (1.0, 1.0, 1.0)
        if hit < dt and vz - g * hit < 0:
            vin = (vx, vy, vz - g * hit)
            out = m.bounce_xyz(*vin)
            rest = dt - hit
            self.x[:] = (px + vx * hit + out[0] * rest, py + vy * hit + out[1] * rest,
                         m.rest_z + out[2] * rest - 0.5 * g * rest * rest,
                         out[0], out[1], out[2] - g * rest)
            # linearised: each axis' velocity scaled as the bounce scales it, z reflected
            bv = tuple(o / i if abs(i) > 1e-9 else 0.0 for o, i in zip(out, vin, strict=True))
            bp = (1.0, 1.0, -1.0)
            extra = self.cfg.bounce_vel_std ** 2
            extra_p = self.cfg.bounce_pos_std ** 2
        else:
            self.x[:] = (px + vx * dt, py + vy * dt, pz + vz * dt - 0.5 * g * dt * dt,
                         vx, vy, vz - g * dt)
        q3, q2, q1 = q * dt ** 3 / 3.0 + extra_p, q * dt * dt / 2.0, q * dt + extra
        pp, pv, vv = self.pp, self.pv, self.vv
        for i in range(3):
            a, b = bp[i], bv[i]
            pp[i], pv[i], vv[i] = (a * a * pp[i] + 2.0 * dt * a * b * pv[i]
                                   + dt * dt * b * b * vv[i] + q3,
                                   a * b * pv[i] + dt * b * b * vv[i] + q2,
                                   b * b * vv[i] + q1)

    def update(self, t: float, z: np.ndarray | None) -> bool:
        """Move to capture time ``t`` and fuse the fix ``z`` (None/NaN: a dropout). Returns
        whether the fix was used. Fixes must come in capture order."""
        t = float(t)
        zs = None if z is None else [float(v) for v in z]
        have = zs is not None and len(zs) == 3 and all(math.isfinite(v) for v in zs)
        r2 = self.cfg.meas_std ** 2
        if self.t is None:
            if not have:
                return False
            self.t = t
            self.x[:] = (*zs, 0.0, 0.0, 0.0)
            self.pp, self.pv = [r2] * 3, [0.0] * 3
            self.vv = [self.cfg.init_vel_std ** 2] * 3
            self.fixes = 1
            return True
        if t < self.t:
            raise ValueError(f"fix at t={t} is older than the filter's state (t={self.t})")
        self._propagate(t - self.t)
        self.t = t
        if not have:
            return False
        x, pp, pv, vv = self.x, self.pp, self.pv, self.vv
        y = [zs[i] - float(x[i]) for i in range(3)]
        S = [pp[i] + r2 for i in range(3)]
        if self.fixes >= 2 and sum(y[i] * y[i] / S[i] for i in range(3)) > self.cfg.gate ** 2:
            self._run += 1
            if self._run < self.cfg.reseed_after:
                self.skipped += 1
                return False
            # the fixes agree with each other, not with the model: restart from them
            self.reseeds += 1
            for i in range(3):
                pp[i] += y[i] * y[i]
                pv[i] = 0.0
                vv[i] += self.cfg.init_vel_std ** 2
                S[i] = pp[i] + r2
        self._run = 0
        for i in range(3):
            kp, kv = pp[i] / S[i], pv[i] / S[i]
            x[i] += kp * y[i]
            x[i + 3] += kv * y[i]
            vv[i] -= kv * pv[i]
            pv[i] -= kp * pv[i]
            pp[i] -= kp * pp[i]
        self.fixes += 1
        return True

    def flight(self, horizon: float = 2.0) -> Flight:
        """The predicted path from the last fix's time over ``horizon`` seconds (latency and
        the time to contact are read off it)."""
        if self.t is None:
            raise ValueError("the filter has no fix yet")
        return predict(self.x[:3], self.x[3:], self.t, self.model, horizon)
