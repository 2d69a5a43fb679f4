"""ONNX export: the exported file acts as the torch policy on a recorded rollout, and carries
the deployment metadata (joint order, gains, action mapping, observation layout, normaliser,
control rate, skills and goal encoding). A tiny real PPO run on CPU: about 10 s.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from skills.env.config import EnvConfig
from skills.examples.library import get_example
from skills.robots import get_robot
from skills.train.checkpoint import load_checkpoint, load_policy
from skills.train.config import PPOConfig
from skills.train.export import FORMAT, export_onnx, read_metadata
from skills.train.runner import Trainer

TINY = PPOConfig(num_steps_per_env=16, num_learning_epochs=1, num_mini_batches=1,
                 actor_hidden_dims=[32, 32], critic_hidden_dims=[32])


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    ex = get_example("example-forehand")
    motion = ex.motion()
    skill = ex.skill(motion)
    skill.id = 41
    cfg = EnvConfig(num_envs=4, root="fixed", action_mode="default", seed=3, nthread=1)
    trainer = Trainer(get_robot(ex.robot), [skill], [motion], cfg, TINY)
    trainer.train(2)
    folder = tmp_path_factory.mktemp("export")
    path = trainer.save(folder / "policy.pt")
    yield trainer, path, folder
    trainer.close()


def _floats(text: str) -> np.ndarray:
    return np.array([float(x) for x in text.split(",")])


def test_onnx_actions_match_torch_on_a_recorded_rollout(run) -> None:
    import onnxruntime as ort

    trainer, path, folder = run
    policy, _ = load_policy(path)
    env = trainer.env
    obs = env.get_observations()["actor"]
    recorded = []
    for _ in range(30):  # a real rollout of the exported policy's torch twin
        recorded.append(obs.clone())
        obs, *_ = env.step(policy(obs))
        obs = obs["actor"]
    batch = torch.cat(recorded)
    out = export_onnx(path, folder / "policy.onnx")
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == ["obs"]
    got = sess.run(["actions"], {"obs": batch.numpy()})[0]
    want = policy(batch).numpy()
    assert got.shape == (len(batch), len(trainer.robot.joint_names))
    assert np.abs(want).max() > 0  # a policy that answers zeros would pass trivially
    assert np.allclose(got, want, atol=1e-5), np.abs(got - want).max()


def test_metadata_describes_the_deployment(run) -> None:
    trainer, path, folder = run
    meta = read_metadata(export_onnx(path, folder / "meta.onnx"))
    robot, cfg = trainer.robot, trainer.env_cfg
    assert meta["format"] == FORMAT and meta["robot"] == robot.name
    assert meta["iteration"] == "2"
    assert meta["joint_names"].split(",") == list(robot.joint_names)
    assert np.allclose(_floats(meta["default_joint_pos"]), robot.default_joint_pos)
    assert np.allclose(_floats(meta["joint_stiffness"]), robot.kp)
    assert np.allclose(_floats(meta["joint_damping"]), robot.kd)
    assert np.allclose(_floats(meta["action_scale"]), trainer.env.action_scale.numpy())
    assert meta["action_mode"] == "default" and "default_joint_pos" in meta["action_formula"]
    assert meta["velocity_feedforward"] == "false"  # a lead only in residual mode
    assert float(meta["control_rate_hz"]) == pytest.approx(1.0 / cfg.step_dt)
    assert float(meta["step_dt"]) == pytest.approx(cfg.step_dt)
    layout = trainer.env.observation_layout()["actor"]
    assert meta["observation_names"].split(",") == [n for n, _ in layout]
    assert [int(x) for x in meta["observation_sizes"].split(",")] == [s for _, s in layout]
    dim = sum(s for _, s in layout)
    assert int(meta["observation_dim"]) == dim
    norm = trainer.alg.get_policy().obs_normalizer
    assert np.allclose(_floats(meta["obs_mean"]), norm.mean.numpy(), atol=1e-7)
    assert np.allclose(_floats(meta["obs_std"]), norm.std.numpy(), atol=1e-7)
    assert meta["obs_mean"].count(",") == dim - 1
    assert meta["skill_ids"] == "41" and meta["skill_names"] == trainer.skills[0].name
    goal = json.loads(meta["goal_encoding"])
    names = [n for n, _ in layout]
    start = sum(s for n, s in layout[:names.index("skill_onehot")])
    assert goal["skill_onehot"] == {"offset": start, "size": 1, "order": [41],
                                    "meaning": goal["skill_onehot"]["meaning"]}
    assert goal["target_pos_anchor"]["size"] == 3
    assert "metadata_note" not in meta


def test_an_old_checkpoint_exports_with_a_note(run) -> None:
    trainer, path, folder = run
    ckpt = load_checkpoint(path)
    del ckpt["deployment"]  # as written before checkpoints stored it
    old = folder / "old.pt"
    torch.save(ckpt, old)
    meta = read_metadata(export_onnx(old, folder / "old.onnx"))
    assert "predates" in meta["metadata_note"]
    assert meta["joint_names"].split(",") == list(trainer.robot.joint_names)
    assert np.allclose(_floats(meta["action_scale"]), trainer.env.action_scale.numpy())


# --- through the server: REST, CLI and the studio --------------------------------------------

def _hand_job(server, w) -> tuple[int, int]:  # type: ignore[no-untyped-def]
    """(worker id, job id): a job of a kind no fixture worker serves, claimed by hand, so the
    test can upload the checkpoints it trained in-process through the worker protocol."""
    wid = w.post("worker/register", json={"name": "export-test", "kinds": ["test_files"]}
                 ).json()["id"]
    with server.client("coach") as c:
        job = c.post("jobs", json={"kind": "test_files", "config": {}}).json()
    for _ in range(50):  # older queued jobs of that kind may come first; finish them
        got = w.post("worker/claim", json={"worker_id": wid, "kinds": ["test_files"]}
                     ).json()["job"]
        assert got is not None
        if got["id"] == job["id"]:
            return wid, job["id"]
        w.post(f"worker/jobs/{got['id']}/finish", json={"worker_id": wid, "status": "failed",
                                                         "error": "cleanup"})
    raise AssertionError("could not claim the job")


def _upload_checkpoint(w, wid: int, job_id: int, content: bytes, iteration: int) -> int:  # type: ignore[no-untyped-def]
    r = w.post(f"worker/jobs/{job_id}/artifacts",
               data={"worker_id": str(wid), "kind": "checkpoint", "name": "policy.pt",
                     "meta": json.dumps({"iteration": iteration})},
               files={"file": ("policy.pt", content, "application/octet-stream")})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def test_onnx_over_rest_and_cli(run, sqlite_server, tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    from app.cli import main as studio
    from tests.helpers import problem

    trainer, path, _ = run
    server = sqlite_server
    with server.client("worker") as w:
        wid, job_id = _hand_job(server, w)
        cid = _upload_checkpoint(w, wid, job_id, path.read_bytes(), 2)
        broken = _upload_checkpoint(w, wid, job_id, b"not a checkpoint", 0)
        w.post(f"worker/jobs/{job_id}/finish", json={"worker_id": wid, "status": "succeeded"})

    with server.client(server.token("viewer")) as c:  # a download: readers may
        first = c.get(f"checkpoints/{cid}/onnx")
        assert first.status_code == 200, first.text + server.log_tail()
        assert first.headers["content-type"] == "application/octet-stream"
        disposition = first.headers["content-disposition"]
        assert disposition.startswith(f'attachment; filename="policy-c{cid}-it2.onnx"')
        again = c.get(f"checkpoints/{cid}/onnx")
        assert again.content == first.content
        arts = c.get(f"jobs/{job_id}/artifacts", params={"kind": "onnx"}).json()["items"]
        assert len(arts) == 1 and arts[0]["meta"]["checkpoint_id"] == cid  # exported once
        assert c.get(f"artifacts/{arts[0]['id']}/file").content == first.content
        p = problem(c.get(f"checkpoints/{broken}/onnx"), 422)
        assert f"checkpoint {broken} cannot be exported" in p["detail"]
        problem(c.get("checkpoints/2147483647/onnx"), 404)
        problem(c.get("checkpoints/0/onnx"), 422)
    (tmp_path / "got.onnx").write_bytes(first.content)
    meta = read_metadata(tmp_path / "got.onnx")
    assert meta["joint_names"].split(",") == list(trainer.robot.joint_names)

    out = tmp_path / "cli" / "policy.onnx"
    rc = studio(["export", str(cid), "-o", str(out), "--server", server.url,
                 "--token", server.token("viewer")])
    assert rc == 0 and out.read_bytes() == first.content
    captured = capsys.readouterr()
    assert json.loads(captured.out.strip().splitlines()[-1])["path"] == str(out)
    assert f"{len(trainer.robot.joint_names)} joints" in captured.err
    with pytest.raises(SystemExit, match="404"):
        studio(["export", "2147483647", "-o", str(tmp_path / "x.onnx"), "--server",
                server.url, "--token", server.token("viewer")])
    assert not (tmp_path / "x.onnx").exists()


def test_replay_panel_offers_the_onnx_file(run, tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The studio in-process, a tab over a plain websocket: Export ONNX sends the file."""
    from app.services.checkpoints import add_checkpoint
    from storage.blobs import BlobStore
    from storage.models import Job
    from tests.viewer_env import make_env, replay_tab, wait_option

    _, path, _ = run
    gen = make_env(tmp_path, monkeypatch)
    env = next(gen)
    try:
        sha, size = BlobStore(env.settings.blob_dir).put_file(path)
        with env.db.session() as s:
            job = Job(kind="train", status="succeeded", config={}, skill_ids=[])
            s.add(job)
            s.flush()
            job_id = job.id
            cid = add_checkpoint(s, job_id, 2, sha, size, "policy.pt").id
        tab = replay_tab(env, job_id)
        try:
            wait_option(tab, "Checkpoint", f"#{cid} iteration 2")
            tab.set_value("Checkpoint", f"#{cid} iteration 2")
            tab.click("Export ONNX")
            tab.wait_markdown(rf"Exported checkpoint #{cid}: policy-c{cid}-it2\.onnx", 60)
            msgs = tab.snapshot()
            (start,) = [m for m in msgs if m["type"] == "FileTransferStartDownload"]
            assert start["filename"] == f"policy-c{cid}-it2.onnx"
            parts = [m for m in msgs if m["type"] == "FileTransferPart"
                     and m["transfer_uuid"] == start["transfer_uuid"]]
            content = b"".join(m["content"] for m in sorted(parts,
                                                            key=lambda m: m["part_index"]))
            assert len(content) == start["size_bytes"]
            (tmp_path / "studio.onnx").write_bytes(content)
            assert read_metadata(tmp_path / "studio.onnx")["robot"] == "humanoid_racket"
        finally:
            tab.close()
    finally:
        gen.close()


def test_a_residual_policy_s_metadata_says_its_targets_lead_the_reference(run) -> None:
    """A robot running a residual policy must add the reference's velocity lead, or its
    servos lag the motion the policy was trained on."""
    from skills.train.export import policy_metadata

    _, path, _ = run
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    ckpt["env_config"]["action_mode"] = "residual"
    ckpt["deployment"] = {**ckpt["deployment"], "action_mode": "residual",
                          "velocity_feedforward": True}
    meta = policy_metadata(ckpt)
    assert meta["velocity_feedforward"] == "true"
    assert "(kd / kp) * the reference's joint velocity" in meta["action_formula"]
    ckpt["deployment"]["velocity_feedforward"] = False
    assert "kd / kp" not in policy_metadata(ckpt)["action_formula"]
    assert policy_metadata(ckpt)["torque_feedforward"] == "false"


def test_a_torque_led_policy_s_metadata_names_the_torque(run) -> None:
    """A policy trained with the reference's inverse-dynamics torque in its targets needs the
    same torque / kp added on the robot: the metadata says so and names how it is computed."""
    from skills.env.config import EnvConfig
    from skills.robots import get_robot
    from skills.train.export import deployment_data, policy_metadata

    _, path, _ = run
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    robot = get_robot(ckpt["robot"])
    cfg = EnvConfig(action_mode="residual", root="fixed", torque_feedforward=True)
    ckpt["env_config"] = cfg.to_dict()
    ckpt["deployment"] = deployment_data(robot, cfg, [0.2] * robot.num_joints)
    meta = policy_metadata(ckpt)
    assert meta["torque_feedforward"] == "true" and meta["velocity_feedforward"] == "true"
    assert "mj_inverse" in meta["action_formula"] and "/ kp" in meta["action_formula"]


def test_a_target_led_policy_carries_its_gains_to_the_robot(tmp_path) -> None:
    """A policy trained with the target's joint offset in its targets aims only when the robot
    adds the same offset: the checkpoint stores the per-skill gains the env used, and the
    exported metadata gives them with the formula and the fade."""
    import json

    from skills.train.export import policy_metadata

    ex = get_example("example-forehand")
    motion = ex.motion()
    skill = ex.skill(motion)
    skill.id = 42
    cfg = EnvConfig(num_envs=4, root="fixed", action_mode="residual", seed=3, nthread=1,
                    target_feedforward=True, target_feedforward_ramp_s=0.4)
    trainer = Trainer(get_robot(ex.robot), [skill], [motion], cfg, TINY)
    try:
        trainer.train(1)
        path = trainer.save(tmp_path / "policy.pt")
        grid = trainer.env.lead_grid.double().numpy()
        lo = trainer.env.lead_lo.double().numpy()
    finally:
        trainer.close()
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    meta = policy_metadata(ckpt)
    assert meta["target_feedforward"] == "true"
    stored = np.array(json.loads(meta["target_lead_offsets"]))
    assert stored.shape == grid.shape and stored.shape[-1] == get_robot(ex.robot).num_joints
    assert np.abs(grid).max() > 0.1 and np.allclose(stored, grid, atol=1e-5)
    assert np.allclose(json.loads(meta["target_lead_lo"]), lo)
    assert float(meta["target_feedforward_ramp_s"]) == 0.4
    assert "trilinear interpolation of target_lead_offsets[skill]" in meta["action_formula"]
    assert "the root's drift" in meta["action_formula"]
    plain = torch.load(tmp_path / "policy.pt", map_location="cpu", weights_only=True)
    plain["deployment"]["target_feedforward"] = False
    assert policy_metadata(plain)["target_feedforward"] == "false"
    assert "target_lead_offsets" not in policy_metadata(plain)
