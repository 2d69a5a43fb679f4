"""Mark > Object: what the skill interacts with (none, a ball or a box), drawn in the scene.

The fields are prefilled from the motion's meta ``object`` (BallPlay imports and the bundled
ball examples record it) or from a loaded skill, and become the skill's ``object`` when the
Library creates or saves it, so ``app.services.skills`` (the same validation as POST /skills)
refuses bad values with the field named. The reference object follows the motion's object
channel frame by frame; a motion without one (a video demo) needs a placement, which "Place
object at the contact link" reads off the marked contact (``objects.placed_position``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from app.viewer.objects import ObjectNode, meta_object, object_shape, placed_position
from skills.skill import OBJECT_KINDS, SUCCESS_RULES, SkillObject

REFERENCE_COLOR = (235, 120, 30)
DEFAULTS: dict[str, Any] = {"radius": 0.12, "size": (0.3, 0.3, 0.3), "mass": 0.6,
                            "restitution": 0.8, "friction": 0.8}


def success_options(kind: str) -> tuple[str, ...]:
    """The success rules an object of ``kind`` can have (``SUCCESS_RULES``)."""
    return tuple(r for r, kinds in SUCCESS_RULES.items() if r == "none" or kind in kinds)


class ObjectFields:
    """The Object folder of the Mark panel and the reference object in the editing scene."""

    def __init__(self, view: Any, mark: Any) -> None:
        self.view = view
        self.mark = mark
        gui = view.client.gui
        g = view.guard
        self._syncing = False
        self.position: list[float] | None = None  # the coach's placement (no object channel)
        with gui.add_folder("Object"):
            self.kind = gui.add_dropdown("Object kind", options=OBJECT_KINDS)
            self.radius = gui.add_number("Radius (m)", initial_value=DEFAULTS["radius"],
                                         min=0.001, max=1.0, step=0.005)
            self.size = gui.add_vector3("Box size (m)", initial_value=DEFAULTS["size"],
                                        min=(0.001,) * 3, max=(2.0,) * 3, step=0.01)
            self.mass = gui.add_number("Mass (kg)", initial_value=DEFAULTS["mass"], min=0.001,
                                       max=100.0, step=0.01)
            self.restitution = gui.add_number("Restitution", initial_value=DEFAULTS[
                "restitution"], min=0.0, max=1.0, step=0.05)
            self.friction = gui.add_number("Friction", initial_value=DEFAULTS["friction"],
                                           min=0.0, max=5.0, step=0.05)
            self.success = gui.add_dropdown("Success rule", options=("none",))
            self.place = gui.add_button("Place object at the contact link")
            self.clear = gui.add_button("Clear placement")
            self.info = gui.add_markdown("No object: a free-space skill.")
        for h in (self.kind, self.radius, self.size, self.mass, self.restitution, self.friction,
                  self.success):
            h.on_update(g(self._changed))
        self.place.on_click(g(self._place))
        self.clear.on_click(g(self._clear_placement))
        self.node = ObjectNode(view.client.scene, "/object/reference", REFERENCE_COLOR)
        self._show_fields()

    # --- fields ------------------------------------------------------------------------------

    def _fill(self, obj: dict[str, Any] | None) -> None:
        """Set every field from an object dict (a skill's, or a motion meta's)."""
        obj = obj or {"kind": "none"}
        kind = obj.get("kind", "none")
        self._syncing = True
        try:
            self.kind.value = kind if kind in OBJECT_KINDS else "none"
            self.radius.value = float(obj.get("radius") or DEFAULTS["radius"])
            size = obj.get("size") or DEFAULTS["size"]
            self.size.value = tuple(float(x) for x in size)
            for handle, key in ((self.mass, "mass"), (self.restitution, "restitution"),
                                (self.friction, "friction")):
                value = obj.get(key)
                handle.value = float(DEFAULTS[key] if value is None else value)
            self.success.options = success_options(self.kind.value)
            rule = obj.get("success", "none")
            self.success.value = rule if rule in self.success.options else "none"
            pos = obj.get("position")
            self.position = None if pos is None else [float(x) for x in pos]
        finally:
            self._syncing = False
        self._show_fields()

    def on_motion(self) -> None:
        """A new motion: the object its importer recorded (if any), nothing placed yet."""
        self._fill(meta_object(self.view.motion))
        self.refresh()

    def load(self, obj: dict[str, Any] | None) -> None:
        """Show a stored skill's object."""
        self._fill(obj)
        self.refresh()

    def object_dict(self) -> dict[str, Any]:
        """The skill's ``object`` as the fields say (validated by the service on create/save)."""
        kind = str(self.kind.value)
        if kind == "none":
            return {"kind": "none"}
        out: dict[str, Any] = {"kind": kind}
        if kind == "ball":
            out["radius"] = float(self.radius.value)
        else:
            out["size"] = [float(x) for x in self.size.value]
        out.update(mass=float(self.mass.value), restitution=float(self.restitution.value),
                   friction=float(self.friction.value), success=str(self.success.value),
                   position=None if self.position is None else list(self.position))
        return out

    def _show_fields(self) -> None:
        kind = str(self.kind.value)
        has = kind != "none"
        motion = self.view.motion
        channel = motion is not None and motion.has_object
        self.radius.visible = kind == "ball"
        self.size.visible = kind == "box"
        for h in (self.mass, self.restitution, self.friction, self.success):
            h.visible = has
        self.place.visible = has and not channel
        self.clear.visible = has and not channel and self.position is not None

    def _changed(self, _e: Any) -> None:
        if self._syncing:
            return
        opts = success_options(str(self.kind.value))
        if tuple(self.success.options) != opts:
            current = self.success.value
            self._syncing = True
            try:
                self.success.options = opts
                self.success.value = current if current in opts else "none"
            finally:
                self._syncing = False
        self._show_fields()
        self.refresh()

    # --- placement ---------------------------------------------------------------------------

    def _place(self, _e: Any) -> None:
        v = self.view
        if v.motion is None:
            raise ValueError("load a motion first")
        if v.motion.has_object:
            raise ValueError("this motion has an object channel: the object follows it, "
                             "there is nothing to place")
        obj = self.object_dict()
        if obj["kind"] == "none":
            raise ValueError("choose the object kind (ball or box) first")
        nominal = self.mark.nominal
        if nominal is None or self.mark.interaction is None:
            raise ValueError("mark a valid contact frame and window first: the object is "
                             "placed at the interaction link at the contact frame")
        self.position = placed_position(nominal.position, self.mark.interaction.link, obj)
        self._show_fields()
        self.refresh()

    def _clear_placement(self, _e: Any) -> None:
        self.position = None
        self._show_fields()
        self.refresh()

    # --- the reference object ----------------------------------------------------------------

    def refresh(self) -> None:
        """Say whether the object is usable as it stands, and redraw it at the current frame."""
        v = self.view
        obj = self.object_dict()
        motion = v.motion
        lines = []
        if obj["kind"] == "none":
            lines.append("No object: a free-space skill.")
            if motion is not None and motion.has_object:
                lines.append("The motion carries an object channel: choose a kind to train "
                             "with it.")
        else:
            try:
                SkillObject.from_dict(obj)
            except ValueError as exc:
                lines.append(f"**Not valid:** {exc}")
            if motion is not None and motion.has_object:
                lines.append(f"The {obj['kind']} follows the motion's object channel.")
            elif self.position is not None:
                x, y, z = self.position
                lines.append(f"Placed at **({x:.3f}, {y:.3f}, {z:.3f})** m (static).")
            else:
                lines.append("The motion has no object channel: **place the object** at the "
                             "contact link before creating the skill.")
        self.info.content = " ".join(lines)
        if motion is not None:
            with v.lock:  # the play thread draws too
                self.draw(v.frame)

    def draw(self, t: int) -> None:
        """The reference object at motion frame ``t``: the object channel's pose (shape from the
        fields, else the motion's meta), or the static placement; nothing otherwise."""
        v = self.view
        motion = v.motion
        if motion is None:
            return
        fields = self.object_dict()
        with v.client.atomic():
            if motion.has_object:
                shape = object_shape(fields, meta_object(motion)) or object_shape(
                    {"kind": "ball"})
                t = int(np.clip(t, 0, motion.num_frames - 1))
                quat = None if motion.object_quat is None else motion.object_quat[t]
                self.node.show(shape, motion.object_pos[t], quat)
            elif fields["kind"] != "none" and self.position is not None:
                self.node.show(object_shape(fields), self.position)
            else:
                self.node.show(None, (0.0, 0.0, 0.0))
            self.node.visible = v.editing_visible

    def set_visible(self, visible: bool) -> None:
        self.node.visible = visible
