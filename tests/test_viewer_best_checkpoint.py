"""Replay's *Best checkpoint*: the studio in-process, a tab over a plain websocket. A job whose
probe swung (as a floating-base pickup's did: SR 0.94 early, 0.02 at the end) offers the
checkpoint with the best stored probe, and each checkpoint shows its probe figures."""

from __future__ import annotations

import time

from tests.viewer_env import make_env, replay_tab, wait_option


def _value(tab, label: str, want: str, timeout_s: float = 20.0) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while tab.control(label)["props"].get("value") != want:
        assert time.monotonic() < deadline, tab.control(label)["props"].get("value")
        time.sleep(0.1)


def test_best_checkpoint_selects_the_best_probe(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from app.services.checkpoints import add_checkpoint
    from storage.blobs import BlobStore
    from storage.models import Job
    gen = make_env(tmp_path, monkeypatch)
    env = next(gen)
    try:
        policy = tmp_path / "policy.pt"
        policy.write_bytes(b"a policy")
        sha, size = BlobStore(env.settings.blob_dir).put_file(policy)
        probes = {100: {"eval/success_rate": 0.94, "eval/object_success_rate": 0.59,
                        "eval/fall_rate": 0.03, "eval/target_error_m": 0.08},
                  200: {"eval/success_rate": 0.81, "eval/object_success_rate": 0.91,
                        "eval/fall_rate": 0.06, "eval/target_error_m": 0.046},
                  300: {"eval/success_rate": 0.02, "eval/object_success_rate": 0.02,
                        "eval/fall_rate": 0.98, "eval/target_error_m": 0.2}}
        with env.db.session() as s:
            job = Job(kind="train", status="succeeded", config={}, skill_ids=[])
            s.add(job)
            s.flush()
            job_id = job.id
            bare = add_checkpoint(s, job_id, 50, sha, size, "c50.pt", {"iteration": 50}).id
            ids = {it: add_checkpoint(s, job_id, it, sha, size, f"c{it}.pt",
                                      {"iteration": it, **m}).id for it, m in probes.items()}
        tab = replay_tab(env, job_id)
        try:
            last = f"#{ids[300]} iteration 300"
            wait_option(tab, "Checkpoint", last)
            tab.set_value("Checkpoint", last)
            tab.wait_markdown(r"Evaluated in training: SR \*\*0\.02\*\* · object rule 0\.02 · "
                              r"falls 98 % · 20\.0 cm$")
            tab.set_value("Checkpoint", f"#{bare} iteration 50")
            tab.wait_markdown(r"Not evaluated during training")
            tab.click("Best checkpoint")
            _value(tab, "Checkpoint", f"#{ids[200]} iteration 200")
            tab.wait_markdown(r"SR \*\*0\.81\*\* · object rule 0\.91 · falls 6 % · 4\.6 cm · "
                              r"\*\*the job's best\*\*")
        finally:
            tab.close()
    finally:
        gen.close()
