"""The ball's future: free flight under gravity and bounces on the floor (TaskNPoint, sec. 5).

A flight is a list of segments, each a parabola (or a roll along the floor once the ball no
longer bounces) from a start time; a bounce maps the incoming velocity with the ball model:
the normal velocity reverses scaled by the restitution, the tangential velocity loses what
floor friction takes, at most what rolling without slipping leaves (``BallModel.bounce``).
The ball model's numbers come from a bounce of the simulation's own ball (``calibrated``), so
that the planner predicts what MuJoCo does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property, lru_cache

import mujoco
import numpy as np

from skills.robots.scene import OBJECT_GEOM, build_object_scene

GRAVITY = 9.81
SETTLE_SPEED = 0.3  # m/s: a rebound slower than this ends the bouncing (the ball then rolls)
MAX_BOUNCES = 4


@dataclass(frozen=True)
class BallModel:
    """How a ball flies and bounces: radius, restitution, floor friction, and the share of the
    tangential velocity a bounce keeps when the contact ends rolling (5/7 for a solid sphere
    with an ideal grip; ``calibrated`` measures it on the simulation's ball)."""

    radius: float = 0.12
    restitution: float = 0.8
    friction: float = 0.8
    roll_ratio: float = 5.0 / 7.0
    gravity: float = GRAVITY
    floor_z: float = 0.0
    # measured bounces (``calibrated``): rows (incoming normal speed, tangential / normal
    # speed, normal ratio, tangential ratio) on a grid; empty: ``restitution`` and
    # ``roll_ratio`` at every speed
    table: tuple[tuple[float, float, float, float], ...] = ()

    @property
    def rest_z(self) -> float:
        """The centre's height when the ball touches the floor."""
        return self.floor_z + self.radius

    def bounce(self, vel: np.ndarray) -> np.ndarray:
        """The velocity just after a floor bounce of a ball arriving with ``vel`` (no spin): the
        measured ratios where the model has a table; else friction takes mu (1 + e) |v_n| of
        the tangential speed while it slides, and it stops sliding at ``roll_ratio`` of it."""
        return np.array(self.bounce_xyz(float(vel[0]), float(vel[1]), float(vel[2])))

    def bounce_xyz(self, vx: float, vy: float, vz: float) -> tuple[float, float, float]:
        """``bounce`` on plain floats (the predictor's inner loop)."""
        vn = abs(vz)
        speed = math.hypot(vx, vy)
        e, keep = self.ratios(vn, speed / vn if vn > 1e-9 else 0.0)
        if speed < 1e-9:
            return 0.0, 0.0, e * vn
        if self.table:  # measured on the simulation's ball: sliding and rolling included
            return vx * keep, vy * keep, e * vn
        loss = min(self.friction * (1.0 + e) * vn, (1.0 - keep) * speed)
        f = 1.0 - loss / speed
        return vx * f, vy * f, e * vn

    def ratios(self, vn: float, slope: float = 1.0) -> tuple[float, float]:
        """(normal, tangential) velocity ratios of a bounce arriving at normal speed ``vn``
        with ``slope`` = tangential / normal speed (bilinear on the table's grid, clamped at
        its edges)."""
        if not self.table:
            return self.restitution, self.roll_ratio
        speeds, slopes, cell = self._grid
        i, wi = _bracket(speeds, vn)
        j, wj = _bracket(slopes, slope)
        c00, c01, c10, c11 = cell[i][j], cell[i][j + 1], cell[i + 1][j], cell[i + 1][j + 1]
        out = []
        for k in range(2):
            a = (1 - wj) * c00[k] + wj * c01[k]
            b = (1 - wj) * c10[k] + wj * c11[k]
            out.append((1 - wi) * a + wi * b)
        return out[0], out[1]

    @cached_property
    def _grid(self) -> tuple[list[float], list[float], list[list[tuple[float, float]]]]:
        """The table as sorted axes (two values at least each) and a cell matrix, built
        once: ``ratios`` runs in the predictor's loop."""
        speeds = sorted({r[0] for r in self.table})
        slopes = sorted({r[1] for r in self.table})
        by = {(r[0], r[1]): (r[2], r[3]) for r in self.table}
        return speeds, slopes, [[by[v, k] for k in slopes] for v in speeds]


def _bracket(grid: list[float], x: float) -> tuple[int, float]:
    """The cell [grid[i], grid[i + 1]] holding ``x`` and its weight (clamped to the grid)."""
    x = min(max(x, grid[0]), grid[-1])
    for i in range(len(grid) - 1):
        if x <= grid[i + 1]:
            return i, (x - grid[i]) / (grid[i + 1] - grid[i])
    return len(grid) - 2, 1.0


class Flight:
    """Segments of the predicted path, each (start time, position, velocity, vertical
    acceleration: -g in the air, 0 rolling). ``bounces`` lists the bounce times and points.

    The segments are plain floats: a planner step solves a few cubics per skill, where numpy's
    per-call overhead would cost more than the arithmetic; arrays (``t0``, ``p0``, ``v0``,
    ``az``) are built when asked for.
    """

    def __init__(self, segs: list[tuple[float, ...]]) -> None:
        self._segs = segs  # (t0, px, py, pz, vx, vy, vz, az)

    @cached_property
    def _arr(self) -> np.ndarray:
        return np.array(self._segs, dtype=np.float64)

    @property
    def t0(self) -> np.ndarray:
        return self._arr[:, 0]

    @property
    def p0(self) -> np.ndarray:
        return self._arr[:, 1:4]

    @property
    def v0(self) -> np.ndarray:
        return self._arr[:, 4:7]

    @property
    def az(self) -> np.ndarray:
        return self._arr[:, 7]

    @property
    def bounces(self) -> list[tuple[float, np.ndarray]]:
        return [(float(self.t0[k]), self.p0[k].copy()) for k in range(1, len(self.t0))]

    def at(self, times: np.ndarray | float) -> np.ndarray:
        """Positions [..., 3] at absolute ``times`` (the first segment extends backwards)."""
        t = np.asarray(times, dtype=np.float64)
        k = np.clip(np.searchsorted(self.t0, t, side="right") - 1, 0, len(self.t0) - 1)
        s = (t - self.t0[k])[..., None]
        acc = np.zeros(t.shape + (3,))
        acc[..., 2] = self.az[k]
        return self.p0[k] + self.v0[k] * s + 0.5 * acc * s * s

    def velocity(self, times: np.ndarray | float) -> np.ndarray:
        t = np.asarray(times, dtype=np.float64)
        k = np.clip(np.searchsorted(self.t0, t, side="right") - 1, 0, len(self.t0) - 1)
        out = self.v0[k].copy()
        out[..., 2] = out[..., 2] + self.az[k] * (t - self.t0[k])
        return out

    def closest(self, point: np.ndarray, t_from: float, t_to: float
                ) -> tuple[float, np.ndarray, float]:
        """argmin over t in [t_from, t_to] of |p(t) - point|: (t*, p(t*), distance). Exact per
        segment: the squared distance of a parabola is a quartic, its stationary points the
        real roots of a cubic."""
        cx, cy, cz = (float(x) for x in point)
        best_t, best_d, best_p = t_from, math.inf, (0.0, 0.0, 0.0)
        segs = self._segs
        for k, (t0, px, py, pz, vx, vy, vz, az) in enumerate(segs):
            hi = min(t_to, segs[k + 1][0]) if k + 1 < len(segs) else t_to
            lo = t_from if k == 0 else max(t_from, t0)
            if lo > hi:
                continue
            dx, dy, dz = px - cx, py - cy, pz - cz
            cands = [lo - t0, hi - t0]
            cands += [r for r in _cubic_roots(0.5 * az * az, 1.5 * az * vz,
                                              vx * vx + vy * vy + vz * vz + az * dz,
                                              dx * vx + dy * vy + dz * vz)
                      if lo - t0 <= r <= hi - t0]
            for s in cands:
                ex, ey, ez = dx + vx * s, dy + vy * s, dz + vz * s + 0.5 * az * s * s
                d = ex * ex + ey * ey + ez * ez
                if d < best_d:
                    best_t, best_d, best_p = t0 + s, d, (ex + cx, ey + cy, ez + cz)
        return best_t, np.array(best_p), math.sqrt(best_d)


def _cubic_roots(a: float, b: float, c: float, d: float) -> list[float]:
    """The real roots of a x^3 + b x^2 + c x + d (degenerate leading terms included)."""
    scale = max(abs(a), abs(b), abs(c), abs(d), 1e-300)
    if abs(a) < 1e-12 * scale:
        if abs(b) < 1e-12 * scale:
            return [-d / c] if abs(c) > 1e-12 * scale else []
        disc = c * c - 4 * b * d
        if disc < 0:
            return []
        r = math.sqrt(disc)
        return [(-c + r) / (2 * b), (-c - r) / (2 * b)]
    b, c, d = b / a, c / a, d / a  # depressed cubic x = y - b/3: y^3 + p y + q
    p = c - b * b / 3.0
    q = 2.0 * b ** 3 / 27.0 - b * c / 3.0 + d
    shift = -b / 3.0
    disc = q * q / 4.0 + p ** 3 / 27.0
    if disc > 0:
        r = math.sqrt(disc)
        return [math.copysign(abs(-q / 2 + r) ** (1 / 3), -q / 2 + r)
                + math.copysign(abs(-q / 2 - r) ** (1 / 3), -q / 2 - r) + shift]
    if p == 0:
        return [shift]
    m = 2.0 * math.sqrt(-p / 3.0)
    arg = max(-1.0, min(1.0, 3.0 * q / (p * m)))
    theta = math.acos(arg) / 3.0
    return [m * math.cos(theta - 2 * math.pi * k / 3) + shift for k in range(3)]


def hit_time(z: float, vz: float, g: float, rest: float) -> float:
    """Time until a centre at ``z`` moving at ``vz`` comes down to ``rest`` (inf if it never)."""
    h = z - rest
    if g <= 0:
        return math.inf if vz >= 0 else -h / vz
    return (vz + math.sqrt(vz * vz + 2.0 * g * max(h, 0.0))) / g


def predict(pos: np.ndarray, vel: np.ndarray, t: float, model: BallModel,
            horizon: float = 2.0, max_bounces: int = MAX_BOUNCES) -> Flight:
    """The flight from state (pos, vel) at time ``t`` over ``horizon`` seconds."""
    g, rest = model.gravity, model.rest_z
    px, py, pz = (float(x) for x in pos)
    vx, vy, vz = (float(x) for x in vel)
    segs = [(float(t), px, py, pz, vx, vy, vz, -g)]
    if pz <= rest + 1e-6 and abs(vz) < SETTLE_SPEED:  # already rolling
        segs[0] = (float(t), px, py, rest, vx, vy, 0.0, 0.0)
    else:
        now, end = float(t), float(t) + horizon
        for _ in range(max_bounces):
            dt = hit_time(pz, vz, g, rest)
            if now + dt > end:
                break
            px, py, pz = px + vx * dt, py + vy * dt, rest
            vx, vy, vz = model.bounce_xyz(vx, vy, vz - g * dt)
            now += dt
            rolling = vz < SETTLE_SPEED
            if rolling:
                vz = 0.0
            segs.append((now, px, py, pz, vx, vy, vz, 0.0 if rolling else -g))
            if rolling:
                break
    return Flight(segs)


CALIBRATION_SPEEDS = (0.5, 1.0, 2.0, 4.0, 6.0, 8.0, 10.0)  # m/s, normal
# tangential / normal speed; steeper than the first the ratios are the first's (the tangential
# ratio of a vertical drop is undefined)
CALIBRATION_SLOPES = (0.25, 0.5, 1.0, 2.0, 4.0)
CALIBRATION_PHASES = 4  # impact points spread over one step (the bounce depends on it)


def _one_bounce(model: mujoco.MjModel, data: mujoco.MjData, vn: float, slope: float,
                gap: float) -> tuple[float, float]:
    """Throw the ball at the floor from ``gap`` above it, normal speed ``vn``, tangential
    ``slope * vn``, no spin: (normal ratio, tangential ratio) at the end of the contact."""
    mujoco.mj_resetData(model, data)
    data.qpos[2] = model.geom_size[model.geom(OBJECT_GEOM).id, 0] + gap
    data.qvel[0], data.qvel[2] = slope * vn, -vn
    touched, vin = False, np.array([slope * vn, 0.0, -vn])
    for _ in range(4000):
        before = data.qvel[:3].copy()
        mujoco.mj_step(model, data)
        if data.ncon and not touched:
            touched, vin = True, before
        if touched and data.ncon == 0:
            break
    return float(data.qvel[2] / -vin[2]), float(data.qvel[0] / vin[0])


@lru_cache(maxsize=64)
def _bounce_table(radius: float, mass: float, restitution: float, friction: float,
                  timestep: float, integrator: int
                  ) -> tuple[tuple[float, float, float, float], ...]:
    """The simulation's ball (``build_object_scene``: the robot scene's floor and ball)
    bouncing at each of ``CALIBRATION_SPEEDS`` x ``CALIBRATION_SLOPES``, the ratios averaged
    over impact phases within a step."""
    ball = {"kind": "ball", "radius": radius, "mass": mass, "restitution": restitution,
            "friction": friction}
    model = build_object_scene(ball, timestep, integrator)
    data = mujoco.MjData(model)
    rows = []
    for vn in CALIBRATION_SPEEDS:
        for slope in CALIBRATION_SLOPES:
            got = [_one_bounce(model, data, vn, slope,
                               0.01 + vn * timestep * k / CALIBRATION_PHASES)
                   for k in range(CALIBRATION_PHASES)]
            e, kt = np.mean(got, axis=0)
            rows.append((float(vn), float(slope), float(e), float(kt)))
    return tuple(rows)


def calibrated(obj: dict, timestep: float = 0.005,
               integrator: int = int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST)) -> BallModel:
    """The ball model of a skill object (``SkillObject.to_dict`` layout) as the simulation
    bounces it: its radius and friction, and the normal and tangential ratios of the scene's
    ball bouncing at each speed and angle."""
    radius = float(obj.get("radius", 0.12))
    e = float(obj.get("restitution", 0.8))
    mu = float(obj.get("friction", 0.8))
    mass = float(obj.get("mass") or 0.6)
    table = _bounce_table(radius, mass, e, mu, float(timestep), int(integrator))
    return BallModel(radius=radius, restitution=e, friction=mu,
                     roll_ratio=float(np.mean([r[3] for r in table])), table=table)
