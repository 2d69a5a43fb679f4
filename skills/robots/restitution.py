"""A coefficient of restitution for MuJoCo contacts, calibrated by a drop test.

MuJoCo has no restitution coefficient: a contact is a soft constraint whose reference
acceleration is ``-b v - k r`` (``solref`` in its direct form (-k, -b)), mixed with the free
motion by the impedance ``d`` (``solimp``). A spring-damper contact lasting a few 5 ms steps
bounces by an amount that depends on where in a step the impact falls (measured here: 0.46 to
0.61 for a requested 0.5, over drop heights of 0.3 to 2 m). A damping-dominated contact that
reverses the normal velocity within one step does not: with ``b = (1 + e') / dt``, a near-hard
impedance and a weak position term (``k``, which only pushes out the penetration of the impact
step; the impedance carries static loads, ~1 mm at 1 g), the bounce is
``e' + O(0.01)`` at any drop height. ``e'`` is then calibrated by bisection so that a ball
dropped from ``DROP_HEIGHT`` bounces back to ``e^2`` of it (the bounce ratio
``sqrt(h_bounce / h_drop)`` is ``e``), once per (e, timestep, integrator).
"""

from __future__ import annotations

import math
from functools import lru_cache

import mujoco

STIFFNESS = 100.0  # 1/s^2: the position term (penetration recovery)
IMPEDANCE = 0.99  # constant: d0 = dmax
SOLIMP = [IMPEDANCE, IMPEDANCE, 0.001, 0.5, 2.0]
DROP_HEIGHT = 1.0  # m, the calibration drop (ball bottom above the floor)
_RADIUS, _MASS = 0.12, 0.6  # the calibration ball (the bounce does not depend on them)


def solref_for(e_prime: float, timestep: float) -> list[float]:
    """The direct-form solref (-k, -b) that reverses ``e_prime`` of the normal velocity in
    one step."""
    return [-STIFFNESS, -(1.0 + e_prime) / timestep]


def bounce_ratio(solref: list[float], solimp: list[float], timestep: float,
                 integrator: int = int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST),
                 drop_height: float = DROP_HEIGHT, radius: float = _RADIUS,
                 mass: float = _MASS) -> float:
    """Drop a ball with these contact parameters on a plane: sqrt(bounce apex / drop height),
    both measured at the ball's bottom."""
    spec = mujoco.MjSpec()
    spec.option.timestep = timestep
    spec.option.integrator = integrator
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 1])
    body = spec.worldbody.add_body(pos=[0, 0, drop_height + radius])
    body.add_freejoint()
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius, 0, 0], mass=mass,
                  solref=solref, solimp=solimp, priority=1, condim=6)
    model = spec.compile()
    data = mujoco.MjData(model)
    rising, top = False, -math.inf
    for _ in range(int(4.0 * math.sqrt(2 * drop_height / 9.81) / timestep) + 50):
        mujoco.mj_step(model, data)
        if data.qvel[2] > 0:
            rising = True
        if rising:
            top = max(top, float(data.qpos[2]))
            if data.qvel[2] < 0:
                break
    if not rising:
        return 0.0
    return math.sqrt(max(top - radius, 0.0) / drop_height)


@lru_cache(maxsize=256)
def _calibrated(e: float, timestep: float, integrator: int) -> float:
    """The e' of ``solref_for`` whose drop test bounces by ``e`` (bisection; monotonic)."""
    lo, hi = 0.0, 1.0
    for _ in range(18):
        mid = 0.5 * (lo + hi)
        if bounce_ratio(solref_for(mid, timestep), SOLIMP, timestep, integrator) < e:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def contact_params(restitution: float, timestep: float,
                   integrator: int = int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST),
                   ) -> tuple[list[float], list[float]]:
    """(solref, solimp) of an object geom (with a priority over what it touches, so that its
    parameters rule its contacts) that bounces off the floor with ``restitution``."""
    e = float(restitution)
    if not (math.isfinite(e) and 0.0 <= e <= 1.0):
        raise ValueError(f"restitution must be in [0, 1], got {restitution!r}")
    if not (math.isfinite(timestep) and timestep > 0):
        raise ValueError(f"timestep must be positive, got {timestep!r}")
    e_prime = 0.0 if e == 0.0 else _calibrated(round(e, 4), float(timestep), int(integrator))
    return solref_for(e_prime, timestep), list(SOLIMP)
