"""A real studio for viewer tests: SQLite database (Alembic migrations), blob store, viewer.

Until the spine's shared fixtures cover the viewer, this builds the same pieces the server uses
(app.settings.Settings, app.db.Database, storage.migrate.upgrade) in a temporary data dir.
"""

from __future__ import annotations

import socket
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
    url: str

    @property
    def studio(self) -> Any:
        return self.server.studio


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
    from app.settings import Settings, get_settings
    from app.viewer.app import start_viewer
    from storage.migrate import upgrade

    data_dir = tmp_path / "studio-data"
    data_dir.mkdir()
    monkeypatch.setenv("STUDIO_DATA_DIR", str(data_dir))
    monkeypatch.delenv("STUDIO_DATABASE_URL", raising=False)
    get_settings.cache_clear()
    settings = Settings()
    db = Database(settings.db_url)
    upgrade(db.engine)
    server = start_viewer("127.0.0.1", free_port(), db.session, settings)
    try:
        yield StudioEnv(settings, db, server, f"http://127.0.0.1:{server.get_port()}")
    finally:
        server.stop()
        db.dispose()
        get_settings.cache_clear()


def add_motion(env: StudioEnv, motion: Any, name: str) -> int:
    from app.services import motions as motions_service
    from storage.blobs import BlobStore

    with env.db.session() as s:
        row = motions_service.add_motion(s, BlobStore(env.settings.blob_dir), motion, name=name)
        return int(row.id)
