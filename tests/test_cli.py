"""The studio CLI: help texts, token create/list/revoke (hash only stored), import, and
`studio serve` with its local worker, admin token file and clean shutdown."""

from __future__ import annotations

import hashlib
import os
import sqlite3
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from tests.helpers import ROOT, base_env, problem, start_server


def studio(args: list[str], env: dict[str, str], timeout: float = 120
           ) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "app.cli", *args], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def test_help_for_every_command() -> None:
    env = base_env()
    for cmd in (["--help"], ["serve", "--help"], ["worker", "--help"], ["token", "--help"],
                ["token", "create", "--help"], ["import", "--help"], ["train", "--help"],
                ["evaluate", "--help"]):
        r = studio(cmd, env)
        assert r.returncode == 0, (cmd, r.stderr)
        assert "usage: studio" in r.stdout
    assert "--token" in studio(["worker", "--help"], env).stdout
    assert "coach" in studio(["token", "create", "--help"], env).stdout
    r = studio(["token", "create", "--role", "boss"], env)
    assert r.returncode == 2 and "invalid choice" in r.stderr
    r = studio(["worker", "--server", "http://127.0.0.1:9"], {**env, "STUDIO_TOKEN": ""})
    assert r.returncode == 2 and "token" in r.stderr


def test_token_create_list_revoke_and_import(tmp_path: Path) -> None:
    env = base_env({"STUDIO_DATA_DIR": str(tmp_path)})
    env.pop("STUDIO_DATABASE_URL", None)
    r = studio(["token", "create", "--role", "coach", "--name", "cli coach"], env)
    assert r.returncode == 0, r.stderr
    secret = r.stdout.strip()
    assert secret.startswith("stu_") and "shown once" in r.stderr
    db = sqlite3.connect(tmp_path / "studio.db")
    rows = db.execute("SELECT id, role, token_hash FROM api_tokens").fetchall()
    assert rows == [(1, "coach", hashlib.sha256(secret.encode()).hexdigest())]
    db.close()
    assert secret.encode() not in (tmp_path / "studio.db").read_bytes()
    listed = studio(["token", "list"], env).stdout
    assert "coach" in listed and secret not in listed and secret[:10] in listed

    server = start_server(tmp_path, None)
    try:
        with server.client(secret) as c:
            assert c.get("jobs").status_code == 200
        # studio import over REST with that token
        from skills.kinematics import motion_from_qpos
        from skills.robots import get_robot

        robot = get_robot("humanoid")
        T, J = 12, len(robot.joint_names)
        m = motion_from_qpos(robot, 25.0, np.tile([0, 0, 1.0], (T, 1)),
                             np.tile([1.0, 0, 0, 0], (T, 1)), np.zeros((T, J)))
        path = tmp_path / "still.npz"
        m.save(path)
        r = studio(["import", str(path), "--format", "npz", "--robot", "humanoid",
                    "--server", server.url, "--token", secret], env)
        assert r.returncode == 0, r.stderr
        assert "12 frames at 25 fps" in r.stdout and "motion" in r.stdout
        bad = tmp_path / "bad.npz"
        bad.write_bytes(b"nope")
        r = studio(["import", str(bad), "--format", "npz", "--robot", "humanoid",
                    "--server", server.url, "--token", secret], env)
        assert r.returncode == 1 and "refused (422)" in r.stderr
        r = studio(["token", "revoke", "1"], env)
        assert r.returncode == 0 and "revoked" in r.stdout
        time.sleep(2.5)  # servers cache token lookups for 2 s (app/api/auth.py)
        with server.client(secret) as c:
            problem(c.get("jobs"), 401)
        assert studio(["token", "revoke", "999"], env).returncode == 1
    finally:
        server.stop()


def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(x) for x in text.split()]


def _running(pid: int) -> bool:
    try:
        return "Z" not in Path(f"/proc/{pid}/stat").read_text().split(") ")[-1][:1]
    except OSError:
        return False


def test_serve_starts_local_worker_and_stops_it(tmp_path: Path) -> None:
    server = start_server(tmp_path, None, workers=1)
    try:
        token_file = tmp_path / "admin-token"
        assert stat.S_IMODE(os.stat(token_file).st_mode) == 0o600
        assert (tmp_path / "studio.db").exists()
        with server.client("coach") as c:
            job = c.post("jobs", json={"kind": "test_echo", "config": {"value": 5}}).json()
        done = server.wait_job(job["id"], timeout=90)
        assert done["status"] == "succeeded" and done["worker"] == "local-0", done
        kids = _children(server.proc.pid)
        assert kids, "studio serve has no local worker process"
        log = server.log_tail()
        assert "admin token in" in log and "/api/v1" in log
    finally:
        server.stop()
    assert server.proc.returncode is not None
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and any(Path(f"/proc/{k}").exists() for k in kids):
        time.sleep(0.2)
    assert not any(Path(f"/proc/{k}").exists() and "Z" not in
                   Path(f"/proc/{k}/stat").read_text().split(") ")[-1][:1] for k in kids)
    # a local worker stops by itself when its server is killed without cleanup
    server = start_server(tmp_path, None, workers=1)
    _wait_children = time.monotonic() + 30
    while not _children(server.proc.pid) and time.monotonic() < _wait_children:
        time.sleep(0.2)
    orphans = _children(server.proc.pid)
    assert orphans
    server.proc.kill()
    server.proc.wait(10)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and any(_running(k) for k in orphans):
        time.sleep(0.2)
    assert not any(_running(k) for k in orphans), "the local worker outlived its server"
    # a second start reuses the admin token
    again = start_server(tmp_path, None)
    try:
        assert again.admin_token == server.admin_token
    finally:
        again.stop()


def test_docker_files_use_real_cli_options() -> None:
    """docker-compose.yml and the Dockerfile cannot run here; at least their commands must be
    ones the CLI accepts."""
    import json as _json

    import yaml

    from app.cli import build_parser

    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    assert {"postgres", "api", "worker"} <= set(compose["services"])
    for name in ("api", "worker"):
        cmd = compose["services"][name]["command"]
        assert cmd[0] == "studio"
        build_parser().parse_args(cmd[1:])
    assert "postgresql+psycopg://" in compose["services"]["api"]["environment"][
        "STUDIO_DATABASE_URL"]
    gpu = compose["services"]["worker"]["deploy"]["resources"]["reservations"]["devices"][0]
    assert gpu["capabilities"] == ["gpu"]
    cmd_line = next(line for line in (ROOT / "Dockerfile").read_text().splitlines()
                    if line.startswith("CMD "))
    cmd = _json.loads(cmd_line[4:])
    build_parser().parse_args(cmd[1:])
