"""Mark: the contact frame, the interaction window, the interaction link and the object.

The scene shows the link's path over the window, the nominal contact point, the velocity
direction (arrow) and the link's orientation axis, all read off the motion with MuJoCo by
``skills.kinematics.link_trajectory`` and ``skills.skill.nominal_interaction``. A motion with a
contact channel gets a strip under the window slider and a suggested window around a contact
run; the Object folder (``objectfields``) says what the skill interacts with.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from app.viewer.objects import (
    contact_flags,
    contact_runs,
    default_run,
    runs_text,
    strip_html,
    suggest_window,
)
from app.viewer.panels.objectfields import ObjectFields
from app.viewer.plausibility import plausibility_of, verdict_text
from skills.goals import InteractionWindow
from skills.skill import OBJECT_LINK

PATH_COLOR = (255, 170, 0)
VEL_COLOR = (220, 40, 40)
AXIS_COLOR = (40, 90, 230)
ARROW_LEN = 0.35
SUGGEST_PAD = 5  # frames either side of the contact: the bundled examples' windows
NO_RUNS = "(no contact channel)"


class MarkPanel:
    def __init__(self, view: Any) -> None:
        self.view = view
        gui = view.client.gui
        g = view.guard
        self._syncing = False
        self.link = gui.add_dropdown("Link", options=("(load a motion)",), disabled=True)
        self.contact = gui.add_number("Contact frame", initial_value=0, min=0, step=1)
        self.set_here = gui.add_button("Set contact to current frame")
        self.window = gui.add_multi_slider("Window", min=0, max=1, step=1,
                                           initial_value=(0, 1))
        self.strip = gui.add_html("", visible=False)
        self.first = gui.add_number("Window start", initial_value=0, min=0, step=1)
        self.last = gui.add_number("Window end", initial_value=1, min=0, step=1)
        self.info = gui.add_markdown("")
        self.plausibility = gui.add_markdown("")
        self.contact_folder = gui.add_folder("Contact channel", visible=False)
        with self.contact_folder:
            self.run = gui.add_dropdown("Contact run", options=(NO_RUNS,))
            self.pad = gui.add_number("Suggest ± frames", initial_value=SUGGEST_PAD, min=0,
                                      max=100, step=1)
            self.suggest = gui.add_button("Suggest window from contact")
            self.suggestion = gui.add_markdown("")
            self.accept = gui.add_button("Accept suggestion", disabled=True)
        self.suggest.on_click(g(self._suggest))
        self.accept.on_click(g(self._accept))
        self.flags: np.ndarray | None = None  # [T] the contact channel, if the motion has one
        self.runs: list[tuple[int, int]] = []
        self.suggested: tuple[int, tuple[int, int]] | None = None
        self.set_here.on_click(g(self._set_here))
        for h in (self.link, self.contact):
            h.on_update(g(self._changed))
        self.window.on_update(g(self._window_slider))
        self.first.on_update(g(self._window_numbers))
        self.last.on_update(g(self._window_numbers))
        self.interaction: InteractionWindow | None = None
        self.path: np.ndarray | None = None  # [T, 3] link positions over the whole motion
        self.nominal = None
        self._nodes: list[Any] = []
        self.objects = ObjectFields(view, self)

    # --- state -------------------------------------------------------------------------------

    def on_motion(self) -> None:
        v = self.view
        links = list(v.assets.robot.interaction_links)
        if v.motion.has_object:  # a target on the object itself (a ball's apex)
            links.append(OBJECT_LINK)
        T = v.motion.num_frames
        self._syncing = True
        try:
            self.link.options = tuple(links) if links else ("(no interaction links)",)
            self.link.disabled = not links
            if links:
                self.link.value = links[0]
            mid = T // 2
            first, last = max(0, mid - 5), min(T - 1, mid + 5)
            self.window.max = T - 1
            self.contact.max = self.first.max = self.last.max = T - 1
            self.window.value = (first, last)
            self.first.value, self.last.value, self.contact.value = first, last, mid
        finally:
            self._syncing = False
        self.path = None
        self.plausibility.content = verdict_text(plausibility_of(v.motion.meta))
        self._contact_channel()
        self.objects.on_motion()
        self._update()

    def _contact_channel(self) -> None:
        """Read the motion's contact channel: its runs fill the run chooser."""
        v = self.view
        self.flags = contact_flags(v.motion)
        self.runs = contact_runs(self.flags)
        self.suggested = None
        self.suggestion.content = ""
        self.accept.disabled = True
        self.contact_folder.visible = self.flags is not None
        self.strip.visible = self.flags is not None
        labels = tuple(f"{i + 1}: frames {runs_text([r])}" for i, r in enumerate(self.runs))
        self.run.options = labels or (NO_RUNS,)
        self.run.disabled = not labels
        if labels:
            self.run.value = labels[default_run(self.runs)]
        elif self.flags is not None:
            self.suggestion.content = "The contact channel never turns on in this motion."

    def _draw_strip(self) -> None:
        if self.flags is None:
            return
        window = contact = None
        if self.interaction is not None:
            window, contact = self.interaction.window, self.interaction.contact_frame
        self.strip.content = strip_html(self.flags, frame=self.view.frame, window=window,
                                        contact_frame=contact, label="Contact")

    def on_frame(self, t: int) -> None:
        self._draw_strip()
        self.objects.draw(t)

    def _suggest(self, _e: Any) -> None:
        v = self.view
        if v.motion is None:
            raise ValueError("load a motion first")
        if not self.runs:
            raise ValueError("this motion has no contact frames to suggest a window from")
        labels = list(self.run.options)
        i = labels.index(self.run.value) if self.run.value in labels else 0
        t, (first, last) = suggest_window(self.runs[i], v.motion.num_frames, int(self.pad.value))
        self.suggested = (t, (first, last))
        self.suggestion.content = (
            f"Suggested: contact frame **{t}**, window **[{first}, {last}]** (contact run "
            f"{runs_text([self.runs[i]])} begins at frame {t}). Accept it to fill the fields, "
            "or set them yourself.")
        self.accept.disabled = False

    def _accept(self, _e: Any) -> None:
        if self.suggested is None:
            raise ValueError("suggest a window from the contact channel first")
        t, (first, last) = self.suggested
        self._syncing = True
        try:
            self.window.value = (first, last)
            self.first.value, self.last.value = first, last
            self.contact.value = t
        finally:
            self._syncing = False
        self.suggestion.content = (f"Accepted: contact frame **{t}**, window "
                                   f"**[{first}, {last}]**.")
        self.accept.disabled = True
        self.suggested = None
        self._update()

    def load(self, interaction: dict[str, Any]) -> None:
        """Show a stored skill's marks."""
        self._syncing = True
        try:
            if interaction["link"] in self.link.options:
                self.link.value = interaction["link"]
            first, last = interaction["window"]
            self.window.value = (int(first), int(last))
            self.first.value, self.last.value = int(first), int(last)
            self.contact.value = int(interaction["contact_frame"])
        finally:
            self._syncing = False
        self.path = None
        self._update()

    def _set_here(self, _e: Any) -> None:
        v = self.view
        t = v.frame
        self._syncing = True
        try:
            first, last = self.window.value
            if t < first or t > last:  # grow the window to hold the new contact frame
                first, last = min(first, t), max(last, t)
                self.window.value = (first, last)
                self.first.value, self.last.value = first, last
            self.contact.value = t
        finally:
            self._syncing = False
        self._update()

    def _window_slider(self, _e: Any) -> None:
        if self._syncing:
            return
        first, last = (int(x) for x in self.window.value)
        self._syncing = True
        try:
            self.first.value, self.last.value = first, last
        finally:
            self._syncing = False
        self._update()

    def _window_numbers(self, _e: Any) -> None:
        if self._syncing:
            return
        first, last = int(self.first.value), int(self.last.value)
        self._syncing = True
        try:
            self.window.value = (min(first, last), max(first, last))
        finally:
            self._syncing = False
        self._update()

    def _changed(self, _e: Any) -> None:
        if self._syncing:
            return
        if _e is not None and _e.target is self.link:
            self.path = None
        self._update()

    def interaction_dict(self) -> dict[str, Any] | None:
        return None if self.interaction is None else self.interaction.to_dict()

    def _update(self) -> None:
        """Validate the marks (errors shown in the panel) and redraw the overlays."""
        from skills.kinematics import link_trajectory
        from skills.skill import SkillObject, nominal_interaction, object_trajectory

        v = self.view
        if v.motion is None or self.link.disabled:
            return
        try:
            first, last = (int(x) for x in self.window.value)
            self.interaction = InteractionWindow(link=str(self.link.value),
                                                 contact_frame=int(self.contact.value),
                                                 window=(first, last))
            obj = SkillObject.from_dict(self.objects.object_dict())
            if self.path is None:
                pos, _rot, _vel = (object_trajectory(v.motion, obj)
                                   if self.interaction.link == OBJECT_LINK
                                   else link_trajectory(v.assets.robot, v.motion,
                                                        self.interaction.link))
                self.path = np.asarray(pos, dtype=np.float64)
            self.nominal = nominal_interaction(v.assets.robot, v.motion, self.interaction, obj)
        except ValueError as exc:
            self.interaction = None
            self.nominal = None
            self.info.content = f"**Not valid:** {exc}"
            self._clear()
            self._draw_strip()
            v.goal.on_nominal()
            return
        n = self.nominal
        self.info.content = (
            f"Contact at frame **{n.frame}** (t = {n.time_s:.2f} s), window "
            f"[{first}, {last}] · link `{self.interaction.link}` · speed {n.speed:.2f} m/s · "
            f"contact point ({n.position[0]:.2f}, {n.position[1]:.2f}, {n.position[2]:.2f})")
        self._draw()
        self._draw_strip()
        v.goal.on_nominal()

    # --- scene -------------------------------------------------------------------------------

    def set_visible(self, visible: bool) -> None:
        for node in self._nodes:
            node.visible = visible
        self.objects.set_visible(visible)

    def _clear(self) -> None:
        for node in self._nodes:
            node.remove()
        self._nodes = []

    def _draw(self) -> None:
        v = self.view
        scene = v.client.scene
        n = self.nominal
        first, last = self.interaction.window
        pts = self.path[first:last + 1]
        with v.client.atomic():
            self._clear()
            if len(pts) >= 2:
                seg = np.stack([pts[:-1], pts[1:]], axis=1).astype(np.float32)
                self._nodes.append(scene.add_line_segments("/mark/path", seg, PATH_COLOR,
                                                           thickness=0.02))
            self._nodes.append(scene.add_icosphere("/mark/contact", radius=0.045,
                                                   color=(255, 220, 0), position=n.position))
            arrows = np.stack([
                [n.position, n.position + ARROW_LEN * n.direction],
                [n.position, n.position + 0.6 * ARROW_LEN * n.axis],
            ]).astype(np.float32)
            self._nodes.append(scene.add_arrows("/mark/arrows", arrows,
                                                np.array([VEL_COLOR, AXIS_COLOR], np.uint8),
                                                shaft_radius=0.012, head_radius=0.035,
                                                head_length=0.07))
            self.set_visible(v.editing_visible)
