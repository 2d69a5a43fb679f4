"""Throws through the real server and worker (SQLite): the bundled forehand uploaded as a
coach would, a 1-iteration train job, then an evaluate job in ``throws`` mode: its summary,
outcomes with their reasons, and the throws.json artifact with the first throw's replay; bad
throw distributions refused with the field named."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest

from skills.examples import get_example
from tests.helpers import ROOT, problem

PPO = {"num_steps_per_env": 4, "num_learning_epochs": 1, "num_mini_batches": 1,
       "actor_hidden_dims": [32], "critic_hidden_dims": [32]}


def test_balls_thrown_at_a_trained_forehand(sqlite_server, start_worker):
    server = sqlite_server
    ex = get_example("example-forehand")
    with server.client("coach") as c:
        r = c.post("demos", files={"file": ("fh.npz", ex.motion().to_bytes(),
                                            "application/octet-stream")},
                   data={"name": "throws-forehand", "format": "npz", "robot": ex.robot})
        assert r.status_code == 201, r.text
        r = c.post("skills", json={"name": "throws forehand", "motion_id": r.json()["motion_id"],
                                   "interaction": ex.interaction(), "goal": ex.goal})
        assert r.status_code == 201, r.text
        skill = r.json()
        start_worker(server, kinds=["train", "evaluate"])
        config = {"robot": ex.robot, "num_envs": 4, "iterations": 1, "nthread": 1,
                  "checkpoint_interval": 1, "action_mode": "residual", "ppo": PPO}
        r = c.post("jobs", json={"kind": "train", "skill_ids": [skill["id"]],
                                 "config": config})
        assert r.status_code == 202, r.text
        train = server.wait_job(r.json()["id"], timeout=240)
        assert train["status"] == "succeeded", train
        cid = c.get(f"jobs/{train['id']}/checkpoints").json()["items"][0]["id"]

        for bad, field in (({"speed": [6, 3]}, "speed"), ({"aim": "sideways"}, "aim"),
                           ({"tracker": {"rate_hz": 1}}, "tracker"), ({"spin": 3}, "spin")):
            p = problem(c.post(f"checkpoints/{cid}/evaluate",
                               json={"mode": "throws", "throws": bad}), 422)
            assert field in json.dumps(p), p

        throws = {"throws": 3, "speed": [4, 5], "tracker": {"rate_hz": 120, "noise_m": 0.005}}
        r = c.post(f"checkpoints/{cid}/evaluate", json={"mode": "throws", "throws": throws,
                                                       "num_envs": 3, "seed": 1})
        assert r.status_code == 202, r.text
        done = server.wait_job(r.json()["id"], timeout=300)
        assert done["status"] == "succeeded", done
        res = done["result"]
        assert res["throws"] == 3 and 0.0 <= res["hit_rate"] <= 1.0
        assert sum(res["chosen"].values()) == 3
        assert res["config"]["tracker"]["rate_hz"] == 120
        hits = [o for o in res["outcomes"] if o["hit"]]
        assert res["hit_rate"] == pytest.approx(len(hits) / 3)
        assert sum(res["misses"].values()) == 3 - len(hits)
        for o in res["outcomes"]:
            assert 4.0 - 1e-6 <= o["speed"] <= 5.0 + 1e-6
            assert (o["miss_reason"] is None) == o["hit"]
            assert "replay" not in o  # kept in the artifact
        arts = {a["name"]: a for a in c.get(f"jobs/{done['id']}/artifacts").json()["items"]}
        report = c.get(f"artifacts/{arts['throws.json']['id']}/file").json()
        replay = report["outcomes"][0]["replay"]
        assert replay["path"] and replay["fixes"] and len(replay["frames"]) == len(
            replay["path"])

    # the same from the CLI: `studio evaluate --throws`, its summary on stderr
    proc = subprocess.run(
        [sys.executable, "-m", "app.cli_evaluate", "--server", server.url, "--token",
         server.admin_token, "--checkpoint", str(cid), "--throws", "2", "--speed", "5", "6",
         "--num-envs", "2", "--poll", "0.3"],
        cwd=ROOT, capture_output=True, text=True, timeout=300, env=server.env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert re.search(r"throws 2 +hit rate \d\.\d\d", proc.stderr), proc.stderr[-2000:]
    assert "misses:" in proc.stderr and "chosen: throws forehand" in proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["status"] == "succeeded" and out["result"]["config"]["speed"] == [5.0, 6.0]
