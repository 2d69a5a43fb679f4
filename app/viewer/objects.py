"""The skill's object in the studio: its shape, its drawing, its contact channel and placement.

A motion may carry an object channel (``object_pos``/``object_quat``) and a contact channel
(``contact[:, 0]``: the hands touch the object); a skill's object (``skills.skill.SkillObject``)
says what the object is. The panels draw the reference object with ``ObjectNode``, show the
contact channel as a strip under the timeline (``strip_html``) and propose an interaction
window from its runs (``suggest_window``); the helpers here are pure so tests can check them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

DEFAULT_RADIUS = 0.1  # m: a motion with a ball channel but no radius in its meta
FOOT_WORDS = ("foot", "toe", "ankle")  # a ball "at a foot" rests on the floor
CONTACT_COLOR = "#f08c00"
NO_CONTACT_COLOR = "#dee2e6"
WINDOW_COLOR = "rgba(28, 126, 214, 0.25)"
SEAM_SEGMENTS = 24


# --- shapes ----------------------------------------------------------------------------------


def meta_object(motion: Any) -> dict[str, Any] | None:
    """The object the motion's importer recorded in its meta (BallPlay, bundled examples)."""
    obj = (getattr(motion, "meta", None) or {}).get("object")
    if isinstance(obj, dict) and obj.get("kind") in ("ball", "box"):
        return dict(obj)
    return None


def object_shape(obj: dict[str, Any] | None, fallback: dict[str, Any] | None = None
                 ) -> dict[str, Any] | None:
    """``{"kind": "ball", "radius"}`` or ``{"kind": "box", "size"}`` to draw, from a skill
    object (dict), else from ``fallback`` (the motion's meta object); None: nothing to draw."""
    for cand in (obj, fallback):
        if not cand or cand.get("kind") not in ("ball", "box"):
            continue
        if cand["kind"] == "ball":
            return {"kind": "ball", "radius": float(cand.get("radius") or DEFAULT_RADIUS)}
        size = cand.get("size")
        if size is not None and len(size) == 3:
            return {"kind": "box", "size": [float(x) for x in size]}
    return None


def placed_position(link_pos: Sequence[float], link: str, obj: dict[str, Any]) -> list[float]:
    """Where the coach's "place object at the contact link" puts the object: at the link's
    position at the contact frame, except that a box stands on the floor under it (z = half
    its height) and a ball at a foot lies on the floor (z = radius), as for a kick."""
    x, y, z = (float(v) for v in link_pos)
    if obj.get("kind") == "box":
        z = 0.5 * float(obj["size"][2])
    elif obj.get("kind") == "ball" and any(w in link.lower() for w in FOOT_WORDS):
        z = float(obj["radius"])
    return [round(x, 4), round(y, 4), round(z, 4)]


class ObjectNode:
    """A ball (icosphere with a seam, so that spin shows) or a box in a viser scene.

    The pose lives on a frame ``name``; the shape hangs under it and is rebuilt only when the
    kind or the size changes, so following a motion is one position + orientation per frame.
    """

    def __init__(self, scene: Any, name: str, color: tuple[int, int, int],
                 opacity: float | None = None) -> None:
        self.scene = scene
        self.name = name
        self.color = color
        self.opacity = opacity
        self.frame: Any = None
        self.shape: dict[str, Any] | None = None
        self._visible = True
        self._pose: tuple[tuple[float, ...], tuple[float, ...]] | None = None

    def show(self, shape: dict[str, Any] | None, position: Sequence[float],
             wxyz: Sequence[float] | None = None) -> None:
        """Draw ``shape`` at the pose (wxyz default identity); None removes the object."""
        if shape is None:
            self.remove()
            return
        if self.frame is None or shape != self.shape:
            self.remove()
            self._build(shape)
        p = np.asarray(position, dtype=np.float64)
        q = np.asarray((1.0, 0.0, 0.0, 0.0) if wxyz is None else wxyz, dtype=np.float64)
        q = q / max(float(np.linalg.norm(q)), 1e-12)
        pose = (tuple(p.tolist()), tuple(q.tolist()))
        if pose == self._pose:  # a placed object: nothing to send on every played frame
            return
        self.frame.position = p
        self.frame.wxyz = q
        self._pose = pose

    def _build(self, shape: dict[str, Any]) -> None:
        s = self.scene
        self.frame = s.add_frame(self.name, show_axes=False, visible=self._visible)
        if shape["kind"] == "ball":
            r = float(shape["radius"])
            s.add_icosphere(f"{self.name}/ball", radius=r, color=self.color,
                            opacity=self.opacity, subdivisions=3)
            a = np.linspace(0.0, 2 * np.pi, SEAM_SEGMENTS + 1)
            ring = 1.01 * r * np.stack([np.cos(a), np.zeros_like(a), np.sin(a)], axis=1)
            seg = np.stack([ring[:-1], ring[1:]], axis=1).astype(np.float32)
            s.add_line_segments(f"{self.name}/seam", seg, (60, 40, 20), thickness=0.006)
        else:
            s.add_box(f"{self.name}/box", color=self.color, opacity=self.opacity,
                      dimensions=tuple(float(x) for x in shape["size"]))
        self.shape = dict(shape)

    @property
    def visible(self) -> bool:
        return self._visible

    @visible.setter
    def visible(self, value: bool) -> None:
        if bool(value) == self._visible:
            return
        self._visible = bool(value)
        if self.frame is not None:
            self.frame.visible = self._visible

    def remove(self) -> None:
        if self.frame is not None:
            self.frame.remove()
        self.frame = None
        self.shape = None
        self._pose = None


# --- the contact channel ---------------------------------------------------------------------


def contact_flags(motion: Any) -> np.ndarray | None:
    """[T] bool: frames whose first contact channel (hand-object) is on; None without one."""
    c = getattr(motion, "contact", None)
    if c is None or c.ndim != 2 or c.shape[1] == 0:
        return None
    return np.asarray(c[:, 0] > 0.5)


def contact_runs(flags: np.ndarray | None) -> list[tuple[int, int]]:
    """Runs of consecutive contact frames as [first, last] pairs."""
    if flags is None or not len(flags):
        return []
    d = np.diff(np.concatenate([[0], np.asarray(flags, dtype=np.int8), [0]]))
    return [(int(a), int(b) - 1) for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1),
                                                 strict=True)]


def default_run(runs: list[tuple[int, int]]) -> int:
    """The run whose start is the contact event: the first one that begins after frame 0
    (a run from frame 0 is an object already held, as in a bounce-and-catch's first hold)."""
    for i, (first, _last) in enumerate(runs):
        if first > 0:
            return i
    return 0


def suggest_window(run: tuple[int, int], num_frames: int, pad: int
                   ) -> tuple[int, tuple[int, int]]:
    """(contact frame, (first, last)): contact where the run begins, the window ``pad``
    frames either side of it, clipped to the motion."""
    t = int(np.clip(run[0], 0, num_frames - 1))
    pad = max(0, int(pad))
    return t, (max(0, t - pad), min(num_frames - 1, t + pad))


def runs_text(runs: list[tuple[int, int]]) -> str:
    if not runs:
        return "none"
    return ", ".join(f"{a}-{b}" if b > a else f"{a}" for a, b in runs)


def strip_html(flags: np.ndarray, frame: int | None = None,
               window: tuple[int, int] | None = None, contact_frame: int | None = None,
               label: str = "Contact") -> str:
    """A thin bar, one slice per frame, orange where the contact channel is on, with the
    interaction window shaded and the current frame as a dark tick; a caption says the runs.

    One div with a CSS gradient (a stop pair per run), so that redrawing it every played frame
    costs a few hundred bytes whatever the motion's length.
    """
    T = max(1, len(flags))
    runs = contact_runs(flags)

    def pct(i: float) -> str:
        return f"{100.0 * i / T:.3f}%"

    stops = [f"{NO_CONTACT_COLOR} 0%"]
    for a, b in runs:
        stops += [f"{NO_CONTACT_COLOR} {pct(a)}", f"{CONTACT_COLOR} {pct(a)}",
                  f"{CONTACT_COLOR} {pct(b + 1)}", f"{NO_CONTACT_COLOR} {pct(b + 1)}"]
    stops.append(f"{NO_CONTACT_COLOR} 100%")
    parts = [f'<div style="position:relative;height:10px;border-radius:3px;'
             f'background:linear-gradient(to right, {", ".join(stops)})">']
    if window is not None:
        lo, hi = sorted(int(x) for x in window)
        parts.append(f'<div data-window="{lo}-{hi}" style="position:absolute;top:-2px;'
                     f'height:14px;left:{pct(lo)};width:{pct(hi - lo + 1)};'
                     f'background:{WINDOW_COLOR};border:1px solid #1c7ed6;'
                     f'box-sizing:border-box;border-radius:2px"></div>')
    if contact_frame is not None:
        parts.append(f'<div style="position:absolute;top:-3px;height:16px;width:2px;'
                     f'left:{pct(contact_frame + 0.5)};background:#e03131"></div>')
    if frame is not None:
        parts.append(f'<div data-frame="{int(frame)}" style="position:absolute;top:-2px;'
                     f'height:14px;width:2px;left:{pct(frame + 0.5)};background:#212529">'
                     f'</div>')
    parts.append("</div>")
    caption = f"{label}: frames {runs_text(runs)}"
    if frame is not None and 0 <= frame < len(flags):
        caption += f" · frame {int(frame)}: {'contact' if flags[frame] else 'no contact'}"
    return (f'<div class="contact-strip" data-contact-runs="{runs_text(runs)}" '
            f'style="margin:0 0.75em 0.5em 0.75em">'
            f'<div style="font-size:0.8em;opacity:0.8;margin-bottom:3px">{caption}</div>'
            + "".join(parts) + "</div>")
