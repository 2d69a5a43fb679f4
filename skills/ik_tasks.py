"""Inverse-kinematics tasks of the retargeting solve that mink does not have: a batch of
point targets in one task, and tasks on signed distances (a hand on a ball's surface, a limb
pushed out of the body).

mink's ``FrameTask`` is one frame's SE(3) error, its Jacobian and its Python bookkeeping; the
solve holds some twenty position-only keypoint targets per frame, so one task for all of them
(``PointsTask``) is most of what an IK step costs saved, with the same least-squares objective.
"""

from __future__ import annotations

import abc

import mink
import mujoco
import numpy as np


def hand_ball_distance(model: mujoco.MjModel, data: mujoco.MjData, geoms: list[int],
                       ball_geom: int, distmax: float = 1.0) -> tuple[float, int, np.ndarray]:
    """Signed distance (MuJoCo, negative = inside) from the nearest of ``geoms`` to the ball,
    that geom (-1 if none within ``distmax``) and its point nearest to the ball's centre."""
    best, best_g, point, buf = distmax, -1, np.zeros(3), np.zeros(6)
    for g in geoms:
        d = mujoco.mj_geomDistance(model, data, g, ball_geom, distmax, buf)
        if d < best:
            best, best_g, point = d, g, buf[:3].copy()
    return float(best), best_g, point


class DistanceTask(mink.Task):
    """A mink task whose error and Jacobian come from one geometric query (``_linearise``):
    the solver's fused residual path calls it once per iteration, not twice."""

    @abc.abstractmethod
    def _linearise(self, configuration: mink.Configuration) -> tuple[np.ndarray, np.ndarray]:
        """(error [k], Jacobian [k, nv]) from one query of the current configuration."""

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        return self._linearise(configuration)[0]

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        return self._linearise(configuration)[1]

    def compute_qp_residual(self, configuration: mink.Configuration
                            ) -> tuple[np.ndarray, np.ndarray, float]:
        return self._weighted_residual(*self._linearise(configuration))


class BallSurfaceTask(DistanceTask):
    """Drives the signed distance between one hand's geoms and the ball sphere to ``gap``.

    A position task on the hand centre cannot know how thick the hand is or how it is turned;
    the distance itself can: for a sphere of centre c and radius R it is |p - c| - R with p the
    hand point nearest to c (MuJoCo's fromto, inside the ball or not), so its Jacobian is
    u^T J_p with u = (p - c) / |p - c|. The ball is a mocap body: it does not move with q.
    """

    def __init__(self, geoms: list[int], ball_geom: int, cost: float, gap: float = 0.0):
        super().__init__(cost=np.array([float(cost)]), gain=1.0)
        self.geoms = list(geoms)
        self.ball_geom = ball_geom
        self.gap = float(gap)

    def _linearise(self, configuration: mink.Configuration) -> tuple[np.ndarray, np.ndarray]:
        """Error [1] and Jacobian [1, nv] from one distance query."""
        model, data = configuration.model, configuration.data
        d, g, p = hand_ball_distance(model, data, self.geoms, self.ball_geom)
        u = p - data.geom_xpos[self.ball_geom]
        n = float(np.linalg.norm(u))
        row = np.zeros((1, model.nv))
        if g >= 0 and n >= 1e-9:  # else out of range, or the ball's centre inside the hand
            jac = np.zeros((3, model.nv))
            mujoco.mj_jac(model, data, jac, None, p, int(model.geom_bodyid[g]))
            row[0] = (u / n) @ jac
        return np.array([d - self.gap]), row



class SeparationTask(DistanceTask):
    """Drives the signed distance of each given geom pair up to ``margin``: pushes a limb that
    ended a frame inside the trunk (or the other leg) back out. A collision-avoidance limit
    only forbids approaching; it cannot undo a penetration that a large step let through.

    d(distance)/dq = n^T (J_2 - J_1) at the two witness points, n the separating direction.
    """

    def __init__(self, pairs: list[tuple[int, int]], cost: float, margin: float):
        super().__init__(cost=np.full(len(pairs), float(cost)), gain=1.0)
        self.pairs = list(pairs)
        self.margin = float(margin)

    def _linearise(self, configuration: mink.Configuration) -> tuple[np.ndarray, np.ndarray]:
        model, data = configuration.model, configuration.data
        err = np.zeros(len(self.pairs))
        jac = np.zeros((len(self.pairs), model.nv))
        fromto = np.zeros(6)
        j1, j2 = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        for i, (g1, g2) in enumerate(self.pairs):
            d = mujoco.mj_geomDistance(model, data, g1, g2, self.margin + 0.05, fromto)
            if d >= self.margin:
                continue
            n = fromto[3:] - fromto[:3]
            norm = float(np.linalg.norm(n))
            if norm < 1e-9:
                continue
            n = np.sign(d if d != 0 else 1.0) * n / norm
            mujoco.mj_jac(model, data, j2, None, fromto[3:], int(model.geom_bodyid[g2]))
            mujoco.mj_jac(model, data, j1, None, fromto[:3], int(model.geom_bodyid[g1]))
            err[i] = d - self.margin
            jac[i] = n @ (j2 - j1)
        return err, jac



def pair_list(model: mujoco.MjModel, groups: list) -> list[tuple[int, int]]:
    """Geom id pairs of ``(geoms_a, geoms_b)`` groups (e.g. ``self_collision_pairs``)."""
    return sorted({(min(a, b), max(a, b)) for ga, gb in groups for a in ga for b in gb
                   if model.geom_bodyid[a] != model.geom_bodyid[b]})


def min_pair_distance(model: mujoco.MjModel, data: mujoco.MjData,
                      pairs: list[tuple[int, int]], distmax: float = 0.05
                      ) -> tuple[float, list[tuple[int, int]]]:
    """The smallest signed distance among ``pairs`` (capped at ``distmax``) and the pairs
    closer than 0."""
    best, inside = distmax, []
    for a, b in pairs:
        d = mujoco.mj_geomDistance(model, data, a, b, distmax, None)
        best = min(best, d)
        if d < 0:
            inside.append((a, b))
    return float(best), inside


class PointsTask(mink.Task):
    """Position targets for many robot points (sites or body origins) in one task: error
    ``p_i - target_i`` in world coordinates and Jacobian the points' translational Jacobians
    (``mj_jac``), each weighted by its own cost. A point without a target this frame
    (``set_targets``) has zero weight.

    The same objective as one position-only ``mink.FrameTask`` per point aimed at the frame's
    current rotation, without the per-frame SE(3) logarithms and target copies."""

    def __init__(self, model: mujoco.MjModel, frames: list[tuple[str, str]], costs: list[float]):
        self._costs = np.repeat(np.asarray(costs, dtype=np.float64), 3)
        super().__init__(cost=np.zeros_like(self._costs), gain=1.0)
        self.names = [name for name, _ in frames]
        sites = np.array([kind == "site" for _, kind in frames], dtype=bool)
        ids = np.array([model.site(n).id if s else model.body(n).id
                        for n, s in zip(self.names, sites, strict=True)], dtype=int)
        self._site_rows, self._body_rows = np.flatnonzero(sites), np.flatnonzero(~sites)
        self._site_ids, self._body_ids = ids[sites], ids[~sites]
        self._bodies = ids.copy()  # the body each point moves with (mj_jac)
        self._bodies[sites] = model.site_bodyid[ids[sites]]
        self.targets = np.zeros((len(frames), 3))
        self.active = np.zeros(len(frames), dtype=bool)
        self._jac = np.zeros((3, model.nv))

    def set_targets(self, targets: np.ndarray, active: np.ndarray) -> None:
        """Targets [K, 3] and which of them hold this frame [K]."""
        self.targets[:] = targets
        self.active[:] = active
        self.cost = np.where(np.repeat(self.active, 3), self._costs, 0.0)

    def positions(self, data: mujoco.MjData) -> np.ndarray:
        """[K, 3] the points now."""
        pos = np.empty_like(self.targets)
        pos[self._site_rows] = data.site_xpos[self._site_ids]
        pos[self._body_rows] = data.xpos[self._body_ids]
        return pos

    def _linearise(self, configuration: mink.Configuration) -> tuple[np.ndarray, np.ndarray]:
        model, data = configuration.model, configuration.data
        pos = self.positions(data)
        jac = np.zeros((3 * len(self.targets), model.nv))
        for k in np.flatnonzero(self.active):
            mujoco.mj_jac(model, data, self._jac, None, pos[k], int(self._bodies[k]))
            jac[3 * k:3 * k + 3] = self._jac
        return (pos - self.targets).reshape(-1), jac

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        return (self.positions(configuration.data) - self.targets).reshape(-1)

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        return self._linearise(configuration)[1]

    def compute_qp_residual(self, configuration: mink.Configuration
                            ) -> tuple[np.ndarray, np.ndarray, float]:
        return self._weighted_residual(*self._linearise(configuration))
