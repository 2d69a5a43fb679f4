"""The balanced centre-of-mass path (skills/balance.py) and retargeting that follows it: the
ZMP of the path stays over the planted feet, a path that balances already is left alone, and
a keyframed stance leaning off its foot is brought back over it by the retargeting."""

from __future__ import annotations

import numpy as np
import pytest

from skills.balance import zmp, zmp_path
from skills.support import outside

FPS = 30.0
FOOT = np.array([[-0.05, -0.04], [0.15, -0.04], [0.15, 0.04], [-0.05, 0.04]])  # one sole


def _sway(amplitude: float, period: float = 1.0, seconds: float = 2.0) -> np.ndarray:
    """A CoM [T, 3] at 0.9 m swaying sideways over the foot."""
    t = np.arange(int(seconds * FPS)) / FPS
    y = amplitude * np.sin(2 * np.pi * t / period)
    return np.c_[np.full_like(t, 0.05), y, np.full_like(t, 0.9)]


def _worst(com: np.ndarray, polygons: list) -> float:
    z = zmp(com, FPS)
    return max(outside(z[t], p) for t, p in enumerate(polygons) if p is not None)


def test_a_path_that_balances_is_left_alone():
    com = _sway(0.004)  # its ZMP sways 1.8 cm either side (x 4.6 at 1 Hz)
    polygons = [FOOT] * len(com)
    assert _worst(com, polygons) == 0.0
    path = zmp_path(com, polygons, FPS)
    assert np.allclose(path, com[:, :2], atol=1e-6)


def test_the_zmp_is_brought_inside_the_planted_foot():
    # 6 cm of sway at 1 Hz puts the ZMP ~20 cm beside a 8 cm wide sole
    com = _sway(0.06)
    polygons = [FOOT] * len(com)
    assert _worst(com, polygons) > 0.1
    path = zmp_path(com, polygons, FPS, margin=0.01)
    balanced = np.c_[path, com[:, 2]]
    assert _worst(balanced, polygons) < 0.005
    # the shift is the least that balances: smaller than the sway, never beyond the bound
    shift = np.abs(path - com[:, :2])
    assert shift.max() <= 0.1 + 1e-9
    assert shift[:, 1].max() < 0.06


def test_frames_without_a_planted_foot_are_free_and_a_bound_is_kept():
    com = _sway(0.3)  # far too wide to balance within a 5 cm shift
    polygons = [FOOT if t % 20 < 10 else None for t in range(len(com))]
    path = zmp_path(com, polygons, FPS, max_shift=0.05)
    assert np.all(np.abs(path - com[:, :2]) <= 0.05 + 1e-9)
    balanced = np.c_[path, com[:, 2]]
    assert _worst(balanced, polygons) < _worst(com, polygons)  # as far as the bound lets it


def test_long_motions_are_solved_in_windows_that_agree():
    com = _sway(0.06, seconds=20.0)  # 600 frames: three overlapping programmes
    polygons = [FOOT] * len(com)
    path = zmp_path(com, polygons, FPS, margin=0.01)
    assert _worst(np.c_[path, com[:, 2]], polygons) < 0.01
    assert np.abs(np.diff(path, axis=0)).max() < 0.02  # no seam where windows meet


@pytest.mark.parametrize("robot_name", ["humanoid", "g1"])
def test_retargeting_stands_a_leaning_stance_over_its_foot(robot_name):
    """A person standing on the left foot, the right raised, the pelvis over the middle and
    swaying 12 cm further off the stance foot and back: the retargeted ZMP leaves the sole
    by decimetres without the balance pass and stays over it with it; the planted foot
    still does not slide."""
    from skills.retarget import RetargetConfig, retarget
    from skills.robots import get_robot
    from tests.test_contacts import ANKLE_Z, HALF_WIDTH, _body, _track

    robot = get_robot(robot_name)
    t = np.arange(60) / FPS
    feet = np.zeros((len(t), 2, 3))
    feet[:, 0] = [0.0, HALF_WIDTH, ANKLE_Z]
    feet[:, 1] = [0.05, -HALF_WIDTH - 0.1, ANKLE_Z + 0.25]
    feet[:, 1, 0] += 0.1 * np.cos(2 * np.pi * t)  # circling at a steady 0.6 m/s
    feet[:, 1, 1] += 0.1 * np.sin(2 * np.pi * t)  # raised to the side, swinging
    lean = 0.06 * np.sin(np.pi * t / t[-1]) ** 2
    # the pelvis between the hips, then leaving the stance foot towards the raised one
    pelvis = np.c_[np.zeros_like(t), HALF_WIDTH - 0.05 - lean, np.full_like(t, 0.92)]
    track = _track(_body(feet, pelvis), FPS)
    off = retarget(track, robot, RetargetConfig(balance=False)).report
    on = retarget(track, robot, RetargetConfig(balance=True)).report
    assert off["zmp_outside_planted_max_mm"] > 30
    assert on["balance_passes"] == 1
    assert on["zmp_outside_planted_max_mm_unbalanced"] == pytest.approx(
        off["zmp_outside_planted_max_mm"])
    assert on["zmp_outside_planted_max_mm"] < 0.3 * off["zmp_outside_planted_max_mm"]
    assert on["foot_skating_planted_mm_per_frame"] <= 2.0
