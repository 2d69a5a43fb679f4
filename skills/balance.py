"""A centre-of-mass path that a robot standing on its planted feet can follow.

A motion reconstructed from one camera leans where its depth is wrong, and a robot scaled
from a person has other proportions: the dancer's retargeted reference carried its centre of
mass 35 cm beside the foot it stood on. No floating base holds that. Moving the CoM over the
foot frame by frame is not enough either: shifting the weight 30 cm in 0.1 s asks the feet for
three times the body's weight sideways.

The condition a standing body must meet is on its zero-moment point (ZMP): with the CoM at
height ``z`` and horizontal acceleration ``a`` the floor's reaction acts at ``c - z / g * a``,
and the feet can only push from inside their support polygon. ``zmp_path`` finds the CoM path
nearest the motion's own whose ZMP stays inside the planted soles' polygon on every frame with
a foot planted (a quadratic programme, solved with DAQP through qpsolvers, in overlapping
windows for long motions); retargeting then aims the CoM at it (``skills.retarget.solve``).
The CoM's height is kept; the cart-table model ignores the limbs' angular momentum.
"""

from __future__ import annotations

import numpy as np
import qpsolvers
from scipy.spatial import ConvexHull, QhullError

GRAVITY = 9.81
WINDOW = 240  # frames per programme; windows overlap by ``OVERLAP``
OVERLAP = 40
SLACK_WEIGHT = 1e4  # per m^2 a ZMP lies outside its polygon


def shrunk_hull(corners: np.ndarray, margin: float) -> np.ndarray | None:
    """[E, 3] edge equations ``n . p + b <= 0`` of the corners' convex hull shrunk by
    ``margin`` towards its centroid; None for a degenerate polygon."""
    try:
        hull = ConvexHull(corners)
    except QhullError:
        return None
    ring = corners[hull.vertices]
    centre = ring.mean(axis=0)
    size = float(np.linalg.norm(ring - centre, axis=1).min())
    shrink = 1.0 - margin / max(size, 1e-9)
    if shrink <= 0.05:
        return None
    try:
        return ConvexHull(centre + (ring - centre) * shrink).equations
    except QhullError:
        return None


def lever(com: np.ndarray, fps: float) -> np.ndarray:
    """[T] ``z / (g + z'')`` per frame of a CoM path [T, 3]: how far horizontal acceleration
    moves the ZMP (a landing's vertical deceleration presses the feet harder and shortens it;
    the denominator is kept above a fifth of g, where the feet barely carry the body)."""
    zacc = np.zeros(len(com))
    if len(com) > 2:
        zacc[1:-1] = (com[2:, 2] - 2 * com[1:-1, 2] + com[:-2, 2]) * fps * fps
    return com[:, 2] / np.maximum(GRAVITY + zacc, 0.2 * GRAVITY)


def zmp(com: np.ndarray, fps: float) -> np.ndarray:
    """[T, 2] the zero-moment point of a CoM path [T, 3] (cart-table model with the CoM's
    vertical acceleration; the first and last frames read as standing still)."""
    acc = np.zeros((len(com), 2))
    if len(com) > 2:
        acc[1:-1] = (com[2:, :2] - 2 * com[1:-1, :2] + com[:-2, :2]) * fps * fps
    return com[:, :2] - lever(com, fps)[:, None] * acc


def _second_difference(n: int) -> np.ndarray:
    """[n, n] rows ``x[t+1] - 2 x[t] + x[t-1]`` (zero rows at the ends)."""
    D = np.zeros((n, n))
    for t in range(1, n - 1):
        D[t, t - 1:t + 2] = (1.0, -2.0, 1.0)
    return D


def _window(com: np.ndarray, hulls: list[np.ndarray | None], fps: float,
            smooth_s: float, max_shift: float, fixed: np.ndarray | None = None) -> np.ndarray:
    """The programme on one window: the CoM's xy [n, 2]. Its variable is the shift ``d``
    from the motion's own CoM, kept small and smooth (``|d|^2 + smooth_s^4 |d''|^2``): where
    the motion balances already it is left as it is. Each frame's ZMP may leave the polygon
    only by a slack that costs ``SLACK_WEIGHT`` per square metre, so a frame no path can
    balance (a stance that starts with the body far off it) is balanced as far as it can be
    rather than leaving the whole window unsolved. ``fixed`` [m, 2]: the shifts of the first
    ``m`` frames, as the window before solved them."""
    n = len(com)
    D = _second_difference(n) * fps * fps  # acceleration, m/s^2
    eye = np.eye(n)
    z0, arm = zmp(com, fps), lever(com, fps)
    rows, rhs, owner = [], [], []  # owner: the slack variable (frame) of each row
    k = 0
    for t, eq in enumerate(hulls):
        if eq is None:
            continue
        L = eye[t] - arm[t] * D[t]  # the ZMP on frame t: z0[t] + L . d
        for nx, ny, b in eq:
            rows.append(np.concatenate([nx * L, ny * L]))
            rhs.append(-b - nx * z0[t, 0] - ny * z0[t, 1])
            owner.append(k)
        k += 1
    if not rows:
        return com[:, :2].copy()
    H1 = eye + smooth_s ** 4 * (D.T @ D)
    P = np.zeros((2 * n + k, 2 * n + k))
    P[:n, :n] = P[n:2 * n, n:2 * n] = H1  # x and y apart; the constraints couple them
    P[2 * n:, 2 * n:] = SLACK_WEIGHT * np.eye(k)
    G = np.zeros((len(rows), 2 * n + k))
    G[:, :2 * n] = np.array(rows)
    G[np.arange(len(rows)), 2 * n + np.array(owner)] = -1.0
    lb = np.full(2 * n + k, -max_shift)
    ub = np.full(2 * n + k, max_shift)
    lb[2 * n:], ub[2 * n:] = 0.0, np.inf
    if fixed is not None:
        m = len(fixed)
        lb[:m] = ub[:m] = fixed[:, 0]
        lb[n:n + m] = ub[n:n + m] = fixed[:, 1]
    x = qpsolvers.solve_qp(P, np.zeros(2 * n + k), G, np.array(rhs), lb=lb, ub=ub,
                           solver="daqp")
    if x is None:  # the solver gave up: the motion as it was
        return com[:, :2].copy()
    return com[:, :2] + np.stack([x[:n], x[n:2 * n]], axis=1)


def zmp_path(com: np.ndarray, polygons: list[np.ndarray | None], fps: float,
             margin: float = 0.02, smooth_s: float = 0.1, max_shift: float = 0.1
             ) -> np.ndarray:
    """[T, 2] the CoM path nearest ``com`` [T, 3] whose ZMP lies inside each frame's polygon
    (corners [N, 2] of the planted soles; None on a frame with no foot planted), shrunk by
    ``margin``; ``smooth_s`` weighs the path's acceleration (``smooth_s**4 |c''|^2`` against
    ``|c - c0|^2``), each coordinate moved by at most ``max_shift``. Where no such path keeps
    it inside, the one that leaves it the least.

    Only the ZMP is held: a CoM beside the stance foot is no fault by itself (a body swinging
    onto its foot passes over the edge slowing down), and holding the capture point inside
    too asked for shifts the planted feet could not give (the dancer's keypoint error rose to
    78 cm where this stays at 42)."""
    T = len(com)
    hulls = [None if c is None else shrunk_hull(c, margin) for c in polygons]
    out = com[:, :2].copy()
    start, fixed = 0, None
    while True:
        end = min(T, start + WINDOW)
        out[start:end] = _window(com[start:end], hulls[start:end], fps, smooth_s, max_shift,
                                 fixed)
        if end == T:
            return out
        # the next window starts inside this one and keeps its first two frames as solved
        # (position and velocity carry over, so the ZMP has no seam); the rest of the overlap,
        # solved here without the frames after it, is solved again there
        start = end - OVERLAP
        fixed = out[start:start + 2] - com[start:start + 2, :2]
