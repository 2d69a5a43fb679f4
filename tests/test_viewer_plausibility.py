"""The floating-base plausibility verdict in the studio: Scrub and Mark show it with the
failing frames, and Train warns before a floating-base job is launched on a motion marked
"no" (a second click launches anyway; a pinned pelvis is not warned about), and before a
long run on a skill with an object that lacks the ball-skill preset's settings.

An in-process studio (SQLite, no worker) driven by a plain websocket client that speaks
viser's protocol, as a browser tab does.
"""

from __future__ import annotations

import sqlite3
import time

from app.viewer.panels.train import BALL_PRESET, PRESETS, object_preset_warning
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


def reach_skill_tab(env, motion, motion_name: str, skill_name: str,  # noqa: F811
                    obj: dict | None = None) -> tuple[int, dict, RawTab]:
    """(motion id, skill, a signed-in tab) for a right-hand reach skill on ``motion``."""
    from app.services import skills as skills_service

    motion_id = add_motion(env, motion, motion_name)
    with env.db.session() as s:
        sk = skills_service.create_skill(s, {
            "name": skill_name, "motion_id": motion_id, "object": obj,
            "interaction": {"link": "right_hand", "contact_frame": 30, "window": [25, 35]}})
    env.studio.refresh()
    tab = RawTab(env.base.replace("http://", "ws://") + "/studio", sign_in(env.url, env.token),
                 env.base)
    return motion_id, sk, tab


def test_scrub_mark_and_train_show_the_verdict(env):  # noqa: F811
    motion = swing_motion()
    motion.meta = {**motion.meta, "plausibility": NO}
    motion_id, sk, tab = reach_skill_tab(env, motion, "sinking squat", "squat reach")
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


BALL = {"kind": "ball", "radius": 0.12, "mass": 0.6, "restitution": 0.8, "success": "pickup"}


def test_object_warning_names_what_the_run_lacks_of_the_ball_preset():
    skills = [{"name": "pickup", "object": BALL}, {"name": "swing", "object": {"kind": "none"}},
              {"name": "older", "object": None}]
    whole = object_preset_warning(PRESETS["CPU 60 min, whole body (floating base)"], skills)
    assert whole is not None and whole.startswith("pickup (ball): skills with an object")
    assert "lacks the torque lead and pays an entropy bonus of 0.005" in whole
    assert "swing" not in whole and "older" not in whole  # no object, as stored or absent
    pinned = object_preset_warning(PRESETS["CPU 15 min, upper body (pinned pelvis)"], skills)
    assert "lacks a floating base, the torque lead, the target lead" in pinned
    assert object_preset_warning(PRESETS[BALL_PRESET], skills) is None
    assert object_preset_warning(PRESETS["quick CPU preview"], skills) is None  # a path check
    assert object_preset_warning(PRESETS["CPU 60 min, whole body (floating base)"],
                                 skills[1:]) is None  # no object: nothing to warn
    # a long run by its budget alone, the train config's defaults (entropy 0.005, no leads)
    assert "the torque lead, the target lead" in object_preset_warning(
        {"max_minutes": 30.0}, skills)


def test_train_warns_before_a_long_run_on_a_ball_skill_without_the_ball_preset(env):  # noqa: F811
    _, sk, tab = reach_skill_tab(env, swing_motion(), "reach for a ball", "ball reach",
                                 {**BALL, "position": [0.4, -0.3, 1.0]})  # at the contact
    try:
        tab.show()
        tab.set_value(f"#{sk['id']} ball reach", True)
        tab.set_value("Preset", "CPU 60 min, whole body (floating base)")
        time.sleep(0.3)
        seen = len(tab.notifications())
        tab.click("Launch training")
        note = tab.wait_notification("Launch again to train anyway", after=seen)
        assert "ball reach (ball): skills with an object learned with the preset" in note, note
        assert "lacks the torque lead" in note, note
        time.sleep(0.5)
        assert jobs(env) == []  # warned, nothing queued
        tab.set_value("Preset", BALL_PRESET)
        time.sleep(0.3)
        tab.click("Launch training")  # the ball preset: queued at the first click
        tab.wait_notification("Training queued", after=seen)
        wait_until(lambda: len(jobs(env)) == 1, 10, "the ball preset's job")
        assert '"entropy_coef": 0.0' in jobs(env)[0][1]
    finally:
        tab.close()
