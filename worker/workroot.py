"""A worker's scratch folders: one per worker process, one per job inside it.

The job folder is removed when the job ends; but a worker killed outright (SIGKILL, the OOM
killer, a power cut) removes nothing, and checkpoints and downloaded videos pile up. So each
worker process works in ``<root>/worker-<pid>-<random>/`` and holds an exclusive ``flock`` on
its ``.lock`` file for its whole life. The kernel drops that lock when the process dies, however
it dies, so at start a worker removes every folder of the root whose lock it can take: those
of dead workers only, never those of live workers sharing the root (several workers on one
machine may share it; a reused pid does not matter).
"""

from __future__ import annotations

import fcntl
import logging
import os
import re
import shutil
import tempfile
import time
from pathlib import Path
from typing import TextIO

log = logging.getLogger("studio.worker")
PROCESS_DIR = re.compile(r"^worker-\d+-")
LOCK_NAME = ".lock"
UNLOCKED_GRACE_S = 60.0  # a folder without a lock file yet may be a worker starting up


def default_root() -> Path:
    """The shared root of this user's workers (``$TMPDIR/studio-worker-<uid>``)."""
    return Path(tempfile.gettempdir()) / f"studio-worker-{os.getuid()}"


def private_root(root: Path) -> Path:
    """``root`` created owner-only (0700); refused when another user owns it."""
    root.mkdir(mode=0o700, parents=True, exist_ok=True)
    st = root.stat()
    if st.st_uid != os.getuid():
        raise ValueError(f"work folder {root} belongs to another user")
    os.chmod(root, 0o700)
    return root


def _is_stale(folder: Path) -> bool:
    try:
        fd = os.open(folder / LOCK_NAME, os.O_RDWR)
    except FileNotFoundError:
        try:
            return time.time() - folder.stat().st_mtime > UNLOCKED_GRACE_S
        except FileNotFoundError:
            return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False  # a live worker holds it
    finally:
        os.close(fd)  # closing releases the lock taken just now
    return True


def sweep(root: Path) -> list[Path]:
    """Remove the folders of dead workers under ``root``; returns what was removed."""
    removed = []
    for folder in sorted(root.iterdir()):
        if folder.is_dir() and not folder.is_symlink() and PROCESS_DIR.match(folder.name) \
                and _is_stale(folder):
            shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder)
    return removed


class WorkRoot:
    """This process's folder under ``root``, locked for as long as the process lives."""

    def __init__(self, root: Path) -> None:
        self.root = private_root(Path(root))
        removed = sweep(self.root)
        if removed:
            log.warning("removed %s job folder(s) left by killed workers: %s", len(removed),
                        ", ".join(p.name for p in removed))
        self.path = Path(tempfile.mkdtemp(prefix=f"worker-{os.getpid()}-", dir=self.root))
        # locked before it gets its name: a sweeper never finds the lock file free
        self._lock: TextIO | None = open(self.path / (LOCK_NAME + ".new"), "w")
        fcntl.flock(self._lock.fileno(), fcntl.LOCK_EX)
        os.rename(self.path / (LOCK_NAME + ".new"), self.path / LOCK_NAME)

    def job_dir(self, job_id: int) -> Path:
        return Path(tempfile.mkdtemp(prefix=f"job{job_id}-", dir=self.path))

    def close(self) -> None:
        """Remove this process's folder (a clean exit)."""
        shutil.rmtree(self.path, ignore_errors=True)
        if self._lock is not None:
            self._lock.close()
            self._lock = None
