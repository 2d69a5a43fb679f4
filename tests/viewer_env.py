"""A real studio for viewer tests: SQLite database (Alembic migrations), blob store, the API
(uvicorn, with the /studio sign-in and relay) and the viewer behind it.

``make_env`` builds the same pieces `studio serve` does (app.main.create_app, the viser studio
on a loopback port, app.viewer.access) in this process, so tests can look at the tabs' state;
the browser reaches the studio as a user does: through ``/studio/`` and a token
(``Browser.open_studio``). ``serve_studio`` runs the real `studio serve` command.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class StudioEnv:
    settings: Any
    db: Any
    server: Any  # the viser server
    url: str  # http://127.0.0.1:<api port>/studio/
    token: str  # a coach token
    app: Any = None  # the FastAPI app (app.state.studio_access)

    @property
    def studio(self) -> Any:
        return self.server.studio

    @property
    def base(self) -> str:
        return self.url.removesuffix("/studio/")

    def make_token(self, role: str, name: str | None = None) -> tuple[int, str]:
        """(id, secret) of a new token of ``role``."""
        from app.services import tokens

        with self.db.session() as s:
            row, secret = tokens.create_token(s, role, name or f"{role} (test)")
            return int(row.id), secret


def swing_motion(frames: int = 60, fps: float = 30.0):
    """A humanoid swinging its right arm forward: a real Motion through MuJoCo kinematics."""
    from skills.kinematics import motion_from_qpos
    from skills.robots import get_robot

    robot = get_robot("humanoid")
    t = np.linspace(0.0, 1.0, frames)
    q = np.tile(robot.default_joint_pos, (frames, 1)).astype(np.float64)
    q[:, robot.joint_names.index("right_shoulder_pitch")] = -1.4 * np.sin(np.pi * t)
    q[:, robot.joint_names.index("right_elbow")] = 0.3
    root_pos = np.tile([0.0, 0.0, robot.default_root_height], (frames, 1))
    root_quat = np.tile([1.0, 0.0, 0.0, 0.0], (frames, 1))
    return motion_from_qpos(robot, fps, root_pos, root_quat, q, meta={"source": "test swing"})


def make_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[StudioEnv]:
    from app.db import Database
    from app.main import create_app
    from app.settings import Settings, get_settings
    from app.viewer.app import start_viewer
    from storage.migrate import upgrade

    data_dir = tmp_path / "studio-data"
    data_dir.mkdir()
    monkeypatch.setenv("STUDIO_DATA_DIR", str(data_dir))
    monkeypatch.delenv("STUDIO_DATABASE_URL", raising=False)
    monkeypatch.setenv("STUDIO_VIEWER_SHADOWS", "0")  # software WebGL: shadows cost seconds
    get_settings.cache_clear()
    settings = Settings()
    db = Database(settings.db_url)
    upgrade(db.engine)
    app = create_app(settings, migrate=False)
    api, port = start_api(app)
    server = start_viewer("127.0.0.1", free_port(), db.session, settings,
                          app.state.studio_access)
    try:
        env = StudioEnv(settings, db, server, f"http://127.0.0.1:{port}/studio/", "", app)
        env.token = env.make_token("coach", "coach (viewer tests)")[1]
        yield env
    finally:
        server.stop()
        stop_api(api)
        db.dispose()
        get_settings.cache_clear()


def start_api(app: Any) -> tuple[Any, int]:
    """uvicorn serving ``app`` on a free loopback port, in a thread of this process."""
    import threading
    import time

    import uvicorn

    port = free_port()
    config = uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning",
                            ws_per_message_deflate=False, lifespan="on")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, name="test-api", daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        assert thread.is_alive() and time.monotonic() < deadline, "the API did not start"
        time.sleep(0.05)
    server.thread = thread  # type: ignore[attr-defined]
    return server, port


def stop_api(server: Any) -> None:
    server.should_exit = True
    server.thread.join(15)


def add_motion(env: StudioEnv, motion: Any, name: str) -> int:
    from app.services import motions as motions_service
    from storage.blobs import BlobStore

    with env.db.session() as s:
        row = motions_service.add_motion(s, BlobStore(env.settings.blob_dir), motion, name=name)
        return int(row.id)


# --- a real `studio serve` with its viewer, API and local worker ------------------------------


@dataclass
class ServedStudio:
    api: str  # http://127.0.0.1:<port>/api/v1
    viewer: str  # http://127.0.0.1:<port>/studio/ (sign in with admin_token)
    data_dir: Path
    admin_token: str
    proc: Any
    log_path: Path
    viser_port: int = 0  # the viser server's loopback port (browsers go through /studio)

    @property
    def base(self) -> str:
        return self.api.removesuffix("/api/v1")

    def client(self, timeout: float = 60.0):
        import httpx

        return httpx.Client(base_url=self.api + "/", timeout=timeout,
                            headers={"Authorization": f"Bearer {self.admin_token}"})

    def log_tail(self, n: int = 4000) -> str:
        return self.log_path.read_text(errors="replace")[-n:]

    def stop(self) -> None:
        import signal
        import subprocess

        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


def serve_studio(data_dir: Path, workers: int = 1, timeout: float = 120.0,
                 env: dict[str, str] | None = None) -> ServedStudio:
    """Start `studio serve` (API + viewer + local workers) on free ports; wait until both answer."""
    import subprocess
    import sys
    import time

    import httpx

    from tests.helpers import ROOT, base_env

    data_dir.mkdir(parents=True, exist_ok=True)
    port, vport = free_port(), free_port()
    full_env = base_env({"STUDIO_DATA_DIR": str(data_dir), "STUDIO_VIEWER_PORT": str(vport),
                         "STUDIO_LEASE_S": "20", "STUDIO_VIEWER_SHADOWS": "0",
                         **(env or {})})
    full_env.pop("STUDIO_DATABASE_URL", None)
    log_path = data_dir / "serve.log"
    with open(log_path, "ab") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--port", str(port), "--workers",
             str(workers), "--log-level", "warning"],
            env=full_env, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    served = ServedStudio(f"http://127.0.0.1:{port}/api/v1",
                          f"http://127.0.0.1:{port}/studio/", data_dir, "", proc, log_path,
                          vport)
    deadline = time.monotonic() + timeout
    while True:
        if proc.poll() is not None:
            raise RuntimeError(f"studio serve exited with {proc.returncode}:\n"
                               f"{served.log_tail()}")
        try:
            ok = httpx.get(served.api + "/health", timeout=2).status_code == 200
            ok = ok and (data_dir / "admin-token").exists() and studio_running(
                served.viewer, (data_dir / "admin-token").read_text().strip())
        except httpx.HTTPError:
            ok = False
        if ok:
            break
        if time.monotonic() > deadline:
            served.stop()
            raise RuntimeError(f"studio serve did not come up:\n{served.log_tail()}")
        time.sleep(0.3)
    served.admin_token = (data_dir / "admin-token").read_text().strip()
    return served


def sign_in(studio_url: str, token: str) -> str:
    """POST the sign-in form as a browser does; the session cookie's value."""
    import httpx

    r = httpx.post(studio_url + "signin", data={"token": token}, timeout=10)
    assert r.status_code == 303, r.text
    return r.cookies["studio_session"]


def studio_running(studio_url: str, token: str) -> bool:
    """Whether a signed-in browser gets the 3D studio (viser's page), not the sign-in form."""
    import httpx

    try:
        sid = sign_in(studio_url, token)
    except AssertionError:
        return False
    r = httpx.get(studio_url, cookies={"studio_session": sid}, timeout=10)
    return r.status_code == 200 and "Sign in" not in r.text[:4000]


def install_examples(served: ServedStudio) -> list[dict[str, Any]]:
    """The bundled example library, stored into the served studio's database."""
    from app.db import Database
    from app.services.examples import install_examples as install
    from storage.blobs import BlobStore

    db = Database(f"sqlite:///{(served.data_dir / 'studio.db').resolve()}")
    try:
        with db.session() as s:
            return install(s, BlobStore(served.data_dir / "blobs"))
    finally:
        db.dispose()


# --- shared fixtures and helpers of the viewer tests --------------------------------------------


@pytest.fixture
def env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[StudioEnv]:
    """An in-process studio (viewer and service layer) on a fresh SQLite database."""
    yield from make_env(tmp_path, monkeypatch)


@pytest.fixture
def served(tmp_path: Path) -> Iterator[ServedStudio]:
    """A real ``studio serve`` with one worker."""
    s = serve_studio(tmp_path / "studio-data", workers=1)
    yield s
    s.stop()


def only_view(env: StudioEnv) -> Any:
    """The viewer of the one browser tab connected to ``env``."""
    from tests.browser import wait_until

    views = wait_until(lambda: list(env.studio.views.values()), 20, "the tab to connect")
    return views[-1]


def rest(served: ServedStudio, path: str) -> Any:
    """GET ``path`` on the served studio's API; it must answer 200."""
    with served.client() as c:
        r = c.get(path)
        assert r.status_code == 200, r.text
        return r.json()


def wait_job(served: ServedStudio, job_id: int, timeout_s: float) -> dict[str, Any]:
    """Poll a job over REST until it finishes; it must succeed."""
    import time

    deadline = time.monotonic() + timeout_s
    while True:
        job = rest(served, f"jobs/{job_id}")
        if job["status"] in ("succeeded", "failed", "cancelled"):
            assert job["status"] == "succeeded", job.get("error") or served.log_tail()
            return job
        assert time.monotonic() < deadline, f"job {job_id} still {job['status']}"
        time.sleep(0.5)


def wait_option(tab: Any, label: str, option: str, timeout_s: float = 20.0) -> None:
    """Wait until the dropdown ``label`` of a RawTab offers ``option``."""
    deadline = time.monotonic() + timeout_s
    while option not in tab.control(label)["props"].get("options", ()):
        assert time.monotonic() < deadline, tab.control(label)
        time.sleep(0.1)


def replay_tab(env: StudioEnv, job_id: int) -> Any:
    """A signed-in RawTab on the studio, its Replay panel on the succeeded job ``job_id``
    (the caller closes it)."""
    from tests.studio_ws import RawTab

    env.studio.refresh()
    tab = RawTab(env.base.replace("http://", "ws://") + "/studio", sign_in(env.url, env.token),
                 env.base)
    tab.show()
    wait_option(tab, "Training job", f"#{job_id} succeeded")
    tab.set_value("Training job", f"#{job_id} succeeded")
    return tab
