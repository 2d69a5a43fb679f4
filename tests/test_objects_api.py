"""A ball skill through the real server and worker (SQLite): the bundled pickup uploaded as a
coach would, bad objects refused with nothing stored, a 1-iteration HOI train job, a robustness
sweep job (result rows and a CSV artifact) and a rollout whose frames carry the ball."""

from __future__ import annotations

import csv
import io

import httpx
import pytest

from skills.examples import get_example
from tests.helpers import problem

PPO = {"num_steps_per_env": 4, "num_learning_epochs": 1, "num_mini_batches": 1,
       "actor_hidden_dims": [32], "critic_hidden_dims": [32]}


@pytest.fixture(scope="module")
def pickup():
    ex = get_example("example-ball-pickup")
    return ex, ex.motion().to_bytes()


def _motion(c: httpx.Client, npz: bytes, name: str) -> int:
    r = c.post("demos", files={"file": (f"{name}.npz", npz, "application/octet-stream")},
               data={"name": name, "format": "npz", "robot": "humanoid"})
    assert r.status_code == 201, r.text
    return r.json()["motion_id"]


@pytest.mark.parametrize("obj, field", [
    ({"kind": "ball", "radius": -0.1}, "object.radius"),
    ({"kind": "ball", "radius": 0.12, "mass": 1e12}, "object.mass"),
    ({"kind": "box", "mass": 1.0}, "object.size"),
    ({"kind": "ball", "radius": 0.12, "restitution": 1.2}, "object.restitution"),
    ({"kind": "box", "size": [0.3, 0.3, 0.3], "success": "layup"}, "object.success"),
    ({"kind": "ball", "radius": 0.12, "friction": "sticky"}, "object.friction"),
])
def test_bad_objects_get_422_and_nothing_is_stored(sqlite_server, pickup, obj, field):
    ex, npz = pickup
    with sqlite_server.client("coach") as c:
        mid = _motion(c, npz, f"bad-{field}")
        p = problem(c.post("skills", json={"name": f"bad {field}", "motion_id": mid,
                                           "interaction": ex.interaction(), "object": obj}),
                    422)
        assert field in p["detail"], p
        names = [s["name"] for s in c.get("skills", params={"limit": 200}).json()["items"]]
        assert f"bad {field}" not in names


def test_ball_skill_trains_sweeps_and_replays(sqlite_server, start_worker, pickup):
    server = sqlite_server
    ex, npz = pickup
    with server.client("coach") as c:
        mid = _motion(c, npz, "api-pickup")
        r = c.post("skills", json={"name": "api pickup", "motion_id": mid,
                                   "interaction": ex.interaction(), "goal": ex.goal,
                                   "object": ex.obj})
        assert r.status_code == 201, r.text
        skill = r.json()
        assert skill["object"]["success"] == "pickup" and skill["object"]["kind"] == "ball"
        start_worker(server, kinds=["train", "evaluate"])
        config = {"robot": "humanoid", "num_envs": 4, "iterations": 1, "nthread": 1,
                  "checkpoint_interval": 1, "action_mode": "residual", "reward_mode": "hoi",
                  "ppo": PPO}
        r = c.post("jobs", json={"kind": "train", "skill_ids": [skill["id"]],
                                 "config": config})
        assert r.status_code == 202, r.text
        train = server.wait_job(r.json()["id"], timeout=240)
        assert train["status"] == "succeeded", train
        metrics = c.get(f"jobs/{train['id']}/metrics").json()["items"]
        assert any("reward/hoi" in m["values"] for m in metrics), metrics[-1]
        cid = c.get(f"jobs/{train['id']}/checkpoints").json()["items"][0]["id"]

        # a sweep: the baseline and each factor of each property, as rows and a CSV
        sweep = {"radius": [0.8, 1.2], "restitution": [0.9]}
        r = c.post(f"checkpoints/{cid}/evaluate", json={
            "mode": "sweep", "sweep": sweep, "episodes": 2, "num_envs": 2})
        assert r.status_code == 202, r.text
        done = server.wait_job(r.json()["id"], timeout=240)
        assert done["status"] == "succeeded", done
        rows = done["result"]["rows"]
        assert [(x["property"], x["factor"]) for x in rows] == [
            ("baseline", 1.0), ("radius", 0.8), ("radius", 1.2), ("restitution", 0.9)]
        assert all(x["rule"] == "pickup" and 0.0 <= x["object_success_rate"] <= 1.0
                   for x in rows)
        assert rows[1]["radius"] == pytest.approx(0.8 * ex.obj["radius"])
        assert rows[3]["restitution"] == pytest.approx(0.9 * ex.obj["restitution"])
        arts = {a["name"]: a for a in c.get(f"jobs/{done['id']}/artifacts").json()["items"]}
        assert {"sweep.json", "sweep.csv"} <= set(arts)
        text = c.get(f"artifacts/{arts['sweep.csv']['id']}/file").text
        table = list(csv.DictReader(io.StringIO(text)))
        assert len(table) == 4 and table[2]["property"] == "radius"
        assert float(table[2]["factor"]) == 1.2

        problem(c.post(f"checkpoints/{cid}/evaluate", json={"mode": "sweep",
                                                             "sweep": {"mass": [2.0]}}), 422)
        problem(c.post(f"checkpoints/{cid}/evaluate", json={"mode": "sweep",
                                                             "sweep": {"radius": [0.0]}}), 422)

        # a rollout replays the simulated ball with the robot
        r = c.post(f"checkpoints/{cid}/rollouts", json={"skill_id": skill["id"]})
        assert r.status_code in (200, 201), r.text
        roll = r.json()
        frames = roll.get("frames") or c.get(f"rollouts/{roll['id']}").json()["frames"]
        assert frames and all(len(f["object_pos"]) == 3 for f in frames)


def test_hoi_needs_an_object(sqlite_server):
    kick = get_example("example-kick")
    with sqlite_server.client("coach") as c:
        mid = _motion(c, kick.motion().to_bytes(), "api-kick")
        r = c.post("skills", json={"name": "api kick", "motion_id": mid,
                                   "interaction": kick.interaction()})
        assert r.status_code == 201, r.text
        p = problem(c.post("jobs", json={"kind": "train", "skill_ids": [r.json()["id"]],
                                         "config": {"reward_mode": "hoi"}}), 422)
        assert "reward_mode" in p["detail"]
