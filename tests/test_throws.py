"""Throws at a library in MuJoCo: the planner picks and times the skill, the link meets the
ball (or the miss says why).

The policy is the pure reference tracker of residual actions (zero residual), which lags the
reference: the throws are aimed where its racket really is at the nominal contact time (a
rollout measures it), in a tight goal region around that point. The physics is deterministic
(randomisation off, one thread)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from skills.env.config import EnvConfig
from skills.env.task import TaskEnv
from skills.evaluate import rollout
from skills.examples import get_example
from skills.goals import GoalRegion
from skills.planner.ballistics import calibrated, predict
from skills.planner.select import lead_time
from skills.robots import get_robot
from skills.robots.scene import build_object_scene
from skills.throws import (
    BALL,
    FELL,
    MISS_REASONS,
    NO_CONTACT,
    OUT_OF_REACH,
    TOO_LATE,
    Launch,
    ThrowConfig,
    aim_bounce,
    aim_direct,
    draw_launches,
    run_throws,
    summarize,
)
from skills.throws.config import SETTLE_S

LEAD = 0.5


@pytest.fixture(scope="module")
def setup():
    ex = get_example("example-forehand")
    motion = ex.motion()
    skill = ex.skill(motion)
    skill.id = 7
    cfg = EnvConfig(num_envs=4, action_mode="residual", nthread=1, scene_object=dict(BALL),
                    link_contacts=True)
    cfg.randomization.disable()
    env = TaskEnv(get_robot(ex.robot), [skill], [motion], cfg)

    def policy(obs):
        return torch.zeros(env.num_envs, env.num_actions)

    r = rollout(env, policy, 0, skill, None, lead_s=LEAD)
    frame = min(r["frames"], key=lambda f: abs(f["t"] - r["contact_time_s"]))
    actual = np.array(frame["link_pos"])
    skill.goal = GoalRegion(offset_mean=actual - skill.nominal.position,
                            offset_std=[0.02, 0.02, 0.02], cone_deg=0, time_jitter_s=0)
    yield env, policy, skill, actual
    env.close()


def test_the_link_contact_is_sensed(setup) -> None:
    """The ball on the racket's sweet spot counts on the link's sensor column; away from it,
    not (the hit of a throw is this column)."""
    env, policy, skill, _ = setup
    cols = env.link_contact_columns()
    for where, expect in (("at", True), ("away", False)):
        env.set_goals(torch.arange(4), 0, torch.as_tensor(skill.nominal.position[None]).float()
                      .repeat(4, 1), torch.as_tensor(skill.nominal.direction[None]).float()
                      .repeat(4, 1), start_step=20)
        site = env.link_state()[0][0].numpy().astype(np.float64)
        pos = site if where == "at" else site + np.array([0.0, 0.0, 2.0])
        env.set_object_state(np.array([0]), pos[None], np.zeros((1, 3)))
        env.step(torch.zeros(4, env.num_actions))
        found = env.backend._out_sens[0, :, cols[0]]
        assert bool((found > 0.5).any()) is expect, where


def test_throws_at_the_racket_are_hit(setup) -> None:
    env, policy, skill, actual = setup
    cfg = ThrowConfig(throws=4, num_envs=4, speed=(4.0, 5.0), lead_s=LEAD)
    launches = draw_launches(cfg, [skill], calibrated(cfg.ball, env.cfg.sim_dt),
                             np.random.default_rng(0))
    # each aimed into the skill's region, flying at least its lead time
    for la in launches:
        assert np.linalg.norm(la.aim - actual) < 0.1
        assert 4.0 - 1e-9 <= np.linalg.norm(la.vel) <= 5.0 + 1e-9
    out = run_throws(env, policy, [skill], cfg, launches, record=1)
    rep = summarize(out, [skill])
    assert rep["throws"] == 4 and rep["chosen"]["example-forehand"] >= 3
    assert rep["hit_rate"] >= 0.5, [o["miss_reason"] for o in out]
    for o in out:
        assert o["hit"] == (o["miss_reason"] is None)
        assert o["miss_reason"] in (None, *MISS_REASONS)
        if o["hit"]:
            assert o["lock_t"] < o["contact_t"] and o["contact_error_m"] < 0.25
    assert rep["contact_error_mean_m"] is not None
    # the last predictions before contact are centimetres off where the ball then was
    near = rep["prediction_error_by_ttc"][0]
    assert near["n"] > 0 and near["mean_m"] < 0.03
    replay = out[0]["replay"]
    assert len(replay["path"]) == len(replay["frames"]) > 10
    assert replay["fixes"] and replay["predictions"]
    assert any(f["locked"] for f in replay["frames"]) and not replay["frames"][0]["locked"]


@pytest.fixture(scope="module")
def strokes():
    """Forehand and backhand in one env, each skill's goal region where the reference
    tracker's racket really is at its nominal contact (as ``setup``)."""
    exs = [get_example("example-forehand"), get_example("example-backhand")]
    motions = [ex.motion() for ex in exs]
    skills = [ex.skill(m) for ex, m in zip(exs, motions, strict=True)]
    cfg = EnvConfig(num_envs=4, action_mode="residual", nthread=1, scene_object=dict(BALL),
                    link_contacts=True)
    cfg.randomization.disable()
    env = TaskEnv(get_robot("humanoid_racket"), skills, motions, cfg)

    def policy(obs):
        return torch.zeros(env.num_envs, env.num_actions)

    for k, skill in enumerate(skills):
        skill.id = 7 + k
        r = rollout(env, policy, k, skill, None, lead_s=LEAD)
        frame = min(r["frames"], key=lambda f: abs(f["t"] - r["contact_time_s"]))
        skill.goal = GoalRegion(offset_mean=np.array(frame["link_pos"]) - skill.nominal.position,
                                offset_std=[0.02, 0.02, 0.02], cone_deg=0, time_jitter_s=0)
    yield env, policy, skills
    env.close()


def test_a_library_answers_each_throw_with_the_stroke_it_was_aimed_at(strokes) -> None:
    """Throws aimed at the forehand's or the backhand's region (over a metre apart): the
    planner picks the stroke whose region the ball flies through, and it hits."""
    env, policy, skills = strokes
    cfg = ThrowConfig(throws=8, num_envs=4, speed=(4.0, 5.0), lead_s=LEAD)
    launches = draw_launches(cfg, skills, calibrated(cfg.ball, env.cfg.sim_dt),
                             np.random.default_rng(3))
    assert {la.aimed_skill for la in launches} == {0, 1}
    out = run_throws(env, policy, skills, cfg, launches)
    rep = summarize(out, skills)
    assert rep["chose_aimed"] == 1.0, [(o["aimed_skill"], o["skill"]) for o in out]
    for name in ("example-forehand", "example-backhand"):
        assert rep["chosen"][name] >= 1 and rep["by_aimed_skill"][name]["throws"] >= 1
    assert rep["hit_rate"] >= 0.6, [o["miss_reason"] for o in out]
    assert sum(r["throws"] for r in rep["by_aimed_skill"].values()) == 8


def test_misses_say_why(setup) -> None:
    env, policy, skill, actual = setup
    cfg = ThrowConfig(throws=2, num_envs=4, lead_s=LEAD)
    g = 9.81
    # 1 m to the side of the racket: out of reach
    wide = actual + np.array([0.0, 1.0, 0.0])
    p0 = np.array([2.5, 0.0, 1.2])
    away = Launch(pos=p0, vel=aim_direct(p0, wide, 5.0, g, 0.8), aim=wide)
    # from 1 m, fast: it arrives before the skill could start
    p1 = actual + np.array([1.2, 0.0, 0.1])
    late = Launch(pos=p1, vel=aim_direct(p1, actual, 8.0, g), aim=actual)
    out = run_throws(env, policy, [skill], cfg, [away, late])
    assert [o["miss_reason"] for o in out] == [OUT_OF_REACH, TOO_LATE]
    assert not any(o["hit"] for o in out) and all(o["skill"] is None for o in out)
    assert {NO_CONTACT, FELL} <= set(MISS_REASONS)


def test_an_aimed_throw_passes_its_target() -> None:
    """Direct and bounced aims, flown by MuJoCo's own ball: within 4 cm of the target (its
    semi-implicit steps alone fall 0.5 g dt t below the parabola: 1.2 cm at 0.5 s)."""
    model = calibrated(BALL, 0.005)
    scene = build_object_scene(BALL, 0.005)
    import mujoco

    target = np.array([0.3, -0.9, 1.0])
    p0 = np.array([4.0, 0.2, 1.3])
    direct = aim_direct(p0, target, 9.0, 9.81)
    bounced = aim_bounce(p0, target, 0.55, 9.0, model)
    assert direct is not None and bounced is not None
    assert abs(np.linalg.norm(direct) - 9.0) < 1e-6
    flight = predict(bounced.pos, bounced.vel, 0.0, model, 3.0)
    assert len(flight.bounces) >= 1
    for pos, vel in ((p0, direct), (bounced.pos, bounced.vel)):
        d = mujoco.MjData(scene)
        d.qpos[:3], d.qpos[3:7], d.qvel[:3] = pos, [1, 0, 0, 0], vel
        best = np.inf
        for _ in range(600):
            mujoco.mj_step(scene, d)
            best = min(best, float(np.linalg.norm(d.qpos[:3] - target)))
        assert best < 0.04


def test_bounced_throws_leave_the_skill_its_lead_time(setup) -> None:
    """Fast bounced throws from close by are drawn, as direct ones are, to reach their aim no
    sooner than the skill's lead time plus the tracker's settling time (else every one would
    be a "too late" miss that says nothing about the library)."""
    env, _, skill, _ = setup
    cfg = ThrowConfig(throws=12, num_envs=4, speed=(6.0, 9.0), bounce=True, lead_s=LEAD)
    model = calibrated(cfg.ball, env.cfg.sim_dt)
    need = lead_time(skill, LEAD) + SETTLE_S
    for la in draw_launches(cfg, [skill], model, np.random.default_rng(1)):
        flight = predict(la.pos, la.vel, 0.0, model, 3.0)
        t, _, d = flight.closest(la.aim, 0.0, 3.0)
        assert flight.bounces and flight.bounces[0][0] < t and d < 0.02
        assert t >= need - 1e-6, (t, need)


@pytest.mark.parametrize("bad, field", [
    ({"speed": [6, 3]}, "speed"), ({"speed": [0, 3]}, "speed"), ({"aim": "up"}, "aim"),
    ({"throws": 0}, "throws"), ({"tracker": {"rate_hz": 5}}, "tracker"),
    ({"tracker": {"lag": 1}}, "tracker"), ({"colour": "red"}, "colour"),
    ({"distance": [1, 2, 3]}, "distance"),
])
def test_bad_throw_distributions_are_refused(bad, field) -> None:
    with pytest.raises(ValueError, match=field):
        ThrowConfig.from_dict(bad)


def test_a_distribution_round_trips() -> None:
    cfg = ThrowConfig.from_dict({"throws": 5, "speed": [3, 6], "bounce": True,
                                 "tracker": {"rate_hz": 120, "latency_s": 0.02}})
    again = ThrowConfig.from_dict(cfg.to_dict())
    assert again == cfg and again.tracker.rate_hz == 120 and again.speed == (3.0, 6.0)
