"""TensorBoard logs of a train job through the real server and worker: the worker uploads the
run's event files (kind ``tensorboard``) with each checkpoint and at the end; ``studio
tensorboard`` downloads them, and tensorboard's own reader finds every iteration's scalars.
About 15 s.
"""

from __future__ import annotations

import shlex
from pathlib import Path

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from app.cli import main as studio
from tests.test_train_budget import TINY, forehand_skill

TAGS = {"reward/total", "reward/body_pos", "loss/value", "action_std", "env_steps_per_s",
        "learning_rate"}


def test_event_files_are_uploaded_and_read_back(sqlite_server, start_worker, tmp_path,
                                                 capsys) -> None:  # type: ignore[no-untyped-def]
    server = sqlite_server
    sid = forehand_skill(server, "tensorboard-forehand")
    with server.client("coach") as c:
        r = c.post("jobs", json={"kind": "train", "skill_ids": [sid], "config": {
            **TINY, "iterations": 3, "checkpoint_interval": 2}})
        assert r.status_code == 202, r.text
        job_id = r.json()["id"]
        start_worker(server, kinds=["train"])
        job = server.wait_job(job_id, timeout=180)
        assert job["status"] == "succeeded", (job, server.log_tail())
        arts = c.get(f"jobs/{job_id}/artifacts", params={"kind": "tensorboard"}).json()["items"]
    # one event file, sent at the checkpoint of iteration 2 and again, grown, at the end
    arts.sort(key=lambda a: a["id"])
    assert [a["meta"]["iteration"] for a in arts] == [2, 3], arts
    assert len({a["name"] for a in arts}) == 1
    assert arts[0]["name"].startswith("events.out.tfevents.")

    logdir = tmp_path / "logs"
    rc = studio(["tensorboard", str(job_id), "--logdir", str(logdir), "--no-launch",
                 "--server", server.url, "--token", server.token("viewer")])
    assert rc == 0
    cmd = shlex.split(capsys.readouterr().out.strip().splitlines()[-1])
    assert cmd[-2:] == ["--logdir", str(logdir)]
    assert Path(cmd[0]).name == "tensorboard" or cmd[1:3] == ["-m", "tensorboard.main"], cmd
    files = list((logdir / f"job-{job_id}").iterdir())
    assert [f.name for f in files] == [arts[0]["name"]]

    acc = EventAccumulator(str(files[0]))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert TAGS <= tags, sorted(tags)
    for tag in TAGS:
        assert [e.step for e in acc.Scalars(tag)] == [1, 2, 3], tag
    with server.client() as c:
        metrics = {m["iteration"]: m["values"]
                   for m in c.get(f"jobs/{job_id}/metrics").json()["items"]}
    logged = {e.step: e.value for e in acc.Scalars("reward/total")}
    for it in (1, 2, 3):  # the same numbers the metrics route reports
        assert abs(logged[it] - metrics[it]["reward/total"]) < 1e-5


def test_a_job_without_logs_is_refused_clearly(sqlite_server, tmp_path) -> None:  # type: ignore[no-untyped-def]
    import pytest

    with pytest.raises(SystemExit, match="404"):
        studio(["tensorboard", "2147483647", "--logdir", str(tmp_path), "--no-launch",
                "--server", sqlite_server.url, "--token", sqlite_server.token("viewer")])
