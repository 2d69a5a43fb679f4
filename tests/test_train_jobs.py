"""The ``train`` job through the real queue: a real server, real worker processes, real PPO.

Metrics arrive every iteration, checkpoints are stored at the interval and at the end, cancel
stops a running job within an iteration, a requeued job (its worker killed) resumes from its
last checkpoint and continues the iteration count, bad configs are refused. About 60 s.
"""

from __future__ import annotations

import io
import time

import pytest
import torch

from skills.examples.library import get_example
from tests.helpers import problem

SMALL_PPO = {"num_steps_per_env": 8, "num_learning_epochs": 1, "num_mini_batches": 2,
             "actor_hidden_dims": [32, 32], "critic_hidden_dims": [32, 32]}


def _config(**over):
    cfg = {"robot": "humanoid_racket", "num_envs": 8, "iterations": 3, "seed": 1,
           "root": "fixed", "action_mode": "residual", "checkpoint_interval": 2,
           "nthread": 1, "ppo": SMALL_PPO}
    cfg.update(over)
    return cfg


@pytest.fixture(scope="module")
def forehand_skill(sqlite_server) -> int:
    """The example forehand uploaded as a motion file and made a skill over the API."""
    ex = get_example("example-forehand")
    motion = ex.motion()
    with sqlite_server.client() as c:
        existing = [s for s in c.get("skills", params={"limit": 200}).json()["items"]
                    if s["name"] == "train-test-forehand"]
        if existing:
            return existing[0]["id"]
        r = c.post("demos", data={"name": "forehand", "robot": ex.robot, "format": "npz"},
                   files={"file": ("forehand.npz", io.BytesIO(motion.to_bytes()),
                                   "application/octet-stream")})
        assert r.status_code == 201, r.text
        motion_id = r.json()["motion_id"]
        r = c.post("skills", json={"name": "train-test-forehand", "motion_id": motion_id,
                                   "interaction": ex.interaction(), "goal": ex.goal})
        assert r.status_code == 201, r.text
        return r.json()["id"]


def _submit(server, skill_id: int, config: dict) -> dict:
    with server.client() as c:
        r = c.post("jobs", json={"kind": "train", "skill_ids": [skill_id], "config": config})
        assert r.status_code == 202, r.text
        return r.json()


def _metrics(server, job_id: int) -> list[dict]:
    with server.client() as c:
        return c.get(f"jobs/{job_id}/metrics").json()["items"]


def _checkpoints(server, job_id: int) -> list[dict]:
    with server.client() as c:
        return c.get(f"jobs/{job_id}/checkpoints").json()["items"]


def _wait(cond, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.mark.slow
def test_train_job_streams_metrics_and_stores_checkpoints(sqlite_server, start_worker,
                                                          forehand_skill, tmp_path):
    job = _submit(sqlite_server, forehand_skill,
                  _config(num_envs=16, ppo={**SMALL_PPO, "num_steps_per_env": 48}))
    worker = start_worker(sqlite_server, kinds=["train"])
    done = sqlite_server.wait_job(job["id"], timeout=240)
    assert done["status"] == "succeeded", (done, worker.log()[-3000:])
    items = _metrics(sqlite_server, job["id"])
    assert [m["iteration"] for m in items] == [1, 2, 3]
    for m in items:
        for key in ("reward/body_pos", "reward/target_pos", "reward/action_rate",
                    "env_steps_per_s", "iteration_s"):
            assert key in m["values"], key
    assert any("success_rate" in m["values"] for m in items)
    cks = _checkpoints(sqlite_server, job["id"])
    assert sorted(c["iteration"] for c in cks) == [2, 3]
    with sqlite_server.client() as c:
        last = max(cks, key=lambda c: c["iteration"])
        blob = c.get(f"checkpoints/{last['id']}/file")
        assert blob.status_code == 200
    path = tmp_path / "ck.pt"
    path.write_bytes(blob.content)
    ck = torch.load(path, weights_only=True)
    assert ck["iteration"] == 3 and ck["robot"] == "humanoid_racket"
    assert done["progress"] == pytest.approx(1.0)
    # the deterministic probe at each checkpoint: in its meta, the metrics and the result
    for c in cks:
        assert 0.0 <= c["meta"]["eval/success_rate"] <= 1.0, c["meta"]
    probed = {m["iteration"] for m in items if "eval/success_rate" in m["values"]}
    assert probed == {2, 3}
    assert done["result"]["final"]["eval/success_rate"] == last["meta"]["eval/success_rate"]
    assert "evaluation SR" in done["message"]


@pytest.mark.slow
def test_cancel_stops_a_running_train_job(sqlite_server, start_worker, forehand_skill):
    job = _submit(sqlite_server, forehand_skill, _config(iterations=5000,
                                                         checkpoint_interval=1000))
    start_worker(sqlite_server, kinds=["train"])
    _wait(lambda: len(_metrics(sqlite_server, job["id"])) >= 2, 180, "first metrics")
    with sqlite_server.client() as c:
        assert c.post(f"jobs/{job['id']}/cancel").status_code == 200
    t0 = time.monotonic()
    done = sqlite_server.wait_job(job["id"], timeout=60)
    assert done["status"] == "cancelled"
    assert time.monotonic() - t0 < 30
    n = len(_metrics(sqlite_server, job["id"]))
    time.sleep(1.0)
    assert len(_metrics(sqlite_server, job["id"])) == n < 5000


@pytest.mark.slow
def test_requeued_train_job_resumes_from_its_checkpoint(sqlite_server, start_worker,
                                                        forehand_skill):
    job = _submit(sqlite_server, forehand_skill, _config(iterations=8, checkpoint_interval=2,
                                                         seed=5))
    first = start_worker(sqlite_server, kinds=["train"], name="first")
    _wait(lambda: any(c["iteration"] >= 2 for c in _checkpoints(sqlite_server, job["id"])),
          180, "a checkpoint")
    first.kill()  # the lease expires and the job is requeued
    ck_iter = max(c["iteration"] for c in _checkpoints(sqlite_server, job["id"]))
    start_worker(sqlite_server, kinds=["train"], name="second")
    done = sqlite_server.wait_job(job["id"], timeout=240)
    assert done["status"] == "succeeded", done
    assert done["attempts"] >= 2
    assert done["result"]["resumed_from"] >= ck_iter
    assert done["result"]["iterations"] == 8
    its = sorted(c["iteration"] for c in _checkpoints(sqlite_server, job["id"]))
    assert its[-1] == 8
    metric_its = [m["iteration"] for m in _metrics(sqlite_server, job["id"])]
    assert max(metric_its) == 8
    # the second attempt started after the checkpoint, not from iteration 1
    assert metric_its.count(1) == 1


def test_train_config_is_validated(sqlite_server, forehand_skill):
    with sqlite_server.client() as c:
        for bad in (_config(num_envs=0), _config(iterations=float("inf")),
                    _config(rewards={"no_such_term": 1.0}), _config(root="pinned"),
                    _config(unknown=1), _config(robot="humanoid"),
                    _config(velocity_feedforward="sometimes"),
                    _config(torque_feedforward=True, action_mode="default"),
                    _config(target_feedforward=True, action_mode="default"),
                    _config(target_feedforward=True, target_feedforward_ramp_s=0.0),
                    _config(ppo={**SMALL_PPO, "learning_rate": -1})):
            r = c.post("jobs", content=__import__("json").dumps(
                {"kind": "train", "skill_ids": [forehand_skill], "config": bad},
                allow_nan=True), headers={"content-type": "application/json"})
            problem(r, 422)
        # an unknown reward setting is refused with the names the declared terms accept
        body = problem(c.post("jobs", json={"kind": "train", "skill_ids": [forehand_skill],
                                            "config": _config(rewards={"no_such_term": 1.0})}),
                       422)
        assert "no_such_term" in str(body) and "target_pos_fine_std" in str(body)
        body = problem(c.post("jobs", json={"kind": "train", "skill_ids": [forehand_skill],
                                            "config": _config(torque_feedforward=True,
                                                              action_mode="default")}), 422)
        assert "torque_feedforward needs action_mode 'residual'" in str(body)
        body = problem(c.post("jobs", json={"kind": "train", "skill_ids": [forehand_skill],
                                            "config": _config(target_feedforward=True,
                                                              action_mode="default")}), 422)
        assert "target_feedforward needs action_mode 'residual'" in str(body)
        problem(c.post("jobs", json={"kind": "train", "skill_ids": [],
                                     "config": _config()}), 422)
        problem(c.post("jobs", json={"kind": "train", "skill_ids": [987654],
                                     "config": _config()}), 422)
        cfg = _config()
        del cfg["robot"]  # the skills' robot is the default, and the stored config records it
        r = c.post("jobs", json={"kind": "train", "skill_ids": [forehand_skill], "config": cfg})
        assert r.status_code == 202, r.text
        assert r.json()["config"]["robot"] == "humanoid_racket"
        assert c.post(f"jobs/{r.json()['id']}/cancel").status_code == 200
        cfg["robot"] = None
        no_skill = c.post("jobs", json={"kind": "train", "skill_ids": [987654], "config": cfg})
        assert "skill 987654 does not exist" in problem(no_skill, 422)["detail"]


@pytest.mark.slow
def test_cli_train_submits_and_shows_a_progress_bar(sqlite_server, start_worker,
                                                    forehand_skill, tmp_path):
    import json
    import subprocess
    import sys

    from tests.helpers import ROOT

    start_worker(sqlite_server, kinds=["train"])
    cfg = tmp_path / "train.json"
    cfg.write_text(json.dumps(_config(iterations=2)))
    proc = subprocess.run(
        [sys.executable, "-m", "app.cli_train", "--server", sqlite_server.url,
         "--token", sqlite_server.admin_token, "--skill", "train-test-forehand",
         "--config", str(cfg), "--poll", "0.3"],
        cwd=ROOT, capture_output=True, text=True, timeout=240, env=sqlite_server.env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "[" + "#" * 30 + "] 100.0%" in proc.stderr
    assert "it 2/2" in proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["status"] == "succeeded" and out["result"]["iterations"] == 2
    # a skill that does not exist is refused with its name
    bad = subprocess.run(
        [sys.executable, "-m", "app.cli_train", "--server", sqlite_server.url,
         "--token", sqlite_server.admin_token, "--skill", "no-such-skill"],
        cwd=ROOT, capture_output=True, text=True, timeout=60, env=sqlite_server.env)
    assert bad.returncode != 0 and "no-such-skill" in bad.stderr


def test_every_studio_preset_is_a_valid_train_config(sqlite_server, forehand_skill):
    """The Train panel's presets go through the same validation as a REST job: each one is
    accepted (and cancelled again), with its settings stored as given."""
    from app.viewer.panels.train import PRESETS

    with sqlite_server.client() as c:
        for name, preset in PRESETS.items():
            r = c.post("jobs", json={"kind": "train", "skill_ids": [forehand_skill],
                                     "config": preset})
            assert r.status_code == 202, (name, r.text)
            stored = r.json()["config"]
            for key, value in preset.items():
                if key != "ppo":
                    assert stored[key] == value, (name, key)
            assert c.post(f"jobs/{r.json()['id']}/cancel").status_code == 200
