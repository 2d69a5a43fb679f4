"""Evaluation jobs and rollouts through the real server and a real worker (SQLite).

A real PPO checkpoint comes from a 1-iteration `train` job on the bundled forehand; then
POST /checkpoints/{id}/evaluate runs an `evaluate` job (SR, GSR, errors, per-target outcomes,
a report artifact) and POST /checkpoints/{id}/rollouts simulates and stores one episode.
About 40 s (the train and evaluate jobs run in worker child processes).
"""

from __future__ import annotations

import json

import httpx
import pytest

from skills.examples import get_example
from tests.helpers import problem


@pytest.fixture(scope="module")
def forehand_npz() -> bytes:
    return get_example("example-forehand").motion().to_bytes()


def _skill(c: httpx.Client, npz: bytes, name: str) -> dict:
    r = c.post("demos", files={"file": (f"{name}.npz", npz, "application/octet-stream")},
               data={"name": name, "format": "npz", "robot": "humanoid_racket"})
    assert r.status_code == 201, r.text
    ex = get_example("example-forehand")
    r = c.post("skills", json={"name": name, "motion_id": r.json()["motion_id"],
                               "interaction": ex.interaction(), "goal": ex.goal})
    assert r.status_code == 201, r.text
    return r.json()


def test_evaluate_job_and_rollouts(sqlite_server, start_worker, forehand_npz,
                                   capsys) -> None:  # type: ignore[no-untyped-def]
    server = sqlite_server
    with server.client("coach") as c:
        skill = _skill(c, forehand_npz, "rollout-forehand")
        other = _skill(c, forehand_npz, "rollout-forehand-untrained")
        start_worker(server, kinds=["train", "evaluate"])
        r = c.post("jobs", json={"kind": "train", "skill_ids": [skill["id"]], "config": {
            "robot": "humanoid_racket", "num_envs": 4, "iterations": 1,
            "checkpoint_interval": 1, "action_mode": "residual", "nthread": 1,
            "ppo": {"num_steps_per_env": 4, "num_learning_epochs": 1, "num_mini_batches": 1,
                    "actor_hidden_dims": [32], "critic_hidden_dims": [32]}}})
        assert r.status_code == 202, r.text
        train = server.wait_job(r.json()["id"], timeout=180)
        assert train["status"] == "succeeded", train
        cps = c.get(f"jobs/{train['id']}/checkpoints").json()["items"]
        cid = cps[0]["id"]

        # evaluate: a job of kind evaluate with the report as result and as an artifact
        r = c.post(f"checkpoints/{cid}/evaluate", json={"episodes": 2, "num_envs": 2,
                                                         "tolerance_m": 0.15})
        assert r.status_code == 202, r.text
        job = r.json()
        assert job["kind"] == "evaluate" and job["config"]["checkpoint_id"] == cid
        done = server.wait_job(job["id"], timeout=180)
        assert done["status"] == "succeeded", done
        rep = done["result"]
        assert rep["checkpoint_id"] == cid and rep["tolerance_m"] == 0.15
        assert 0.0 <= rep["sr"] <= 1.0 and 0.0 <= rep["gsr"] <= 1.0
        s = rep["skills"][0]
        assert s["skill_id"] == skill["id"] and len(s["outcomes"]) == 2
        assert {"target", "error_m", "success", "fallen"} <= set(s["outcomes"][0])
        arts = c.get(f"jobs/{job['id']}/artifacts").json()["items"]
        assert [a["kind"] for a in arts] == ["report"]

        problem(c.post("checkpoints/999999/evaluate", json={}), 404)
        problem(c.post(f"checkpoints/{cid}/evaluate", json={"episodes": 0}), 422)
        p = problem(c.post(f"checkpoints/{cid}/evaluate", json={"skill_ids": [other["id"]]}),
                    422)
        assert "skill_ids" in p["detail"]

        # rollouts: simulated on the server, stored, read back
        target = [x + d for x, d in zip(skill["nominal"]["position"], [0.05, 0, 0],
                                        strict=True)]
        r = c.post(f"checkpoints/{cid}/rollouts",
                   json={"skill_id": skill["id"], "target": {"position": target}})
        assert r.status_code == 201, r.text + server.log_tail()
        ro = r.json()
        assert ro["checkpoint_id"] == cid and ro["skill_id"] == skill["id"]
        assert ro["target"]["position"] == pytest.approx(target)
        assert ro["contact_time_s"] == pytest.approx(skill["nominal"]["time_s"])
        assert len(ro["frames"]) > 10 and len(ro["frames"][0]["joint_pos"]) == \
            len(ro["joint_names"])
        assert set(ro["outcome"]) >= {"success", "error_m", "fallen"}
        got = c.get(f"rollouts/{ro['id']}").json()
        assert got["frames"] == ro["frames"] and got["outcome"] == ro["outcome"]
        listed = c.get(f"checkpoints/{cid}/rollouts").json()["items"]
        assert [x["id"] for x in listed] == [ro["id"]]

        p = problem(c.post(f"checkpoints/{cid}/rollouts", json={"skill_id": other["id"]}), 422)
        assert "skill_id" in p["detail"]
        problem(c.post(f"checkpoints/{cid}/rollouts",
                       json={"skill_id": skill["id"],
                             "target": {"position": target, "direction": [0, 0, 0]}}), 422)
        problem(c.post(f"checkpoints/{cid}/rollouts",
                       json={"skill_id": skill["id"], "target": {"position": [1, 2]}}), 422)
        problem(c.post("checkpoints/999999/rollouts", json={"skill_id": skill["id"]}), 404)
        problem(c.get("rollouts/999999"), 404)
        problem(c.get(f"rollouts/{arts[0]['id']}"), 404)  # a report is not a rollout
    with server.client("worker") as w:
        problem(w.post(f"checkpoints/{cid}/rollouts", json={"skill_id": skill["id"]}), 403)

    # the CLI: `studio evaluate` submits, follows and prints the report
    from app import cli_evaluate

    rc = cli_evaluate.main(["--server", server.url, "--token", server.token("coach"),
                            "--checkpoint", str(cid), "--skill", skill["name"],
                            "--episodes", "1", "--num-envs", "1", "--poll", "0.2"])
    assert rc == 0
    captured = capsys.readouterr()
    out = json.loads(captured.out.strip().splitlines()[-1])
    assert out["status"] == "succeeded" and out["result"]["skills"][0]["skill_id"] == skill["id"]
    assert "GSR" in captured.err and "rollout-forehand" in captured.err
    with pytest.raises(SystemExit, match="404"):
        cli_evaluate.main(["--server", server.url, "--token", server.token("coach"),
                           "--checkpoint", "999999"])
