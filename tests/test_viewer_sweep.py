"""Objects through the studio on a real `studio serve` (API, viewer and one worker), checked
over REST: a ball placed at the kick's foot from the Mark panel is stored with the skill, and
a robustness sweep launched from the Replay panel shows its rows, its plot and its sweep.csv.

The checkpoint comes from a 1-iteration train job posted over REST (as
tests/test_objects_api.py does), so that the browser only drives what the coach does.
"""

from __future__ import annotations

import re

import pytest

from tests.browser import browser, shots  # noqa: F401  (pytest fixtures)
from tests.viewer_env import (  # noqa: F401  (env, served: pytest fixtures)
    install_examples,
    rest,
    serve_studio,
    served,
    wait_job,
)

pytestmark = pytest.mark.browser

TRAIN = {"robot": "humanoid", "num_envs": 4, "iterations": 1, "nthread": 1,
         "checkpoint_interval": 1, "action_mode": "residual", "reward_mode": "hoi",
         "ppo": {"num_steps_per_env": 4, "num_learning_epochs": 1, "num_mini_batches": 1,
                 "actor_hidden_dims": [32], "critic_hidden_dims": [32]}}


def test_placed_ball_skill_and_robustness_sweep(served, browser, shots):  # noqa: F811
    install_examples(served)  # a no-op when `studio serve` installed them on first start
    skills = {s["name"]: s for s in rest(served, "skills")["items"]}
    pickup, kick = skills["example-ball-pickup"], skills["example-kick"]
    with served.client() as c:  # the checkpoint trains while the coach works in the browser
        r = c.post("jobs", json={"kind": "train", "skill_ids": [pickup["id"]], "config": TRAIN})
        assert r.status_code == 202, r.text
        train_id = r.json()["id"]
    page = browser.open_studio(served.viewer, served.admin_token)

    # the bundled kick has no object channel: the ball must be placed before it can be stored
    page.tab("Library")
    page.select("Skill", f"#{kick['id']} example-kick")
    page.click("Load skill")
    page.wait_text(r"Motion: skill example-kick", 30)
    page.tab("Mark")
    page.wait_text(r"Contact at frame 75 .*link right_foot", 15)
    page.select("Object kind", "ball")
    page.tab("Library")
    page.set_text("Skill name", "kick with ball")
    page.click("Create skill")
    page.wait_text(r"object\.position: is required", 15)  # the service's refusal, verbatim
    page.tab("Mark")
    page.click("Place object at the contact link")
    page.wait_text(r"Placed at \(", 10)
    page.tab("Library")
    page.click("Create skill")
    page.wait_text(r"Skill created", 15)
    page.wait_text(r"kick with ball\thumanoid\tright_foot\t\[73, 77\]\tok\tball", 10)
    made = next(s for s in rest(served, "skills")["items"] if s["name"] == "kick with ball")
    stored = rest(served, f"skills/{made['id']}")
    foot = kick["nominal"]["position"]
    assert stored["object"] == {"kind": "ball", "radius": pytest.approx(0.12), "mass": 0.6,
                                "restitution": 0.8, "friction": 0.8, "success": "none",
                                "position": pytest.approx([foot[0], foot[1], 0.12], abs=1e-3)}
    page.screenshot(shots, "kick-with-ball")

    # Replay > Robustness sweep on the trained checkpoint, one factor per property
    wait_job(served, train_id, 240)
    (ck,) = rest(served, f"jobs/{train_id}/checkpoints")["items"]
    page.tab("Replay")
    page.select("Training job", f"#{train_id} succeeded")
    page.select("Checkpoint", f"#{ck['id']} iteration {ck['iteration']}")
    page.set_text("Radius factors", "1.2")
    page.set_text("Density factors", "2")
    page.set_text("Restitution factors", "0.8")
    page.set_number("Sweep episodes", 1)
    page.click("Run robustness sweep")
    page.wait_text(r"Robustness sweep queued", 15)
    sweep = next(j for j in rest(served, "jobs")["items"] if j["kind"] == "evaluate")
    assert sweep["config"]["mode"] == "sweep" and sweep["config"]["episodes"] == 1
    assert sweep["config"]["checkpoint_id"] == ck["id"]
    assert sweep["config"]["sweep"] == {"radius": [1.2], "density": [2.0],
                                        "restitution": [0.8]}
    done = wait_job(served, sweep["id"], 240)
    rows = done["result"]["rows"]
    assert [(r["property"], r["factor"]) for r in rows] == [
        ("baseline", 1.0), ("radius", 1.2), ("density", 2.0), ("restitution", 0.8)]
    page.wait_text(rf"Sweep job #{sweep['id']}: succeeded · 4 rows", 15)
    page.wait_text(r"property\tfactor\tskill\trule\trule success rate\tSR", 5)
    for r in rows:
        page.wait_text(rf"{r['property']}\t{r['factor']:g}\texample-ball-pickup\tpickup\t"
                       rf"{r['object_success_rate']:.3f}\t{r['sr']:.3f}", 5)
    page.wait_text(r"Success rate vs factor", 5)  # the uPlot chart's title
    arts = {a["name"]: a for a in rest(served, f"jobs/{sweep['id']}/artifacts")["items"]}
    csv = arts["sweep.csv"]
    page.wait_text(rf"Artifact sweep\.csv \(#{csv['id']}, {csv['size']} bytes\): "
                   rf"GET /api/v1/artifacts/{csv['id']}/file", 5)
    assert page.button("Download sweep.csv").first.is_visible()
    page.page.get_by_text("Success rate vs factor").first.scroll_into_view_if_needed()
    page.screenshot(shots, "sweep")

    # a rollout of the pickup replays the simulated ball; its outcome names the ball's rule
    page.select("Replay skill", f"#{pickup['id']} example-ball-pickup")
    page.click("Run rollout")
    page.wait_text(rf"Rollout of checkpoint #{ck['id']} on example-ball-pickup: .*"
                   r"pickup rule (met|missed) · ball error \d+\.\d{3} m", 120)
    (roll,) = rest(served, f"checkpoints/{ck['id']}/rollouts")["items"]
    assert roll["skill_id"] == pickup["id"]
    page.page.wait_for_timeout(1500)  # part of the replay, for the screenshot
    page.screenshot(shots, "replay-ball")
    # the replay thread reports a failure as an "Error" notification
    failed = page.page.locator(".mantine-Notification-title", has_text=re.compile(r"^Error$"))
    assert failed.count() == 0
