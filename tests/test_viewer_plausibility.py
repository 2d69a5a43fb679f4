"""The floating-base plausibility verdict in the studio: Scrub and Mark show it with the
failing frames, and Train warns before a floating-base job is launched on a motion marked
"no" (a second click launches anyway; a pinned pelvis is not warned about).

An in-process studio (SQLite, no worker) driven by a plain websocket client that speaks
viser's protocol, as a browser tab does.
"""

from __future__ import annotations

import sqlite3
import time

from app.viewer.plausibility import fails_at, floating_warning, verdict_text
from tests.browser import wait_until
from tests.studio_ws import RawTab
from tests.viewer_env import add_motion, env, sign_in, swing_motion  # noqa: F401  (fixture)

NO = {"verdict": "no", "reasons": ["the root needs up to 83 % of body weight of help on "
                                   "frames 10-20"], "frames_failing": [[10, 20]]}


def test_verdict_text_and_failing_frames():
    assert verdict_text(None) == ""
    text = verdict_text(NO)
    assert text.startswith("Trackable with a floating base: **no**, because the root needs")
    assert "(failing frames: 10-20)" in text
    assert verdict_text({"verdict": "yes", "reasons": [], "frames_failing": []}) == (
        "Trackable with a floating base: **yes**.")
    hinted = verdict_text({"verdict": "yes", "reasons": [], "frames_failing": [],
                           "hints": ["the left foot hovers 1.0-2.0 cm above the floor on "
                                     "frames 3-30"]})
    assert hinted == ("Trackable with a floating base: **yes**. *Hint:* the left foot hovers "
                      "1.0-2.0 cm above the floor on frames 3-30.")
    assert fails_at(NO, 10) and fails_at(NO, 20) and not fails_at(NO, 21)
    assert not fails_at(None, 10)


def test_floating_warning_only_for_a_floating_base_on_a_motion_marked_no():
    skills = [{"name": "squat", "motion_id": 3}, {"name": "swing", "motion_id": 4}]
    motions = {3: {"meta": {"plausibility": NO}},
               4: {"meta": {"plausibility": {"verdict": "yes", "reasons": []}}}}
    warning = floating_warning({"root": "floating"}, skills, motions)
    assert warning is not None and "squat (motion #3: the root needs" in warning
    assert "swing" not in warning
    assert floating_warning({}, skills, motions) == warning  # floating is the default
    assert floating_warning({"root": "fixed"}, skills, motions) is None
    assert floating_warning({"root": "floating"}, skills[1:], motions) is None
    assert floating_warning({"root": "floating"}, [{"name": "imported", "motion_id": 5}],
                            {5: {"meta": {}}}) is None  # never checked: nothing to warn


def jobs(env) -> list[tuple]:  # noqa: F811
    con = sqlite3.connect(f"file:{env.settings.data_dir / 'studio.db'}?mode=ro", uri=True)
    try:
        return con.execute("SELECT kind, config FROM jobs").fetchall()
    finally:
        con.close()


def test_scrub_mark_and_train_show_the_verdict(env):  # noqa: F811
    from app.services import skills as skills_service

    motion = swing_motion()
    motion.meta = {**motion.meta, "plausibility": NO}
    motion_id = add_motion(env, motion, "sinking squat")
    with env.db.session() as s:
        sk = skills_service.create_skill(s, {
            "name": "squat reach", "motion_id": motion_id,
            "interaction": {"link": "right_hand", "contact_frame": 30, "window": [25, 35]}})
    env.studio.refresh()
    tab = RawTab(env.base.replace("http://", "ws://") + "/studio", sign_in(env.url, env.token),
                 env.base)
    try:
        tab.show()
        tab.set_value("Motion", f"#{motion_id} sinking squat (humanoid)")
        time.sleep(0.3)
        tab.click("Open motion")
        tab.wait_markdown(r"Trackable with a floating base: \*\*no\*\*, because the root needs "
                          r"up to 83 % .*\(failing frames: 10-20\)", 30)
        tab.set_value("Frame", 15)
        tab.wait_markdown(r"Frame \*\*15\*\* .*this frame fails the floating-base check", 10)

        tab.set_value(f"#{sk['id']} squat reach", True)
        tab.set_value("Preset", "full")  # a floating base
        time.sleep(0.3)
        seen = len(tab.notifications())
        tab.click("Launch training")
        note = tab.wait_notification("Launch again to train anyway", after=seen)
        assert "a floating base is unlikely to track squat reach" in note, note
        time.sleep(0.5)
        assert jobs(env) == []  # warned, nothing queued
        tab.click("Launch training")
        tab.wait_notification("Training queued", after=seen)
        wait_until(lambda: len(jobs(env)) == 1, 10, "the job after the second click")
    finally:
        tab.close()
