"""The coach's studio: a viser server whose panels drive the same service layer as the REST API.

``start_viewer`` returns a running ``viser.ViserServer`` on a loopback port that admits only
connections relayed by the API's ``/studio`` websocket for a signed-in session
(app/viewer/gate.py, app/api/studio.py). Each browser tab gets its own
``ClientView`` (its own GUI, scene and view state, built in ``on_client_connect``); a poller
thread reads the service layer twice a second and pushes changes made elsewhere (REST calls,
the worker) into every open tab. Long work is never done on viser's event loop: training,
reconstruction and evaluation are jobs, and viser runs GUI callbacks in its thread pool.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import logging
import os
import threading
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass, field
from typing import Any

import mujoco
import viser
from sqlalchemy.orm import Session

from app.viewer import data
from app.viewer.scene import GeomMesh, visual_geoms

log = logging.getLogger(__name__)

POLL_S = 0.5
SessionFactory = Callable[[], AbstractContextManager[Session] | Session]


@dataclass
class RobotAssets:
    """A robot, its compiled model and its visual meshes: built once, shared by every tab."""

    robot: Any
    model: mujoco.MjModel
    geoms: list[GeomMesh]


@dataclass
class Snapshot:
    """What every tab lists: read from the service layer by the poller."""

    demos: list[dict[str, Any]] = field(default_factory=list)
    motions: list[dict[str, Any]] = field(default_factory=list)
    skills: list[dict[str, Any]] = field(default_factory=list)
    jobs: list[dict[str, Any]] = field(default_factory=list)
    checkpoints: dict[int, list[dict[str, Any]]] = field(default_factory=dict)
    rollouts: dict[int, list[dict[str, Any]]] = field(default_factory=dict)  # by checkpoint
    digest: str = ""


class Studio:
    """Shared by all tabs: the database sessions, the settings, robots and the latest snapshot."""

    def __init__(self, server: viser.ViserServer, session_factory: SessionFactory,
                 settings: Any, access: Any = None) -> None:
        self.server = server
        self.access = access  # app.viewer.access.StudioAccess: sessions of the tabs
        self._factory = session_factory
        self.settings = settings
        self._robots: dict[str, RobotAssets] = {}
        self._robots_lock = threading.Lock()
        self.snapshot = Snapshot()
        self.views: dict[int, Any] = {}
        self._views_lock = threading.Lock()
        self._stop = threading.Event()
        self._poller: threading.Thread | None = None
        self._kinds: dict[str, Any] | None = None
        self._refresh_lock = threading.Lock()

    # --- database ----------------------------------------------------------------------------

    @contextmanager
    def session(self) -> Iterator[Session]:
        """A unit of work: committed on success, rolled back on error."""
        made = self._factory()
        if isinstance(made, Session):
            with made as s:
                try:
                    yield s
                    s.commit()
                except BaseException:
                    s.rollback()
                    raise
        else:
            with made as s:
                yield s

    # --- job kinds ---------------------------------------------------------------------------

    def kinds(self) -> dict[str, Any]:
        """The server's job kinds (app.jobkinds discovery), read once."""
        if self._kinds is None:
            from app.jobkinds import discover

            self._kinds = discover(getattr(self.settings, "extra_modules", []))
        return self._kinds

    @property
    def max_attempts(self) -> int:
        return int(getattr(self.settings, "max_attempts", 3))

    # --- robots ------------------------------------------------------------------------------

    def robot(self, name: str) -> RobotAssets:
        with self._robots_lock:
            assets = self._robots.get(name)
            if assets is None:
                from skills.kinematics import robot_model
                from skills.robots import get_robot

                robot = get_robot(name)
                model = robot_model(robot)
                assets = RobotAssets(robot, model, visual_geoms(model))
                self._robots[name] = assets
            return assets

    # --- snapshot and the poller -------------------------------------------------------------

    def read_snapshot(self) -> Snapshot:
        with self.session() as s:
            snap = Snapshot(demos=data.list_demos(s), motions=data.list_motions(s),
                            skills=data.list_skills(s),
                            jobs=data.list_jobs(s))
            for job in snap.jobs:
                if job["kind"] == "train":
                    snap.checkpoints[job["id"]] = data.list_checkpoints(s, job["id"])
            snap.rollouts = data.stored_rollouts(s, list(snap.checkpoints))
        raw = json.dumps([snap.demos, snap.motions, snap.skills, snap.jobs,
                          sorted(snap.checkpoints.items()), sorted(snap.rollouts.items())],
                         default=str, sort_keys=True)
        snap.digest = hashlib.sha1(raw.encode()).hexdigest()
        return snap

    def refresh(self) -> None:
        """Read the service layer now and push changes to every tab (also after own edits)."""
        with self._refresh_lock:
            self._refresh()

    def _refresh(self) -> None:
        snap = self.read_snapshot()
        changed = snap.digest != self.snapshot.digest
        self.snapshot = snap
        if not changed:
            return
        with self._views_lock:
            views = list(self.views.values())
        for view in views:
            try:
                view.on_snapshot(snap)
            except Exception:  # one broken tab must not stop the others
                log.exception("refreshing client %s failed", getattr(view, "client_id", "?"))

    def _poll(self) -> None:
        while not self._stop.wait(POLL_S):
            try:
                self.refresh()
            except Exception:
                log.exception("viewer poll failed")
            with self._views_lock:
                views = list(self.views.values())
            for view in views:
                try:
                    view.on_tick()
                except Exception:
                    log.exception("viewer tick failed")

    def start(self) -> None:
        try:
            self.snapshot = self.read_snapshot()
        except Exception:
            log.exception("first viewer snapshot failed")
        self._poller = threading.Thread(target=self._poll, name="viewer-poller", daemon=True)
        self._poller.start()

    def stop(self) -> None:
        self._stop.set()
        with self._views_lock:
            views = list(self.views.values())
        for view in views:
            view.close()


def shadows_enabled() -> bool:
    """Shadows cost a lot in software WebGL (headless browsers, GPU-less laptops):
    STUDIO_VIEWER_SHADOWS=0 turns them off."""
    return os.environ.get("STUDIO_VIEWER_SHADOWS", "1") != "0"


def start_viewer(host: str, port: int, session_factory: SessionFactory,
                 settings: Any, access: Any) -> viser.ViserServer:
    """Start the studio on host:port (a loopback address: browsers reach it through the API's
    relay); ``session_factory()`` gives a Session or a context manager yielding one (e.g.
    ``Database.session``); ``access`` is the API's ``StudioAccess``, whose sessions the gate
    admits. ``server.studio.stop()`` stops the poller."""
    from app.viewer.client import ClientView
    from app.viewer.gate import Gate

    # viser prints a banner naming its own port as "HTTP", but browsers must come through the
    # API's /studio relay (a direct connection gets nothing): keep it off the console
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host=host, port=port, label="TaskNPoint Studio",
                                   verbose=False)
    gate = Gate(server, access)
    server.gui.configure_theme(control_width="large", dark_mode=False, show_logo=False,
                               show_share_button=False)
    if not shadows_enabled():
        server.scene.configure_default_lights(enabled=True, cast_shadow=False)
    studio = Studio(server, session_factory, settings, access)
    studio.gate = gate  # type: ignore[attr-defined]

    @server.on_client_connect
    def _connect(client: viser.ClientHandle) -> None:
        tab = gate.tab(client.client_id)
        if tab is None:  # refused by the gate (already closed): nothing is built
            return
        view = ClientView(studio, client, tab[1], session_id=tab[0])
        with studio._views_lock:
            studio.views[client.client_id] = view
        view.on_snapshot(studio.snapshot)

    @server.on_client_disconnect
    def _disconnect(client: viser.ClientHandle) -> None:
        with studio._views_lock:
            view = studio.views.pop(client.client_id, None)
        if view is not None:
            view.close()

    studio.start()
    server.studio = studio  # type: ignore[attr-defined]
    access.viewer_port = server.get_port()
    original_stop = server.stop

    def stop() -> None:
        access.viewer_port = None
        studio.stop()
        original_stop()

    server.stop = stop  # type: ignore[method-assign]
    return server
