"""The support polygon of the feet on the floor, and where a centre of mass stands to it.

Shared by retargeting (which moves a standing body's centre of mass over its planted feet) and
the plausibility check (which reports how far a reference's centre of mass leaves them), so
the two measure balance with the same polygon.
"""

from __future__ import annotations

import mujoco
import numpy as np
from scipy.spatial import ConvexHull, QhullError

FOOT_HALF_WIDTH_M = 0.035  # a sole's polygon: heel to toe, this wide either side


def footprint(data: mujoco.MjData, model: mujoco.MjModel, site: str,
              half_width: float = FOOT_HALF_WIDTH_M) -> np.ndarray:
    """[4, 2] corners of one foot's sole on the floor: heel and toe sites, widened sideways
    (a robot without them: 8 cm either side of the foot site along its x axis)."""
    side = "left" if site.startswith("left") else "right"
    heel, toe = f"{side}_heel", f"{side}_toe"
    sid = model.site(site).id
    if (mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, heel) < 0
            or mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, toe) < 0):
        c = data.site_xpos[sid][:2]
        R = data.site_xmat[sid].reshape(3, 3)
        fwd, lat = R[:2, 0] * 0.08, R[:2, 1] * half_width
        return np.array([c + fwd + lat, c + fwd - lat, c - fwd + lat, c - fwd - lat])
    h = data.site_xpos[model.site(heel).id][:2]
    t = data.site_xpos[model.site(toe).id][:2]
    d = t - h
    n = np.array([-d[1], d[0]]) / (np.linalg.norm(d) + 1e-9) * half_width
    return np.array([h + n, h - n, t + n, t - n])


def outside(point: np.ndarray, corners: np.ndarray) -> float:
    """How far ``point`` [2] lies outside the convex hull of ``corners`` [N, 2] (0 inside)."""
    try:
        hull = ConvexHull(corners)
    except QhullError:  # degenerate soles (heel over toe): the distance to the nearest corner
        return float(np.min(np.linalg.norm(corners - point, axis=1)))
    eq = hull.equations  # a x + b y + c <= 0 inside, (a, b) unit
    return float(max(0.0, np.max(eq[:, :2] @ point + eq[:, 2])))
