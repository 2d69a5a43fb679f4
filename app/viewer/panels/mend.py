"""Mend: the Scrub panel's folder for mending the open motion by hand.

The coach picks a frame range (by default the frames the plausibility check failed, else the
current frame +- 10) and trims the motion to it, smooths it, marks a foot planted or airborne
there (overruling the contact detector; a motion without a keypoint track, such as a
recording, gets its foot put flat on the floor) or re-solves it from the keypoint track. Each
edit goes through the same service as ``POST /motions/{id}/mend`` (a new motion; the old one
is kept), runs in a background thread (a re-solve takes seconds; viser's event loop must not
wait), opens the new motion and shows the report before and after.
"""

from __future__ import annotations

import threading
from typing import Any

from app.viewer import data
from app.viewer.plausibility import failing_ranges, plausibility_of

AROUND = 10  # frames either side of the current frame when nothing failed
BLEND_S = 0.1  # a marked range is re-solved with this much margin (the blend at its edges)

# (row label, report key, scale, unit format) of the before/after table
ROWS = (
    ("Foot skating while planted (mm/frame)", "foot_skating_planted_mm_per_frame", 1.0, "{:.1f}"),
    ("Foot skating (mm/frame)", "foot_skating_mm_per_frame", 1.0, "{:.1f}"),
    ("Both feet off (frames)", "both_feet_off_frames", 1, "{:d}"),
    ("Foot penetration (mm)", "foot_penetration_max_mm", 1.0, "{:.1f}"),
    ("Self-penetration (mm)", "self_penetration_max_mm", 1.0, "{:.1f}"),
    ("Keypoint error (mm)", "mean_keypoint_error_m", 1000.0, "{:.0f}"),
)


def _cell(report: dict[str, Any], key: str, scale: Any, fmt: str) -> str:
    value = report.get(key)
    if value is None:
        return "–"
    return fmt.format(int(value) if fmt == "{:d}" else float(value) * scale)


def report_table(before: dict[str, Any], after: dict[str, Any]) -> str:
    """A markdown table of the figures a coach mends for, before and after an edit."""
    lines = ["| | before | after |", "|---|---|---|"]
    for label, key, scale, fmt in ROWS:
        lines.append(f"| {label} | {_cell(before, key, scale, fmt)} | "
                     f"{_cell(after, key, scale, fmt)} |")
    verdict = [(r.get("plausibility") or {}).get("verdict", "–") for r in (before, after)]
    lines.append(f"| Verdict | {verdict[0]} | {verdict[1]} |")
    return "\n".join(lines)


def default_range(meta: dict[str, Any] | None, frame: int, num_frames: int) -> tuple[int, int]:
    """The failing frames of the plausibility check (the range at ``frame``, else the first),
    or ``frame`` +- AROUND, inside the motion."""
    last = max(0, num_frames - 1)
    ranges = failing_ranges(plausibility_of(meta))
    for a, b in ranges:
        if a <= frame <= b:
            return max(0, int(a)), min(last, int(b))
    if ranges:
        a, b = ranges[0]
        return max(0, int(a)), min(last, int(b))
    return max(0, frame - AROUND), min(last, frame + AROUND)


class MendSection:
    """The "Mend" folder; its buttons are write controls (refused to a viewer token)."""

    def __init__(self, view: Any) -> None:
        self.view = view
        gui = view.client.gui
        g = view.guard
        self._busy = threading.Lock()
        self._syncing = False
        self._touched = False  # the coach typed a range: frame changes leave it alone
        with gui.add_folder("Mend", expand_by_default=False):
            self.first = gui.add_number("Mend first frame", initial_value=0, min=0, step=1)
            self.last = gui.add_number("Mend last frame", initial_value=0, min=0, step=1)
            for handle in (self.first, self.last):
                handle.on_update(self._typed)
            self.window = gui.add_number("Smooth window (s)", initial_value=0.2, min=0.05,
                                         max=2.0, step=0.05)
            self.foot = gui.add_dropdown("Mend foot", options=("left", "right", "both"),
                                         initial_value="both")
            self.trim = gui.add_button("Trim to range")
            self.trim.on_click(g(lambda _e: self._start({"op": "trim"})))
            self.smooth = gui.add_button("Smooth range")
            self.smooth.on_click(g(lambda _e: self._start(
                {"op": "smooth", "window_s": float(self.window.value)})))
            self.planted = gui.add_button("Mark planted")
            self.planted.on_click(g(lambda _e: self._start_marked("planted")))
            self.airborne = gui.add_button("Mark airborne")
            self.airborne.on_click(g(lambda _e: self._start_marked("airborne")))
            self.resolve = gui.add_button("Re-solve range")
            self.resolve.on_click(g(lambda _e: self._start({"op": "resolve"})))
            self.factor = gui.add_number(
                "Retime factor", initial_value=1.5, min=0.25, max=4.0, step=0.05,
                hint="how many times as long the range lasts (below 1: faster); slow a "
                     "release the robot's motors cannot follow")
            self.retime = gui.add_button("Retime range")
            self.retime.on_click(g(lambda _e: self._start(
                {"op": "retime", "factor": float(self.factor.value)})))
            self.result = gui.add_markdown("")
        self.last_result: dict[str, Any] | None = None

    def _typed(self, _event: Any) -> None:
        if not self._syncing:
            self._touched = True

    def _set_range(self, first: int, last: int) -> None:
        self._syncing = True
        try:
            self.first.value, self.last.value = first, last
        finally:
            self._syncing = False

    def on_motion(self) -> None:
        v = self.view
        self._touched = False
        self.result.content = ""
        for handle in (self.first, self.last):
            handle.max = max(0, v.motion.num_frames - 1)
        self._set_range(*default_range(v.motion.meta, 0, v.motion.num_frames))

    def on_frame(self, t: int) -> None:
        v = self.view
        if self._touched or failing_ranges(plausibility_of(v.motion.meta)):
            return  # a failing range stays the default; a typed range stays as typed
        self._set_range(*default_range(v.motion.meta, t, v.motion.num_frames))

    def _range(self) -> tuple[int, int]:
        v = self.view
        if v.motion is None or v.motion_id is None:
            raise ValueError("open a motion first (a demo in Demos, or a skill in Library)")
        return int(self.first.value), int(self.last.value)

    def _start_marked(self, state: str) -> None:
        """A re-solve of the range (with a margin for the blend) with the foot marked; a motion
        not reconstructed from a video (the reconstruct job's ``meta["source"]``, kept by
        mends) has no keypoint track to re-solve from: a planted foot is put on the floor by
        the plant op instead."""
        self.view.authorize("mending a motion")
        first, last = self._range()
        v = self.view
        if state == "planted" and v.motion.meta.get("source") != "video":
            self._start({"op": "plant", "foot": str(self.foot.value)})
            return
        pad = max(1, int(round(BLEND_S * v.motion.fps))) + 1
        self._start({"op": "resolve", "first": max(0, first - pad),
                     "last": min(v.motion.num_frames - 1, last + pad),
                     "contacts": [{"first": first, "last": last,
                                   "foot": str(self.foot.value), "state": state}]})

    def _start(self, edit: dict[str, Any]) -> None:
        v = self.view
        v.authorize("mending a motion")
        first, last = self._range()
        edit = {"first": first, "last": last, **edit}
        if not self._busy.acquire(blocking=False):
            raise ValueError("a mend is still running: wait for its report")
        source = (v.motion_id, v.demo)
        self.result.content = f"Mending motion #{source[0]} ({edit['op']} " \
                              f"{edit['first']}-{edit['last']})..."
        threading.Thread(target=self._run, args=(edit, *source), daemon=True,
                         name=f"viewer-mend-{v.client_id}").start()

    def _run(self, edit: dict[str, Any], motion_id: int, demo: dict[str, Any] | None) -> None:
        v = self.view
        try:
            out = data.mend_motion(v.studio.session, v.studio.settings, motion_id, edit)
            v.studio.refresh()
            v.load_motion(out["id"], label=f"#{out['id']} {out['name']}", demo=demo)
            self.last_result = out
            self.result.content = (f"**#{out['id']} {out['name']}** (from #{motion_id}):\n\n"
                                   + report_table(out["report_before"], out["report"]))
            v.notify("Motion mended", f"#{out['id']} {out['name']} is open", color="green")
        except Exception as exc:
            self.result.content = ""
            v.notify_error(exc)
        finally:
            self._busy.release()
