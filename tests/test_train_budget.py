"""The wall-clock budget of a train job (``max_minutes``) through the real server and worker:
bad values are refused naming the field; a job with a budget of a few seconds and far more
iterations than fit stops on the budget with a final checkpoint and succeeds. About 20 s.
"""

from __future__ import annotations

import io

import pytest

from skills.examples.library import get_example
from tests.helpers import problem

TINY = {"robot": "humanoid_racket", "num_envs": 4, "seed": 2, "root": "fixed",
        "action_mode": "residual", "nthread": 1,
        "ppo": {"num_steps_per_env": 4, "num_learning_epochs": 1, "num_mini_batches": 1,
                "actor_hidden_dims": [16], "critic_hidden_dims": [16]}}


def forehand_skill(server, name: str) -> int:  # type: ignore[no-untyped-def]
    """The bundled forehand as a skill of ``server`` (made once per server)."""
    ex = get_example("example-forehand")
    with server.client() as c:
        for s in c.get("skills", params={"limit": 200}).json()["items"]:
            if s["name"] == name:
                return s["id"]
        r = c.post("demos", data={"name": name, "robot": ex.robot, "format": "npz"},
                   files={"file": (f"{name}.npz", io.BytesIO(ex.motion().to_bytes()),
                                   "application/octet-stream")})
        assert r.status_code == 201, r.text
        r = c.post("skills", json={"name": name, "motion_id": r.json()["motion_id"],
                                   "interaction": ex.interaction(), "goal": ex.goal})
        assert r.status_code == 201, r.text
        return r.json()["id"]


@pytest.mark.parametrize("value", [0, -1.5, "5", True, 1e6])
def test_bad_budgets_are_refused_naming_the_field(sqlite_server, value) -> None:  # type: ignore[no-untyped-def]
    sid = forehand_skill(sqlite_server, "budget-forehand")
    with sqlite_server.client("coach") as c:
        r = c.post("jobs", json={"kind": "train", "skill_ids": [sid],
                                 "config": {**TINY, "iterations": 2, "max_minutes": value}})
    p = problem(r, 422)
    assert "max_minutes" in p["detail"] or any("max_minutes" in str(e["loc"])
                                               for e in p.get("errors", [])), p


def test_training_stops_on_the_budget_with_a_final_checkpoint(sqlite_server, start_worker
                                                              ) -> None:  # type: ignore[no-untyped-def]
    server = sqlite_server
    sid = forehand_skill(server, "budget-forehand")
    with server.client("coach") as c:
        r = c.post("jobs", json={"kind": "train", "skill_ids": [sid], "config": {
            **TINY, "iterations": 100_000, "checkpoint_interval": 100_000,
            "max_minutes": 0.05}})  # 3 s
        assert r.status_code == 202, r.text
        job_id = r.json()["id"]
        start_worker(server, kinds=["train"])
        job = server.wait_job(job_id, timeout=180)
        assert job["status"] == "succeeded", (job, server.log_tail())
        res = job["result"]
        assert res["stop_reason"] == "max_minutes" and res["stopped"] is False
        assert 3.0 <= res["elapsed_s"] < 60.0
        assert 1 <= res["iterations"] < 100_000
        cps = c.get(f"jobs/{job_id}/checkpoints").json()["items"]
        # the interval was never reached: the only checkpoint is the final one
        assert [cp["iteration"] for cp in cps] == [res["iterations"]]
