"""Throwing a ball at a trained forehand from the studio, on a real `studio serve` (API, viewer
and one worker): the Throw fields (here a throw by direction) become the evaluate job's
throws distribution, the job's summary and the first throw's outcome appear in the Replay
panel, and its replay plays.

The checkpoint comes from a 1-iteration train job posted over REST, so that the browser only
drives what the coach does."""

from __future__ import annotations

import re

import pytest

from tests.browser import browser, shots  # noqa: F401  (pytest fixtures)
from tests.viewer_env import install_examples, rest, served, wait_job  # noqa: F401

pytestmark = pytest.mark.browser

TRAIN = {"robot": "humanoid_racket", "num_envs": 4, "iterations": 1, "nthread": 1,
         "checkpoint_interval": 1, "action_mode": "residual", "root": "fixed",
         "ppo": {"num_steps_per_env": 4, "num_learning_epochs": 1, "num_mini_batches": 1,
                 "actor_hidden_dims": [32], "critic_hidden_dims": [32]}}


def test_a_ball_thrown_from_the_replay_panel(served, browser, shots):  # noqa: F811
    install_examples(served)
    skills = {s["name"]: s for s in rest(served, "skills")["items"]}
    forehand = skills["example-forehand"]
    with served.client() as c:
        r = c.post("jobs", json={"kind": "train", "skill_ids": [forehand["id"]],
                                 "config": TRAIN})
        assert r.status_code == 202, r.text
        train_id = r.json()["id"]
    page = browser.open_studio(served.viewer, served.admin_token)
    wait_job(served, train_id, 240)
    (ck,) = rest(served, f"jobs/{train_id}/checkpoints")["items"]
    page.tab("Replay")
    page.select("Training job", f"#{train_id} succeeded")
    page.select("Checkpoint", f"#{ck['id']} iteration {ck['iteration']}")
    page.select("Aim", "by direction")
    page.set_number("Tracker noise (mm)", 5)
    page.set_number("Tracker latency (ms)", 20)
    page.click("Throw")
    page.wait_text(r"Throw queued", 15)
    job = next(j for j in rest(served, "jobs")["items"] if j["kind"] == "evaluate")
    cfg = job["config"]
    assert cfg["mode"] == "throws" and cfg["checkpoint_id"] == ck["id"]
    assert cfg["throws"]["throws"] == 1 and cfg["throws"]["speed"] == [4.0, 5.0]
    assert cfg["throws"]["aim"] == "launcher" and cfg["throws"]["azimuth_deg"] == [-5.0, 5.0]
    assert cfg["throws"]["tracker"]["noise_m"] == pytest.approx(0.005)
    assert cfg["throws"]["tracker"]["latency_s"] == pytest.approx(0.02)
    done = wait_job(served, job["id"], 240)
    res = done["result"]
    page.wait_text(rf"Throw job #{job['id']}: succeeded", 20)
    page.wait_text(rf"Hit rate {res['hit_rate']:.2f} over 1 throw", 10)
    first = res["outcomes"][0]
    if first["hit"]:
        page.wait_text(r"First throw: .* hit at \d", 10)
    else:
        page.wait_text(rf"First throw: .*miss: {re.escape(first['miss_reason'])}", 10)
    assert page.button("Replay the throw").first.is_visible()
    page.page.wait_for_timeout(1500)  # part of the replay, for the screenshot
    page.screenshot(shots, "throw")
    failed = page.page.locator(".mantine-Notification-title", has_text=re.compile(r"^Error$"))
    assert failed.count() == 0
