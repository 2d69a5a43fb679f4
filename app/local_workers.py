"""The local workers of `studio serve`: started with the server, restarted when one dies.

A local worker can die of things outside its own control (the OOM killer, a crash in a native
library, a stray ``kill``); the server it belongs to then keeps queueing jobs that nobody runs.
So each worker process is watched and started again, with a log line saying why. Restarts are
bounded (``max_restarts`` per ``window_s``): a worker that cannot stay up (a refused token, a
broken install) is given up on with an error line instead of being restarted in a tight loop.
A worker that exits cleanly (code 0: it was asked to stop, e.g. by the Ctrl-C that also stops
the server) is not restarted.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import threading
import time
from collections import deque

log = logging.getLogger("studio")
POLL_S = 0.5


class LocalWorkers:
    """``count`` `studio worker` processes against ``server_url``, supervised by a thread."""

    def __init__(self, count: int, server_url: str, token: str, max_restarts: int = 10,
                 window_s: float = 600.0, token_env: str = "STUDIO_TOKEN") -> None:
        self.count, self.server_url, self.token = count, server_url, token
        self.max_restarts, self.window_s, self.token_env = max_restarts, window_s, token_env
        self.procs: list[subprocess.Popen | None] = [None] * count
        self.restarts: deque[float] = deque()
        self._stopping = threading.Event()
        self._lock = threading.Lock()

    def _spawn(self, i: int) -> subprocess.Popen:
        env = {**os.environ, self.token_env: self.token}
        return subprocess.Popen(
            [sys.executable, "-m", "app.cli", "worker", "--server", self.server_url,
             "--name", f"local-{i}", "--parent-pid", str(os.getpid())], env=env)

    def start(self) -> None:
        with self._lock:
            if self._stopping.is_set():  # the server stopped before it was ready
                return
            for i in range(self.count):
                self.procs[i] = self._spawn(i)
        threading.Thread(target=self._watch, name="local-workers", daemon=True).start()

    def _may_restart(self) -> bool:
        now = time.monotonic()
        while self.restarts and now - self.restarts[0] > self.window_s:
            self.restarts.popleft()
        if len(self.restarts) >= self.max_restarts:
            return False
        self.restarts.append(now)
        return True

    def _watch(self) -> None:
        while not self._stopping.wait(POLL_S):
            with self._lock:
                if self._stopping.is_set():
                    return
                for i, proc in enumerate(self.procs):
                    if proc is None or proc.poll() is None:
                        continue
                    if proc.returncode == 0:
                        log.info("local worker local-%s (pid %s) stopped; not restarted", i,
                                 proc.pid)
                        self.procs[i] = None
                        continue
                    if not self._may_restart():
                        log.error("local worker local-%s (pid %s) exited with code %s; not "
                                  "restarted: %s restarts in the last %.0f s "
                                  "(STUDIO_WORKER_RESTARTS)", i, proc.pid, proc.returncode,
                                  self.max_restarts, self.window_s)
                        self.procs[i] = None
                        continue
                    self.procs[i] = self._spawn(i)
                    log.warning("local worker local-%s (pid %s) exited with code %s; "
                                "restarted as pid %s", i, proc.pid, proc.returncode,
                                self.procs[i].pid)

    def pids(self) -> list[int]:
        with self._lock:
            return [p.pid for p in self.procs if p is not None]

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop supervising, then SIGTERM every worker (SIGKILL after ``timeout_s``)."""
        with self._lock:
            self._stopping.set()
            procs = [p for p in self.procs if p is not None]
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                p.kill()
