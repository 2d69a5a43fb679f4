"""The Scrub panel's Mend folder: its range defaults to the frames the plausibility check
failed, "Trim to range" stores a new motion through the mend service, opens it and shows the
report before and after; bad ranges and a re-solve without a keypoint track are refused with
the service's reason, and Mark planted on such a motion puts the foot on the floor.

An in-process studio (SQLite, no worker) driven by a plain websocket client that speaks
viser's protocol, as a browser tab does.
"""

from __future__ import annotations

import json
import sqlite3
import time

from app.viewer.panels.mend import default_range, report_table
from tests.studio_ws import RawTab
from tests.viewer_env import add_motion, env, sign_in, swing_motion  # noqa: F401  (fixture)

NO = {"verdict": "no", "reasons": ["the root needs up to 83 % of body weight of help on "
                                   "frames 10-20"], "frames_failing": [[10, 20], [40, 45]]}


def test_default_range_and_table():
    assert default_range({"plausibility": NO}, 0, 60) == (10, 20)
    assert default_range({"plausibility": NO}, 42, 60) == (40, 45)
    assert default_range({}, 5, 60) == (0, 15)
    assert default_range(None, 55, 60) == (45, 59)
    table = report_table({"foot_skating_mm_per_frame": 2.25, "both_feet_off_frames": 3,
                          "plausibility": {"verdict": "no"}},
                         {"foot_skating_mm_per_frame": 0.5, "both_feet_off_frames": 0,
                          "mean_keypoint_error_m": 0.031, "plausibility": {"verdict": "yes"}})
    assert "| Foot skating (mm/frame) | 2.2 | 0.5 |" in table
    assert "| Both feet off (frames) | 3 | 0 |" in table
    assert "| Keypoint error (mm) | – | 31 |" in table
    assert table.endswith("| Verdict | no | yes |")


def _motions(env) -> list[tuple]:  # noqa: F811
    con = sqlite3.connect(f"file:{env.settings.data_dir / 'studio.db'}?mode=ro", uri=True)
    try:
        return con.execute("SELECT id, name, frame_count, meta FROM motions ORDER BY id"
                           ).fetchall()
    finally:
        con.close()


def _opened(env, motion_id: int, name: str) -> RawTab:  # noqa: F811
    """A signed-in studio tab with the humanoid motion ``#motion_id name`` opened."""
    env.studio.refresh()
    tab = RawTab(env.base.replace("http://", "ws://") + "/studio", sign_in(env.url, env.token),
                 env.base)
    tab.show()
    tab.set_value("Motion", f"#{motion_id} {name} (humanoid)")
    time.sleep(0.3)
    tab.click("Open motion")
    return tab


def _mend_on_2_8(tab: RawTab, button: str, result: str, values: dict) -> None:
    """Frames 2-8 (and ``values``) set, ``button`` clicked, the mended motion's report shown."""
    for label, value in {"Mend first frame": 2, "Mend last frame": 8, **values}.items():
        tab.set_value(label, value)
    time.sleep(0.3)
    seen = len(tab.notifications())
    tab.click(button)
    tab.wait_notification("Motion mended", 60, after=seen)
    tab.wait_markdown(result, 30)


def test_trim_through_the_mend_folder(env):  # noqa: F811
    motion = swing_motion()
    motion.meta = {**motion.meta, "plausibility": NO}
    motion_id = add_motion(env, motion, "swing")
    tab = _opened(env, motion_id, "swing")
    try:
        tab.wait_markdown(r"Trackable with a floating base: \*\*no\*\*", 30)
        deadline = time.monotonic() + 10
        while (tab.control("Mend first frame")["props"]["value"],
               tab.control("Mend last frame")["props"]["value"]) != (10, 20):
            assert time.monotonic() < deadline, "the range did not default to frames 10-20"
            time.sleep(0.1)
        seen = len(tab.notifications())
        tab.click("Trim to range")
        tab.wait_notification("Motion mended", 60, after=seen)
        table = tab.wait_markdown(r"\(trimmed 10-20\)\*\* \(from #1\)", 30)
        assert "| Verdict | no |" in table and "| Foot penetration (mm) |" in table, table
        tab.wait_markdown(r"\*\*Motion:\*\* #2 swing \(trimmed 10-20\) · robot `humanoid` · "
                          r"11 frames", 30)
        rows = _motions(env)
        assert [(r[0], r[1], r[2]) for r in rows] == [(1, "swing", 60),
                                                      (2, "swing (trimmed 10-20)", 11)]
        meta = json.loads(rows[1][3])
        assert meta["mended_from"] == 1 and meta["edits"][0]["op"] == "trim"

        # the trimmed motion is open: a range past its end, and a re-solve without a track
        tab.set_value("Mend first frame", 5)
        tab.set_value("Mend last frame", 2)
        time.sleep(0.3)
        seen = len(tab.notifications())
        tab.click("Smooth range")
        note = tab.wait_notification("last", 30, after=seen)
        assert "Unprocessable" in note or "must be a frame" in note, note
        tab.set_value("Mend last frame", 9)
        time.sleep(0.3)
        seen = len(tab.notifications())
        tab.click("Re-solve range")
        note = tab.wait_notification("no keypoint track", 30, after=seen)
        assert len(_motions(env)) == 2, note

        # the range played twice as slowly: a longer motion, opened
        _mend_on_2_8(tab, "Retime range", r"\(retimed 2-8\)\*\* \(from #2\)",
                     {"Retime factor": 2.0})
        rows = _motions(env)
        assert rows[-1][1] == "swing (trimmed 10-20) (retimed 2-8)" and rows[-1][2] > 11, rows
        assert json.loads(rows[-1][3])["edits"][-1] == {"op": "retime", "first": 2, "last": 8,
                                                        "factor": 2.0}

        # a motion without a keypoint track: Mark planted puts the foot on the floor
        _mend_on_2_8(tab, "Mark planted", r"\(planted left 2-8\)\*\* \(from #3\)",
                     {"Mend foot": "left"})
        rows = _motions(env)
        assert json.loads(rows[-1][3])["edits"][-1] == {"op": "plant", "first": 2, "last": 8,
                                                        "foot": "left"}, rows[-1]
    finally:
        tab.close()


def test_a_trimmed_motion_scrubs_the_track_frames_it_was_cut_from():
    """Frame 0 of a motion trimmed at frame 10 shows the video and skeleton of frame 10."""
    import numpy as np

    from app.viewer.client import ClientView
    from skills.keypoints import BLAZEPOSE_NAMES, KeypointTrack
    from skills.mend import trim

    source = swing_motion()
    k = len(BLAZEPOSE_NAMES)
    track = KeypointTrack(fps=source.fps, names=list(BLAZEPOSE_NAMES),
                          positions=np.zeros((source.num_frames, k, 3)),
                          confidence=np.ones((source.num_frames, k)),
                          detected=np.ones(source.num_frames, bool))
    view = ClientView.__new__(ClientView)  # only the frame mapping: no tab behind it
    view.track, view.motion = track, source
    assert [view.track_frame(t) for t in (0, 5, 59)] == [0, 5, 59]
    view.motion = trim(source, 10, 20)
    assert [view.track_frame(t) for t in (0, 5, 10)] == [10, 15, 20]
    # retimed: frames 20..40 last twice as long, and the video and the track slow with them
    from skills.mend import retime
    from skills.robots import get_robot

    view.motion = retime(source, get_robot("humanoid"), 20, 40, 2.0)
    extra = view.motion.num_frames - source.num_frames
    assert extra > 10
    assert [view.track_frame(t) for t in (0, 19)] == [0, 19]
    assert view.track_frame(view.motion.num_frames - 1) == 59
    inside = [view.track_frame(t) for t in range(28, 34)]
    assert len(set(inside)) < len(inside)  # two motion frames per track frame in the middle


def test_mark_planted_on_a_video_motion_re_solves_it(env):  # noqa: F811
    """A motion reconstructed from a video is re-solved from its keypoint track when a foot is
    marked planted (the plant op is for motions without one): without the track in the store
    the service says so, and nothing is stored."""
    motion = swing_motion()
    motion.meta = {**motion.meta, "source": "video"}
    motion_id = add_motion(env, motion, "filmed")
    tab = _opened(env, motion_id, "filmed")
    try:
        tab.wait_markdown(rf"\*\*Motion:\*\* #{motion_id} filmed", 30)
        n = len(_motions(env))
        seen = len(tab.notifications())
        tab.click("Mark planted")
        note = tab.wait_notification("no keypoint track", 30, after=seen)
        assert len(_motions(env)) == n, note
    finally:
        tab.close()
