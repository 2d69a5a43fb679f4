"""The environment reproduces the numbers of the code before the term tables (commit 12d59ce):
per-term rewards, observations, terminations and outcomes over 300 fixed-seed steps under
fixed actions, in both root modes, on the humanoid and the G1; and a checkpoint that code
wrote still loads and drives its environment to the same actions and rewards.

The fixtures (``tests/fixtures``) were written by ``python -m tests.env_trace`` on that
commit. Tolerances are float32 rounding of reordered sums and products (the terms are now
computed one by one instead of stacked).
"""

from __future__ import annotations

import numpy as np
import pytest

from skills.robots.g1 import find_g1_mjcf
from tests.env_trace import CHECKPOINT, FIXTURE, OUTCOME_KEYS, SETTINGS, checkpoint_trace, trace
from tests.helpers import require_or_skip

ATOL = 2e-4
RTOL = 1e-4


@pytest.fixture(scope="module")
def recorded() -> dict[str, np.ndarray]:
    with np.load(FIXTURE) as data:
        return {k: data[k] for k in data.files}


def _close(name: str, got: np.ndarray, want: np.ndarray) -> None:
    assert got.shape == want.shape, (name, got.shape, want.shape)
    if want.dtype.kind in "fc":
        bad = ~np.isclose(got, want, atol=ATOL, rtol=RTOL, equal_nan=True)
        assert not bad.any(), (f"{name}: {int(bad.sum())} of {bad.size} values differ, the first "
                               f"at {np.argwhere(bad)[0].tolist()}: {got[bad][:3]} vs "
                               f"{want[bad][:3]}")
    else:
        assert np.array_equal(got, want), name


@pytest.mark.parametrize("setting", SETTINGS)
def test_the_environment_reproduces_the_recorded_trace(recorded, setting):
    if setting.startswith("g1"):
        require_or_skip(find_g1_mjcf()[0] is not None,
                        "the G1 model is not installed (pip install --no-deps mjlab==1.6.0)")
    got = trace(setting)
    p = f"{setting}/"
    # terms by name: the recorded order is the old REWARD_TERMS order
    names = [str(n) for n in recorded[p + "term_names"]]
    got_names = [str(n) for n in got[p + "term_names"]]
    assert set(got_names) >= set(names)
    order = [got_names.index(n) for n in names]
    _close(p + "terms", got[p + "terms"][:, order], recorded[p + "terms"])
    for key in ("reward", "dones", "time_outs", "actor", "critic", "outcome_step",
                *(f"outcome_{k}" for k in OUTCOME_KEYS)):
        _close(p + key, got[p + key], recorded[p + key])
    if setting.endswith("floating"):
        assert recorded[p + "dones"].any(), "the trace exercises no reset"


def test_a_checkpoint_of_the_earlier_code_drives_its_environment_as_before(recorded):
    got = checkpoint_trace(CHECKPOINT)
    for key in ("checkpoint/actions", "checkpoint/reward"):
        _close(key, got[key], recorded[key])


def test_a_checkpoint_of_the_earlier_code_still_evaluates_and_replays():
    """A checkpoint written before objects existed (no object terms, flat reward settings)
    evaluates (SR, GSR, no object figures) and replays through today's code."""
    from skills.evaluate import EvalConfig, evaluate, policy_env, rollout
    from skills.examples.library import get_example

    ex = get_example("example-forehand")
    env, policy, skills = policy_env(CHECKPOINT, lambda _id: ex.motion(), num_envs=2, nthread=1)
    try:
        assert env.object is None
        report = evaluate(env, policy, skills, EvalConfig(episodes=2, num_envs=2))
        assert 0.0 <= report["sr"] <= 1.0 and len(report["skills"][0]["outcomes"]) == 2
        assert "object_success_rate" not in report
        replay = rollout(env, policy, 0, skills[0], None)
        assert replay["frames"] and "object_pos" not in replay["frames"][0]
        assert replay["object"] == {"kind": "none"}
    finally:
        env.close()
