"""One browser tab: its own GUI, scene and view state (motion, frame, marks, goal, selection).

The tab owns a robot in its own scene (``client.scene``), so two tabs can scrub different
motions at once. Everything it stores goes through the service layer (``app.viewer.data`` and
``app/services``); everything it shows is refreshed from the studio's snapshot.

A tab acts with the identity of the token it signed in with (``principal``): every action that
writes asks ``authorize()`` first, which refuses a viewer token (read-only) and a session that
ended, and returns the token id recorded on what the action creates (a job's ``created_by``),
as the REST API records it. For a viewer the write controls are also disabled, but the check
in ``authorize()`` is what holds: a client that sends a click anyway is refused.
"""

from __future__ import annotations

import functools
import logging
import operator
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from app.errors import ApiError, Forbidden, Unauthorized
from app.viewer import data
from app.viewer.scene import MotionPlayer, RobotScene

log = logging.getLogger(__name__)

VIDEO_WIDTH = 320
# (panel attribute, control attribute or dotted path) of every control that writes; disabled
# for a viewer
WRITE_CONTROLS = (
    ("demos", "upload"), ("demos", "reconstruct"),
    ("library", "create"), ("library", "save"), ("library", "rename"), ("library", "delete"),
    ("train", "launch"), ("train", "cancel"),
    ("replay", "run"), ("replay", "evaluate"),
    ("scrub", "mend.trim"), ("scrub", "mend.smooth"), ("scrub", "mend.planted"),
    ("scrub", "mend.airborne"), ("scrub", "mend.resolve"), ("scrub", "mend.retime"),
)


def error_text(exc: BaseException) -> tuple[str, str]:
    """(title, body) of a notification for an exception, with the server's own message."""
    if isinstance(exc, ApiError):
        return exc.title, exc.detail
    if isinstance(exc, ValueError | KeyError | LookupError):
        return "Refused", str(exc).strip("'\"")
    return "Error", f"{type(exc).__name__}: {exc}"


class ClientView:
    """The studio as one tab sees it."""

    def __init__(self, studio: Any, client: viser.ClientHandle, principal: Any,
                 session_id: str = "") -> None:
        from app.viewer.panels import (
            DemosPanel,
            GoalPanel,
            LibraryPanel,
            MarkPanel,
            ReplayPanel,
            ScrubPanel,
            TrainPanel,
        )

        self.studio = studio
        self.client = client
        self.client_id = client.client_id
        self.principal = principal  # app.api.auth.Principal of the signed-in token
        self.session_id = session_id
        self.lock = threading.RLock()
        self.closed = threading.Event()
        # view state
        self.motion = None
        self.motion_id: int | None = None
        self.motion_label = ""
        self.assets = None
        self.player: MotionPlayer | None = None
        self.robot: RobotScene | None = None
        self.demo: dict[str, Any] | None = None
        self.frames = None  # FrameStore of the demo's video
        self.track = None  # KeypointTrack of the demo
        self.frame = 0
        self.playing = False
        self.speed = 1.0
        self.skill_id: int | None = None  # the library skill being edited, if any
        self.editing_visible = True  # False while a rollout is replayed

        scene = client.scene
        scene.add_grid("/floor", width=8.0, height=8.0, cell_size=0.5, plane="xy")
        scene.set_up_direction("+z")
        client.camera.position = (3.2, -3.2, 2.0)
        client.camera.look_at = (0.0, 0.0, 0.9)

        gui = client.gui
        read_only = " (read-only)" if self.read_only else ""
        self.who = gui.add_markdown(f"**Signed in:** {principal.name} · {principal.role}"
                                    f"{read_only}")
        self.sign_out = gui.add_button("Sign out", color="gray")
        self.sign_out.on_click(self.guard(self._sign_out))
        self.status = gui.add_markdown("**Motion:** none loaded")
        tabs = gui.add_tab_group()
        self.tabs = tabs
        with tabs.add_tab("Demos"):
            self.demos = DemosPanel(self)
        with tabs.add_tab("Scrub"):
            self.scrub = ScrubPanel(self)
        with tabs.add_tab("Mark"):
            self.mark = MarkPanel(self)
        with tabs.add_tab("Goal"):
            self.goal = GoalPanel(self)
        with tabs.add_tab("Library"):
            self.library = LibraryPanel(self)
        with tabs.add_tab("Train"):
            self.train = TrainPanel(self)
        with tabs.add_tab("Replay"):
            self.replay = ReplayPanel(self)
        self.panels = [self.demos, self.scrub, self.mark, self.goal, self.library, self.train,
                       self.replay]
        if self.read_only:
            for handle in self.write_controls():
                handle.disabled = True
        self._player_thread = threading.Thread(target=self._play_loop, daemon=True,
                                               name=f"viewer-play-{self.client_id}")
        self._player_thread.start()

    # --- identity ----------------------------------------------------------------------------

    @property
    def read_only(self) -> bool:
        return self.principal.role not in ("coach", "admin")

    def write_controls(self) -> list[Any]:
        """Every control of this tab that writes (the sweep and throw sections included)."""
        out = [operator.attrgetter(attr)(getattr(self, panel)) for panel, attr in WRITE_CONTROLS]
        out += [self.replay.sweep.run, self.replay.throws.throw]
        return out

    def authorize(self, action: str) -> int:
        """The token id to record on ``action``; refuses a viewer and an ended session."""
        access = getattr(self.studio, "access", None)
        if access is not None and access.session(self.session_id) is None:
            raise Unauthorized("your studio session has ended (signed out, or the token was "
                               "revoked): reload the page and sign in again")
        p = self.principal
        if self.read_only:
            log.info("studio: refused %s to token %d (%s, %s)", action, p.token_id, p.name,
                     p.role)
            raise Forbidden(f"a {p.role} token is read-only: {action} needs a coach or admin "
                            "token")
        log.info("studio: %s by token %d (%s, %s)", action, p.token_id, p.name, p.role)
        return int(p.token_id)

    def _sign_out(self, _e: Any) -> None:
        access = getattr(self.studio, "access", None)
        if access is not None:
            access.sign_out(self.session_id)
        self.notify("Signed out", "reload the page to sign in again")

    # --- errors ------------------------------------------------------------------------------

    def notify(self, title: str, body: str, color: str | None = None) -> None:
        self.client.add_notification(title, body, auto_close_seconds=8.0, color=color)

    def notify_error(self, exc: BaseException) -> None:
        title, body = error_text(exc)
        if not isinstance(exc, ApiError | ValueError | LookupError):
            log.exception("viewer action failed", exc_info=exc)
        self.client.add_notification(title, body, auto_close_seconds=15.0, color="red")

    def guard(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        """Wrap a GUI callback: errors become notifications carrying the server's message."""

        @functools.wraps(fn)
        def wrapped(*args: Any, **kwargs: Any) -> Any:
            try:
                return fn(*args, **kwargs)
            except Exception as exc:
                self.notify_error(exc)
                return None

        return wrapped

    # --- motion and frames -------------------------------------------------------------------

    def load_motion(self, motion_id: int, label: str = "",
                    demo: dict[str, Any] | None = None) -> None:
        """Show a stored motion (and, for a video demo, its frames and skeleton) in this tab."""
        with self.studio.session() as s:
            motion = data.load_motion(s, motion_id)
        assets = self.studio.robot(motion.robot)
        player = MotionPlayer.from_motion(assets.model, motion)
        with self.lock:
            if self.robot is not None and self.assets is not assets:
                self.robot.remove()
                self.robot = None
            if self.robot is None:
                self.robot = RobotScene(self.client.scene, self.client.atomic, assets.model,
                                        name="/robot", geoms=assets.geoms)
            self.assets = assets
            self.motion, self.motion_id, self.player = motion, motion_id, player
            self.motion_label = label or f"motion {motion_id}"
            self.demo = demo
            self.frames = data.frame_store(self.studio.settings, demo) if demo else None
            self.track = None
            if demo is not None:
                with self.studio.session() as s:
                    self.track = data.demo_track(s, self.studio.settings, demo)
            self.frame = 0
        self.replay.hide()
        self.show_editing(True)
        self.frame_camera(motion.root_pos)
        self.status.content = (f"**Motion:** {self.motion_label} · robot `{motion.robot}` · "
                               f"{motion.num_frames} frames at {motion.fps:g} fps")
        for panel in self.panels:
            hook = getattr(panel, "on_motion", None)
            if hook is not None:
                hook()
        self.set_frame(0)

    def frame_camera(self, root_pos: Any) -> None:
        """Point the camera at the middle of a motion's root travel, from the front-right."""
        centre = np.asarray(root_pos, dtype=np.float64).reshape(-1, 3).mean(axis=0)
        look = np.array([centre[0], centre[1], 0.8])
        self.client.camera.look_at = tuple(look)
        self.client.camera.position = tuple(look + np.array([2.6, -2.6, 1.0]))

    def show_editing(self, visible: bool) -> None:
        """Show or hide what the Scrub/Mark/Goal panels draw (hidden while replaying)."""
        self.editing_visible = visible
        if self.robot is not None:
            self.robot.visible = visible
        for panel in (self.scrub, self.mark, self.goal):
            hook = getattr(panel, "set_visible", None)
            if hook is not None:
                hook(visible)

    def set_frame(self, t: int) -> None:
        if self.motion is None or self.player is None or self.robot is None:
            return
        with self.lock:  # the play thread and GUI callbacks both move the frame
            t = int(np.clip(t, 0, self.motion.num_frames - 1))
            self.frame = t
            self.player.show(self.robot, t)
            for panel in self.panels:
                hook = getattr(panel, "on_frame", None)
                if hook is not None:
                    hook(t)

    def video_frame(self, t: int) -> np.ndarray | None:
        """The demo's video frame at motion frame t (same time), as an RGB array."""
        if self.frames is None or self.motion is None or self.demo is None:
            return None
        import cv2

        vfps = float(self.demo.get("fps") or self.motion.fps)
        idx = int(round(self._source_s(t) * vfps))
        idx = int(np.clip(idx, 0, self.frames.frame_count - 1))
        jpeg = self.frames.jpeg(idx, width=VIDEO_WIDTH)
        bgr = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        return bgr[:, :, ::-1].copy()

    def track_frame(self, t: int) -> int | None:
        if self.track is None or self.motion is None:
            return None
        idx = int(round(self._source_s(t) * self.track.fps))
        return int(np.clip(idx, 0, self.track.num_frames - 1))

    def _source_s(self, t: int) -> float:
        """The time in the reconstruction (its video and keypoint track) that motion frame t
        shows: a mended motion's meta names the track frame it starts at after trims, and a
        retimed one the track frame of every frame."""
        from skills.mend import track_first_frame, track_frames

        fps = float(self.track.fps) if self.track is not None else float(self.motion.fps)
        if "track_frames" in self.motion.meta:  # retimed
            return float(track_frames(self.motion)[t]) / fps
        first = track_first_frame(self.motion)
        return t / self.motion.fps + (first / fps if first else 0.0)

    # --- playback ----------------------------------------------------------------------------

    def _play_loop(self) -> None:
        next_t = time.monotonic()
        while not self.closed.is_set():
            motion = self.motion
            if not self.playing or motion is None:
                time.sleep(0.05)
                next_t = time.monotonic()
                continue
            period = 1.0 / (motion.fps * max(self.speed, 1e-3))
            next_t += period
            try:
                with self.lock:
                    nxt = self.frame + 1
                    if nxt >= motion.num_frames:
                        nxt = 0
                    self.set_frame(nxt)
            except Exception:
                log.exception("playback failed")
                self.playing = False
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                next_t = time.monotonic()

    # --- studio pushes -----------------------------------------------------------------------

    def on_snapshot(self, snap: Any) -> None:
        for panel in self.panels:
            hook = getattr(panel, "on_snapshot", None)
            if hook is not None:
                hook(snap)

    def on_tick(self) -> None:
        for panel in self.panels:
            hook = getattr(panel, "on_tick", None)
            if hook is not None:
                hook()

    def close(self) -> None:
        self.closed.set()
        self.playing = False
        self.demos.receiver.close()
