"""Goal sampling statistics, confidence regions, workspace coverage and refusals (skills.goals).

Exact expectations: for z ~ N(0, I_3) conditioned on |z|^2 <= k^2 (k^2 = chi2_3 quantile of the
confidence c), E[z z^T] = I * F_5(k^2) / c, and |z|^2 has CDF F_3(x) / c. Runs in about 2 s.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2, kstest

from skills.goals import (
    GoalError,
    GoalRegion,
    InteractionWindow,
    NominalInteraction,
    confidence_region,
    sample_goals,
    sample_truncated_offsets,
    workspace_coverage,
)
from skills.skill import Skill, SkillError, SkillObject

N = 200_000


def nominal(direction=(0.0, 1.0, 0.0), axis=(0.0, 0.0, 1.0)) -> NominalInteraction:
    return NominalInteraction(position=[0.5, -0.2, 1.1], direction=direction, axis=axis,
                              time_s=1.2, frame=60, speed=8.0)


def truncated_factor(conf: float) -> float:
    return chi2.cdf(chi2.ppf(conf, 3), 5) / conf


def mahalanobis2(x: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    d = x - mean
    return np.einsum("ij,jk,ik->i", d, np.linalg.inv(cov), d)


@pytest.mark.parametrize("conf", [0.95, 0.5, 0.2])
def test_diagonal_offsets_mean_covariance_and_truncation(conf: float) -> None:
    region = GoalRegion(offset_mean=[0.1, -0.05, 0.0], offset_std=[0.1, 0.2, 0.05],
                        confidence=conf)
    off = sample_truncated_offsets(region, N, np.random.default_rng(1))
    assert off.shape == (N, 3)
    sd = region.offset_std
    np.testing.assert_allclose(off.mean(0), region.offset_mean, atol=4 * sd.max() / math.sqrt(N))
    expect = region.cov * truncated_factor(conf)
    np.testing.assert_allclose(np.cov(off.T), expect, atol=0.02 * expect.max())
    m2 = mahalanobis2(off, region.offset_mean, region.cov)
    k2 = chi2.ppf(conf, 3)
    assert m2.max() <= k2 * (1 + 1e-9)  # nothing outside the ellipsoid
    # the radial distribution is the truncated chi-square, not merely bounded by it
    assert kstest(m2, lambda x: np.minimum(chi2.cdf(x, 3) / conf, 1.0)).pvalue > 1e-3
    # and untruncated it would have put mass outside: the truncation is at the right radius
    assert m2.max() > 0.98 * k2


def test_full_covariance_is_respected() -> None:
    a = np.array([[0.1, 0.0, 0.0], [0.08, 0.05, 0.0], [-0.02, 0.03, 0.04]])
    cov = a @ a.T
    region = GoalRegion(offset_mean=[0, 0, 0.2], covariance=cov.tolist())
    off = sample_truncated_offsets(region, N, np.random.default_rng(2))
    expect = cov * truncated_factor(0.95)
    np.testing.assert_allclose(np.cov(off.T), expect, atol=0.02 * np.abs(expect).max())
    np.testing.assert_allclose(off.mean(0), [0, 0, 0.2], atol=2e-3)
    assert mahalanobis2(off, region.offset_mean, cov).max() <= chi2.ppf(0.95, 3) + 1e-9


def test_zero_std_gives_the_mean_exactly() -> None:
    region = GoalRegion(offset_mean=[0.05, 0, 0], offset_std=[0, 0, 0], cone_deg=0,
                        time_jitter_s=0)
    nom = nominal()
    t = sample_goals(nom, region, 100, np.random.default_rng(3))
    np.testing.assert_allclose(t.position, np.tile(nom.position + [0.05, 0, 0], (100, 1)),
                               atol=1e-12)
    np.testing.assert_allclose(t.direction, np.tile(nom.direction, (100, 1)), atol=1e-12)
    np.testing.assert_allclose(t.axis, np.tile(nom.axis, (100, 1)), atol=1e-12)
    assert np.all(t.time_offset == 0)


@pytest.mark.parametrize("cone", [15.0, 90.0, 180.0])
def test_direction_cone_is_uniform_by_solid_angle(cone: float) -> None:
    d = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    ax = np.cross(d, [0, 0, 1.0])
    ax /= np.linalg.norm(ax)
    region = GoalRegion(cone_deg=cone, time_jitter_s=0.1)
    t = sample_goals(nominal(direction=d, axis=ax), region, 50_000, np.random.default_rng(4))
    np.testing.assert_allclose(np.linalg.norm(t.direction, axis=1), 1.0, atol=1e-12)
    cos = t.direction @ d
    cmax = math.cos(math.radians(cone))
    assert cos.min() >= cmax - 1e-9
    assert kstest(cos, "uniform", args=(cmax, 1.0 - cmax)).pvalue > 1e-3
    # no preferred azimuth: the mean direction lies along the nominal one
    mean = t.direction.mean(0)
    assert np.linalg.norm(mean - np.dot(mean, d) * d) < 0.02
    # the axis turns rigidly with the direction: still unit and perpendicular to it
    np.testing.assert_allclose(np.linalg.norm(t.axis, axis=1), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.einsum("ij,ij->i", t.axis, t.direction), 0.0, atol=1e-9)
    # time jitter is uniform in [-j, j]
    assert np.abs(t.time_offset).max() <= 0.1
    assert abs(t.time_offset.mean()) < 0.003
    assert kstest(t.time_offset, "uniform", args=(-0.1, 0.2)).pvalue > 1e-3


def test_sampling_is_reproducible_from_the_rng() -> None:
    region = GoalRegion()
    a = sample_goals(nominal(), region, 10, np.random.default_rng(7))
    b = sample_goals(nominal(), region, 10, np.random.default_rng(7))
    np.testing.assert_array_equal(a.position, b.position)
    np.testing.assert_array_equal(a.direction, b.direction)
    assert len(sample_goals(nominal(), region, 0, np.random.default_rng(7))) == 0


def test_confidence_region_contains_all_samples_and_has_chi2_radii() -> None:
    region = GoalRegion(offset_mean=[0, 0.1, 0], offset_std=[0.1, 0.2, 0.05])
    nom = nominal()
    cr = confidence_region(nom.position, region)
    np.testing.assert_allclose(cr.centre, nom.position + [0, 0.1, 0])
    k = math.sqrt(chi2.ppf(0.95, 3))
    np.testing.assert_allclose(sorted(cr.radii), sorted(region.offset_std * k))
    t = sample_goals(nom, region, 20_000, np.random.default_rng(5))
    assert cr.contains(t.position).all()
    # a point just outside along the longest axis is not contained
    i = int(np.argmax(cr.radii))
    outside = cr.centre + cr.axes[:, i] * cr.radii[i] * 1.01
    inside = cr.centre + cr.axes[:, i] * cr.radii[i] * 0.99
    assert not cr.contains(outside[None])[0] and cr.contains(inside[None])[0]


def test_workspace_coverage_matches_volumes() -> None:
    sphere = confidence_region([0, 0, 0], GoalRegion(offset_std=[0.1, 0.1, 0.1]))
    r = sphere.radii[0]
    box = [[-1, -1, -1], [1, 1, 1]]
    frac = workspace_coverage([sphere], box, resolution=64)
    assert frac == pytest.approx(4 / 3 * math.pi * r**3 / 8, rel=0.03)
    # a box inside the ellipsoid is fully covered, a far box not at all
    assert workspace_coverage([sphere], [[-0.1, -0.1, -0.1], [0.1, 0.1, 0.1]]) == 1.0
    assert workspace_coverage([sphere], [[2, 2, 2], [3, 3, 3]]) == 0.0
    # the union: duplicates add nothing, disjoint regions add up
    assert workspace_coverage([sphere, sphere], box, resolution=64) == frac
    other = confidence_region([0.6, 0.6, 0.6], GoalRegion(offset_std=[0.1, 0.1, 0.1]))
    both = workspace_coverage([sphere, other], box, resolution=64)
    assert both == pytest.approx(2 * frac, rel=0.02)
    assert workspace_coverage([], box) == 0.0
    with pytest.raises(GoalError, match="box"):
        workspace_coverage([sphere], [[1, 1, 1], [0, 0, 0]])


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"offset_std": [0.1, -0.1, 0.1]}, "goal.offset_std"),
        ({"offset_std": [0.1, float("nan"), 0.1]}, "goal.offset_std"),
        ({"offset_std": [0.1, float("inf"), 0.1]}, "goal.offset_std"),
        ({"offset_std": [0.1, 0.1]}, "goal.offset_std"),
        ({"cone_deg": 181}, "goal.cone_deg"),
        ({"cone_deg": -1}, "goal.cone_deg"),
        ({"confidence": 1.0}, "goal.confidence"),
        ({"confidence": 0.0}, "goal.confidence"),
        ({"time_jitter_s": -0.1}, "goal.time_jitter_s"),
        ({"covariance": [[1, 0, 0], [0, -1, 0], [0, 0, 1]]}, "goal.covariance"),
        ({"covariance": [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]}, "goal.covariance"),
        ({"offset_mean": [0, "a", 0]}, "goal.offset_mean"),
    ],
)
def test_goal_region_refusals_name_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(GoalError) as err:
        GoalRegion(**kwargs)
    assert err.value.field == field
    assert field in str(err.value)


def test_window_refusals_name_the_field() -> None:
    with pytest.raises(GoalError) as err:
        InteractionWindow(link="right_hand", contact_frame=60, window=(30, 50))
    assert err.value.field == "interaction.contact_frame"
    with pytest.raises(GoalError) as err:
        InteractionWindow(link="right_hand", contact_frame=40, window=(50, 30))
    assert err.value.field == "interaction.window"
    w = InteractionWindow(link="right_hand", contact_frame=40, window=(30, 50))
    w.check_motion(51)
    with pytest.raises(GoalError) as err:
        w.check_motion(50)
    assert err.value.field == "interaction.window" and "outside the motion" in str(err.value)
    with pytest.raises(GoalError) as err:
        InteractionWindow(link="right_hand", contact_frame=-1, window=(-3, 2)).check_motion(10)
    assert err.value.field == "interaction.window"
    with pytest.raises(GoalError) as err:
        InteractionWindow.from_dict({"link": "right_hand", "window": [1, 2]})
    assert err.value.field == "interaction.contact_frame"
    with pytest.raises(GoalError) as err:
        InteractionWindow.from_dict({"link": "right_hand", "contact_frame": 1, "window": [0, 2],
                                     "frame": 3})
    assert err.value.field == "interaction" and "frame" in str(err.value)


def test_skill_json_round_trip_and_refusals() -> None:
    d = {
        "id": 3, "name": "forehand", "robot": "humanoid_racket", "motion_id": 5,
        "interaction": {"link": "racket_sweet_spot", "contact_frame": 40, "window": [30, 50]},
        "goal": {"offset_mean": [0, 0, 0], "offset_std": [0.1, 0.1, 0.1], "covariance": None,
                 "confidence": 0.95, "cone_deg": 15.0, "time_jitter_s": 0.05},
        "object": {"kind": "ball", "radius": 0.033, "mass": 0.057, "restitution": 0.75,
                   "friction": 0.8, "success": "none"},
        "nominal": {"position": [0.4, -0.3, 1.0], "direction": [0, 1, 0], "axis": [1, 0, 0],
                    "time_s": 0.8, "frame": 40, "speed": 12.0},
        "reward_scale": 1.0,
    }
    skill = Skill.from_dict(d)
    assert skill.to_dict() == d
    assert Skill.from_dict(skill.to_dict()).to_dict() == d
    # a stored skill of the code before friction and success rules reads with their defaults
    old = {**d, "object": {"kind": "ball", "radius": 0.033, "mass": 0.057, "restitution": 0.75}}
    assert Skill.from_dict(old).to_dict() == d
    assert len(skill.sample_goals(5, np.random.default_rng(0))) == 5
    wide = skill.sample_goals(20_000, np.random.default_rng(0), widen=2.0)
    assert np.abs(wide.position - skill.nominal.position).max() > 0.3  # twice as wide
    assert SkillObject.from_dict({"kind": "box", "size": [0.3, 0.2, 0.2]}).to_dict()["mass"] > 0
    for bad, field in [
        ({**d, "goal": {**d["goal"], "offset_std": [0.1, -1, 0.1]}}, "goal.offset_std"),
        ({**d, "goal": {**d["goal"], "cone_deg": 200}}, "goal.cone_deg"),
        ({**d, "object": {"kind": "cone"}}, "object.kind"),
        ({**d, "object": {"kind": "ball"}}, "object.radius"),
        ({**d, "name": " "}, "name"),
        ({**d, "reward_scale": 0}, "reward_scale"),
        ({**d, "interaction": {**d["interaction"], "contact_frame": 20}},
         "interaction.contact_frame"),
    ]:
        with pytest.raises(GoalError) as err:
            Skill.from_dict(bad)
        assert err.value.field == field, (bad, err.value)
    with pytest.raises(SkillError):
        Skill.from_dict({"name": "x"})
