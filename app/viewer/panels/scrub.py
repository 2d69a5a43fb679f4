"""Scrub: timeline, play/pause, frame step and speed; video frame, skeleton and robot in step.

A motion with a contact channel (``contact[:, 0]``: the hands touch the object) shows it as a
strip under the timeline, with the current frame marked; the reference object itself is drawn
by the Mark panel's Object folder, which follows the same frame. The Mend folder
(app/viewer/panels/mend.py) edits the open motion into a new one.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from app.viewer.objects import contact_flags, strip_html
from app.viewer.panels.mend import MendSection
from app.viewer.plausibility import fails_at, plausibility_of, verdict_text

CONF_LOW = (230, 60, 50)  # keypoints the pose model was unsure of are red ...
CONF_HIGH = (40, 200, 80)  # ... sure ones green
SKELETON_OFFSET = np.array([0.0, 1.2, 0.0])  # the human skeleton stands beside the robot


def _pose_connections() -> list[tuple[int, int]]:
    """BlazePose's skeleton edges, from MediaPipe itself."""
    import mediapipe as mp

    return sorted((int(a), int(b)) for a, b in mp.solutions.pose.POSE_CONNECTIONS)


def confidence_colors(conf: np.ndarray) -> np.ndarray:
    """[K] confidence in 0..1 -> [K, 3] uint8 colours from red (0) to green (1)."""
    c = np.clip(np.asarray(conf, dtype=np.float64), 0.0, 1.0)[:, None]
    return (np.asarray(CONF_LOW) * (1 - c) + np.asarray(CONF_HIGH) * c).astype(np.uint8)


class ScrubPanel:
    def __init__(self, view: Any) -> None:
        self.view = view
        gui = view.client.gui
        g = view.guard
        self._syncing = False
        self.timeline = gui.add_slider("Frame", min=0, max=1, step=1, initial_value=0,
                                       disabled=True)
        self.timeline.on_update(g(self._timeline))
        self.strip = gui.add_html("", visible=False)
        self.flags: np.ndarray | None = None
        self._strip_label = "Contact"
        buttons = gui.add_button_group("Playback", options=("Play", "Pause", "Step -1",
                                                            "Step +1"))
        buttons.on_click(g(self._button))
        self.speed = gui.add_slider("Speed", min=0.1, max=2.0, step=0.1, initial_value=1.0)
        self.speed.on_update(g(lambda _e: setattr(view, "speed", float(self.speed.value))))
        self.info = gui.add_markdown("Load a demo or a skill to scrub its motion.")
        self.plausibility = gui.add_markdown("")
        self._check: dict[str, Any] | None = None
        self.image = gui.add_image(np.zeros((16, 16, 3), np.uint8), label="Video frame",
                                   format="jpeg", visible=False)
        self._edges: list[tuple[int, int]] | None = None
        self._skeleton = None
        self._joints = None
        self.mend = MendSection(view)  # trim, smooth, mark feet, re-solve: a new motion

    def set_visible(self, visible: bool) -> None:
        for handle in (self._skeleton, self._joints):
            if handle is not None:
                handle.visible = visible

    def _timeline(self, _event: Any) -> None:
        if not self._syncing:
            self.view.set_frame(int(self.timeline.value))

    def _button(self, event: Any) -> None:
        v = self.view
        value = event.target.value
        if value == "Play":
            v.playing = v.motion is not None
        elif value == "Pause":
            v.playing = False
        elif value == "Step -1":
            v.playing = False
            v.set_frame(v.frame - 1)
        elif value == "Step +1":
            v.playing = False
            v.set_frame(v.frame + 1)

    def on_motion(self) -> None:
        v = self.view
        self._syncing = True
        try:
            self.timeline.max = max(1, v.motion.num_frames - 1)
            self.timeline.value = 0
            self.timeline.disabled = False
        finally:
            self._syncing = False
        self.image.visible = v.frames is not None
        self.flags = contact_flags(v.motion)
        names = (v.motion.meta or {}).get("contact_channels")
        named = isinstance(names, list) and names and isinstance(names[0], str)
        self._strip_label = f"Contact ({names[0]})" if named else "Contact"
        self.strip.visible = self.flags is not None
        self._check = plausibility_of(v.motion.meta)
        self.plausibility.content = verdict_text(self._check)
        for handle in (self._skeleton, self._joints):
            if handle is not None:
                handle.remove()
        self._skeleton = self._joints = None
        self.mend.on_motion()

    def on_frame(self, t: int) -> None:
        v = self.view
        self._syncing = True
        try:
            self.timeline.value = t
        finally:
            self._syncing = False
        text = f"Frame **{t}** / {v.motion.num_frames - 1} · t = {t / v.motion.fps:.2f} s"
        k = v.track_frame(t)
        if k is not None:
            conf = v.track.confidence[k]
            detected = bool(v.track.detected[k])
            text += (f" · tracking: {'person found' if detected else 'no person'}, "
                     f"mean confidence {float(np.mean(conf)):.2f}")
            self._draw_skeleton(k)
        if fails_at(self._check, t):
            text += " · **this frame fails the floating-base check**"
        self.info.content = text
        if self.flags is not None:
            self.strip.content = strip_html(self.flags, frame=t, label=self._strip_label)
        img = v.video_frame(t)
        if img is not None:
            self.image.image = img
        self.mend.on_frame(t)

    def _draw_skeleton(self, k: int) -> None:
        v = self.view
        if self._edges is None:
            self._edges = _pose_connections()
        pos = np.asarray(v.track.positions[k], dtype=np.float64) + SKELETON_OFFSET
        if not np.all(np.isfinite(pos)):
            pos = np.nan_to_num(pos)
        colors = confidence_colors(v.track.confidence[k])
        edges = [(a, b) for a, b in self._edges if a < len(pos) and b < len(pos)]
        seg = np.stack([pos[[a, b]] for a, b in edges]).astype(np.float32)
        seg_col = np.stack([colors[[a, b]] for a, b in edges])
        scene = v.client.scene
        with v.client.atomic():
            if self._skeleton is None:
                self._skeleton = scene.add_line_segments("/skeleton/bones", seg, seg_col,
                                                         thickness=0.015)
                self._joints = scene.add_point_cloud("/skeleton/joints", pos.astype(np.float32),
                                                     colors, point_size=0.04,
                                                     point_shape="circle")
                self.set_visible(v.editing_visible)
            else:
                self._skeleton.points = seg
                self._skeleton.colors = seg_col
                self._joints.points = pos.astype(np.float32)
                self._joints.colors = colors

