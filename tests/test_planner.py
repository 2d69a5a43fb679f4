"""The incoming-ball planner on MuJoCo's own ball: filter, prediction, selection, lock."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from skills.examples.library import get_example
from skills.goals import GoalRegion, confidence_region
from skills.planner.ballistics import BallModel, calibrated, predict
from skills.planner.filter import BallFilter, FilterConfig
from skills.planner.select import OUT_OF_REACH, TOO_LATE, Planner, SkillOption, lead_time
from skills.robots import get_robot
from skills.robots.scene import OBJECT_JOINT, build_scene_model

BALL = {"kind": "ball", "radius": 0.12, "mass": 0.6, "restitution": 0.8, "friction": 0.8}
RATE = 240.0  # Hz, the tracker
NOISE = 0.003  # m


class Throw:
    """A ball thrown in the robot's scene (the robot far away): MuJoCo's trajectory."""

    _model: mujoco.MjModel | None = None

    def __init__(self, pos, vel, seconds: float) -> None:
        if Throw._model is None:
            Throw._model = build_scene_model(get_robot("humanoid"), BALL)
        m = Throw._model
        d = mujoco.MjData(m)
        qa = m.jnt_qposadr[m.joint(OBJECT_JOINT).id]
        va = m.jnt_dofadr[m.joint(OBJECT_JOINT).id]
        d.qpos[qa:qa + 3] = pos
        d.qvel[va:va + 3] = vel
        mujoco.mj_forward(m, d)
        n = int(seconds / m.opt.timestep)
        self.t = np.zeros(n)
        self.p = np.zeros((n, 3))
        self.v = np.zeros((n, 3))
        for i in range(n):
            self.t[i], self.p[i], self.v[i] = d.time, d.qpos[qa:qa + 3], d.qvel[va:va + 3]
            mujoco.mj_step(m, d)
        self.dt = float(m.opt.timestep)

    def at(self, t: float) -> np.ndarray:
        """The position at ``t``, linear between the simulation's steps."""
        return np.array([np.interp(t, self.t, self.p[:, k]) for k in range(3)])

    def velocity_at(self, t: float) -> np.ndarray:
        return np.array([np.interp(t, self.t, self.v[:, k]) for k in range(3)])

    def bounce(self) -> tuple[float, np.ndarray]:
        """MuJoCo's first bounce: where its last free-flight step before the floor contact
        meets the floor (a step is vx dt long, 4 cm at 8 m/s: the contact step itself does not
        say where within it the ball landed)."""
        i = int(np.flatnonzero((self.v[:-1, 2] < 0) & (self.v[1:, 2] > 0))[0])
        while self.p[i, 2] <= BALL["radius"] + 1e-3:
            i -= 1
        p, v = self.p[i], self.v[i]
        h = p[2] - BALL["radius"]
        s = (v[2] + np.sqrt(v[2] ** 2 + 2 * 9.81 * h)) / 9.81
        return float(self.t[i] + s), p + v * s + np.array([0.0, 0.0, -0.5 * 9.81 * s * s])


def _track(throw: Throw, until: float, rng, noise=NOISE, dropout=0.0, start=0.0):
    f = BallFilter(calibrated(BALL, throw.dt), FilterConfig(meas_std=noise))
    for t in np.arange(start, until + 1e-9, 1.0 / RATE):
        z = None if rng.random() < dropout else throw.at(t) + rng.normal(0.0, noise, 3)
        f.update(t, z)
    return f


def _random_throw(rng) -> Throw:
    """From 5-7 m in front, 1-2 m high, at 4-8 m/s towards the origin, slightly upwards."""
    dist, h = rng.uniform(5, 7), rng.uniform(1, 2)
    az = rng.uniform(-0.2, 0.2)
    pos = np.array([dist * np.cos(az), dist * np.sin(az), h])
    speed, elev = rng.uniform(4, 8), rng.uniform(0.0, 0.3)
    to = -pos[:2] / np.linalg.norm(pos[:2])
    vel = np.array([*(speed * np.cos(elev) * to), speed * np.sin(elev)])
    return Throw(pos, vel, 2.0)


def test_the_filter_converges_on_noisy_flights() -> None:
    """3 mm noise at 240 Hz: after 0.2 s the position is within 1 cm and the velocity within
    5 cm/s of MuJoCo's ball."""
    rng = np.random.default_rng(1)
    for _ in range(5):
        throw = _random_throw(rng)
        f = _track(throw, 0.2, rng)
        assert np.linalg.norm(f.position - throw.at(f.t)) < 0.01
        assert np.linalg.norm(f.velocity - throw.velocity_at(f.t)) < 0.05


def test_the_filter_rides_out_dropouts_and_outliers() -> None:
    rng = np.random.default_rng(2)
    throw = _random_throw(rng)
    f = BallFilter(calibrated(BALL, throw.dt))
    for i, t in enumerate(np.arange(0.0, 0.4, 1.0 / RATE)):
        z = throw.at(t) + rng.normal(0.0, NOISE, 3)
        if rng.random() < 0.3:
            z = None if i % 2 else np.full(3, np.nan)  # dropouts, both spellings
        if i == 40:
            z = throw.at(t) + np.array([0.0, 0.5, 0.0])  # a tracker glitch
        f.update(t, z)
    assert f.skipped >= 1, "the glitch was fused"
    assert np.linalg.norm(f.position - throw.at(f.t)) < 0.01
    assert np.linalg.norm(f.velocity - throw.velocity_at(f.t)) < 0.05
    with pytest.raises(ValueError, match="older"):
        f.update(f.t - 0.1, throw.at(0.0))


def test_predictions_through_one_bounce_match_mujoco() -> None:
    """Throws that bounce once before the robot: the bounce point predicted 0.2 s into the
    flight, and the position at a contact 0.3 s after the bounce predicted from what the
    tracker saw until 0.15 s before it, within 2 cm of MuJoCo's ball."""
    rng = np.random.default_rng(3)
    done = 0
    while done < 6:
        pos = np.array([rng.uniform(6, 8), rng.uniform(-0.5, 0.5), rng.uniform(1.5, 2.2)])
        vel = np.array([-rng.uniform(6, 9), rng.uniform(-0.3, 0.3), rng.uniform(-2, 0)])
        throw = Throw(pos, vel, 2.0)
        t_b, p_b = throw.bounce()
        if not 0.4 < t_b < 1.2:
            continue
        f = _track(throw, 0.2, rng)
        flight = f.flight(2.0)
        (t_pred, p_pred), = flight.bounces[:1]
        assert abs(t_pred - t_b) < 0.01
        assert np.linalg.norm(p_pred[:2] - p_b[:2]) < 0.02
        contact = t_b + 0.3
        f = _track(throw, contact - 0.15, rng)
        assert np.linalg.norm(f.flight(1.0).at(contact) - throw.at(contact)) < 0.02
        done += 1


def test_the_calibrated_bounce_is_the_simulations() -> None:
    """The ball model's bounce against MuJoCo's at another angle than its calibration."""
    model = calibrated(BALL, 0.005)
    throw = Throw(np.array([5.0, 0.0, 1.0]), np.array([-5.0, 0.3, 1.0]), 1.0)
    t_b, _ = throw.bounce()
    i = int(np.searchsorted(throw.t, t_b))
    vin, vout = throw.v[i - 2], throw.v[i + 3]
    vin = vin + np.array([0.0, 0.0, -9.81 * 2 * throw.dt])
    pred = model.bounce(vin)
    assert np.allclose(pred[:2], vout[:2], atol=0.15)
    assert abs(pred[2] - vout[2]) < 0.2



@pytest.mark.parametrize("ball", [BALL, {"kind": "ball", "radius": 0.0335, "mass": 0.058,
                                         "restitution": 0.75, "friction": 0.6}])
def test_an_oblique_bounce_gains_no_energy(ball) -> None:
    """At every calibrated speed and angle the ball leaves the floor slower than it came and
    its normal ratio stays near the restitution (the floor's friction once fed the normal: a
    tennis ball at 6.6 m/s and twice that along the floor left 2.4 times faster upwards)."""
    model = calibrated(ball, 0.005)
    for vn, slope, e, keep in model.table:
        if vn >= 1.0:  # slower (a 5 cm drop) the contact's damping takes more
            assert abs(e - ball["restitution"]) < 0.1, (vn, slope, e)
        speed_in = vn * math.hypot(1.0, slope)
        speed_out = vn * math.hypot(e, slope * keep)
        assert speed_out <= speed_in + 1e-9, (vn, slope)


def test_the_closest_approach_is_exact() -> None:
    model = BallModel()
    flight = predict(np.array([6.0, 0.3, 1.5]), np.array([-7.0, 0.0, 1.0]), 0.0, model, 2.0)
    point = np.array([0.4, -0.3, 0.6])
    t, p, d = flight.closest(point, 0.0, 2.0)
    ts = np.linspace(0.0, 2.0, 200001)
    dist = np.linalg.norm(flight.at(ts) - point, axis=1)
    assert d <= dist.min() + 1e-9
    assert abs(t - ts[dist.argmin()]) < 1e-3
    assert np.allclose(p, flight.at(t))
    assert len(flight.bounces) >= 1


def _options() -> list[SkillOption]:
    """A forehand on the right and its mirror on the left, 0.6 s lead, 15 cm reach."""
    region = GoalRegion(offset_std=np.full(3, 0.05))
    out = []
    for name, y in (("forehand", -0.5), ("backhand", 0.5)):
        c = np.array([0.4, y, 1.0])
        out.append(SkillOption(name=name, contact=c, lead_s=0.6,
                               region=confidence_region(c, region)))
    return out


def _flight_through(point: np.ndarray, at: float):
    """A throw that passes ``point`` at time ``at`` at 6 m/s from +x."""
    v = np.array([-6.0, 0.0, 0.0])
    v[2] = 0.5 * 9.81 * at  # rises and falls back to the point's height at ``at``
    p0 = point - v * at + np.array([0.0, 0.0, 0.5 * 9.81 * at * at])
    return predict(p0, v, 0.0, BallModel(), 3.0)


def test_selection_picks_the_nearest_feasible_skill() -> None:
    planner = Planner(_options())
    d = planner.step(_flight_through(np.array([0.4, -0.45, 1.02]), 1.0), 0.0)
    assert d.skill == 0 and not d.locked
    assert d.candidates[1].reason == OUT_OF_REACH
    assert np.linalg.norm(d.target - np.array([0.4, -0.45, 1.02])) < 0.02
    assert abs(d.contact_time - 1.0) < 0.02
    planner.reset()
    d = planner.step(_flight_through(np.array([0.4, 0.48, 1.0]), 1.0), 0.0)
    assert d.skill == 1


def test_late_and_unreachable_balls_are_refused() -> None:
    planner = Planner(_options())
    d = planner.step(_flight_through(np.array([0.4, -0.5, 1.0]), 0.5), 0.0)
    assert d.skill is None and d.candidates[0].reason == TOO_LATE
    assert planner.why_not() in (TOO_LATE, OUT_OF_REACH)
    planner.reset()
    d = planner.step(_flight_through(np.array([0.4, 0.0, 1.0]), 1.0), 0.0)
    assert d.skill is None and planner.why_not() == OUT_OF_REACH


def test_the_choice_locks_at_the_lead_time_and_holds() -> None:
    planner = Planner(_options())
    flight = _flight_through(np.array([0.4, -0.46, 1.0]), 1.0)
    assert not planner.step(flight, 0.2).locked  # 0.8 s to contact > 0.6 s lead
    d = planner.step(flight, 0.41)
    assert d.locked and d.skill == 0 and planner.lock_time == pytest.approx(0.41)
    # the ball turns out to pass nearer the other skill: the skill stays, the target moves
    moved = _flight_through(np.array([0.4, 0.2, 1.1]), 1.0)
    d = planner.step(moved, 0.5)
    assert d.skill == 0 and d.locked
    assert np.linalg.norm(d.target - moved.closest(planner.options[0].contact, 0.5, 2.5)[1]) \
        < 1e-9


def test_lead_time_from_the_window_and_the_contact() -> None:
    ex = get_example("example-forehand")
    skill = ex.skill()
    fps = skill.nominal.frame / skill.nominal.time_s
    start = max(0.0, skill.interaction.window[0] / fps - 1.0)
    assert lead_time(skill) == pytest.approx(skill.nominal.time_s - start)
    assert 0.0 < lead_time(skill, 0.2) < lead_time(skill, 1.0)
    opt = SkillOption.of(skill, origin=np.array([1.0, 0.0, 0.0]))
    assert np.allclose(opt.contact, skill.nominal.position + np.array([1.0, 0.0, 0.0]))
    assert bool(opt.region.contains(opt.contact[None])[0]) and opt.reaches(opt.contact)
    rng = np.random.default_rng(0)
    pts = opt.contact + rng.normal(0.0, 0.1, (200, 3))
    assert [opt.reaches(p) for p in pts] == opt.region.contains(pts).tolist()
