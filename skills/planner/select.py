"""Which skill answers an incoming ball, where and when (TaskNPoint, sec. 5).

For each skill a with nominal contact point c_a and lead time T_a, the planner takes the time
of closest approach t*_a = argmin_t |p(t) - c_a| on the predicted path and picks
a* = argmin_a |p(t*_a) - c_a| among the feasible skills. A skill is infeasible when it is too
late (t*_a - now < T_a: its motion could not reach the contact in time) or out of reach (the
point p(t*_a) lies outside its goal confidence region). The choice is locked once the chosen
skill's time to contact drops to its lead time (its motion starts then); after the lock the
skill stays and only its target point and contact time keep following the prediction until
contact.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from skills.goals import ConfidenceRegion, confidence_region
from skills.planner.ballistics import Flight
from skills.skill import Skill

TOO_LATE = "too late"
OUT_OF_REACH = "out of reach"


def lead_time(skill: Skill, lead_s: float = 1.0) -> float:
    """T_a: from the start of the skill's execution (``lead_s`` before its interaction window,
    as evaluations start it, or its first frame) to its nominal contact."""
    fps = skill.nominal.frame / skill.nominal.time_s if skill.nominal.time_s > 0 else None
    lo = skill.interaction.window[0]
    lo_s = lo / fps if fps else 0.0
    start = max(0.0, lo_s - float(lead_s))
    return float(skill.nominal.time_s - start)


@dataclass(frozen=True)
class SkillOption:
    """One skill as the planner sees it, in world coordinates."""

    name: str
    contact: np.ndarray  # c_a, the nominal contact point
    lead_s: float  # T_a
    region: ConfidenceRegion  # where the skill reaches

    def __post_init__(self) -> None:
        # the ellipsoid test as floats: it runs for every skill at every planning step
        rows = tuple(tuple(float(x) for x in self.region.axes[:, i]) for i in range(3))
        object.__setattr__(self, "_reach", (tuple(float(x) for x in self.region.centre), rows,
                                            tuple(float(r) for r in self.region.radii)))

    def reaches(self, point: np.ndarray) -> bool:
        """Whether ``point`` lies in the skill's goal confidence region (``region.contains``
        for one point)."""
        centre, axes, radii = self._reach
        d = [float(point[i]) - centre[i] for i in range(3)]
        q = 0.0
        for axis, r in zip(axes, radii, strict=True):
            local = axis[0] * d[0] + axis[1] * d[1] + axis[2] * d[2]
            if r > 1e-12:
                q += (local / r) ** 2
            elif abs(local) > 1e-12:
                return False
        return q <= 1.0

    @classmethod
    def of(cls, skill: Skill, origin: np.ndarray | None = None, lead_s: float = 1.0
           ) -> SkillOption:
        """A skill placed with its motion's frame at ``origin`` (a translation: the robot
        stands where the demonstration did, shifted). c_a is the centre of its goal region:
        the nominal contact, moved by the region's mean offset if it has one."""
        shift = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
        region = confidence_region(skill.nominal.position, skill.goal)
        region = ConfidenceRegion(centre=region.centre + shift, axes=region.axes,
                                  radii=region.radii)
        return cls(name=skill.name, contact=region.centre.copy(),
                   lead_s=lead_time(skill, lead_s), region=region)


@dataclass
class Candidate:
    """One skill's closest approach at a planning step."""

    time: float  # t*_a (absolute)
    point: np.ndarray  # p(t*_a)
    distance: float  # |p(t*_a) - c_a|
    reason: str | None  # None if feasible, else TOO_LATE / OUT_OF_REACH


@dataclass
class Decision:
    """What the planner tells the policy at ``now``."""

    now: float
    skill: int | None  # index into the options, None: nothing to do (yet, or at all)
    target: np.ndarray | None  # where the interaction link should meet the ball
    contact_time: float | None  # when (absolute)
    locked: bool
    candidates: list[Candidate] = field(default_factory=list)

    @property
    def time_to_contact(self) -> float | None:
        return None if self.contact_time is None else self.contact_time - self.now


class Planner:
    """Selection, timing and the lock over a library of ``SkillOption`` (one ball)."""

    def __init__(self, options: list[SkillOption], horizon: float = 2.0,
                 late_tol: float = 0.02, lock_tol: float = 0.02) -> None:
        """``late_tol``: how far past its lead time a skill may still start, and ``lock_tol``:
        how far before it the choice locks. A planner stepping at the control rate sees the
        lead time fall between two steps: both default to one 50 Hz control step."""
        if not options:
            raise ValueError("the planner needs at least one skill")
        self.options = options
        self.horizon = float(horizon)
        self.late_tol = float(late_tol)
        self.lock_tol = float(lock_tol)
        self.locked: int | None = None
        self.lock_time: float | None = None
        self.last: Decision | None = None

    def reset(self) -> None:
        self.locked, self.lock_time, self.last = None, None, None

    def candidates(self, flight: Flight, now: float) -> list[Candidate]:
        out = []
        for opt in self.options:
            t, p, d = flight.closest(opt.contact, now, now + self.horizon)
            reason = None
            if not opt.reaches(p):
                reason = OUT_OF_REACH
            elif t - now < opt.lead_s - self.late_tol:
                reason = TOO_LATE
            out.append(Candidate(time=t, point=p, distance=d, reason=reason))
        return out

    def step(self, flight: Flight, now: float) -> Decision:
        """Plan at ``now`` on the latest predicted ``flight``."""
        now = float(now)
        if self.locked is not None:
            opt = self.options[self.locked]
            t, p, d = flight.closest(opt.contact, now, now + self.horizon)
            cand = Candidate(time=t, point=p, distance=d, reason=None)
            self.last = Decision(now, self.locked, p, t, True, [cand])
            return self.last
        cands = self.candidates(flight, now)
        feasible = [i for i, c in enumerate(cands) if c.reason is None]
        if not feasible:
            self.last = Decision(now, None, None, None, False, cands)
            return self.last
        best = min(feasible, key=lambda i: cands[i].distance)
        c = cands[best]
        if c.time - now <= self.options[best].lead_s + self.lock_tol:
            self.locked, self.lock_time = best, now
        self.last = Decision(now, best, c.point, c.time, self.locked is not None, cands)
        return self.last

    def why_not(self) -> str | None:
        """Why the last step chose nothing: every skill's reason, the commonest first."""
        if self.last is None or self.last.skill is not None:
            return None
        reasons = [c.reason for c in self.last.candidates if c.reason]
        if not reasons:
            return None
        return max(set(reasons), key=reasons.count) if len(set(reasons)) > 1 else reasons[0]

