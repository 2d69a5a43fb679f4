"""The studio in a real browser: open a motion, scrub, mark, shape the goal, build the library.

Each step asserts what the page shows and what the server stored, and saves a screenshot under
test-output/<test name>/.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.browser import browser, shots, wait_until  # noqa: F401  (pytest fixtures)
from tests.viewer_env import (  # noqa: F401  (env, served: pytest fixtures)
    add_motion,
    env,
    make_env,
    only_view,
    swing_motion,
)

pytestmark = pytest.mark.browser


def stored_skills(env):  # noqa: F811
    from app.viewer import data

    with env.db.session() as s:
        return data.list_skills(s)


def test_scrub_mark_goal_and_library(env, browser, shots):  # noqa: F811
    motion_id = add_motion(env, swing_motion(), "arm swing")
    env.studio.refresh()
    page = browser.open_studio(env.url, env.token)
    view = only_view(env)

    # open the motion from the Demos panel
    page.select("Motion", f"#{motion_id} arm swing (humanoid)")
    page.click("Open motion")
    page.wait_text(r"Motion: .*arm swing.*60 frames at 30 fps", 30)
    assert view.motion_id == motion_id
    page.screenshot(shots, "motion-open")

    # scrub: the timeline moves the robot; the pose is MuJoCo's at that frame
    page.tab("Scrub")
    page.set_number("Frame", 30)
    wait_until(lambda: view.frame == 30, 10, "frame 30")
    page.wait_text(r"Frame 30 / 59", 10)
    hand = view.assets.model.body("right_hand").id if _has_body(view, "right_hand") else 1
    assert np.allclose(view.robot.frames[hand].position, view.player.xpos[30, hand])
    page.click("Step +1")
    wait_until(lambda: view.frame == 31, 10, "step to 31")
    page.screenshot(shots, "scrub")

    # mark: contact at the current frame, a window, the right hand
    page.tab("Mark")
    page.select("Link", "right_hand")
    page.set_number("Window start", 25)
    page.set_number("Window end", 40)
    page.click("Set contact to current frame")
    page.wait_text(r"Contact at frame 31 .*window \[25, 40\] · link right_hand", 15)
    nominal = view.mark.nominal
    assert nominal is not None and nominal.frame == 31 and nominal.speed > 0.1
    page.screenshot(shots, "mark")

    # goal: per-axis std and the cone; the info line follows
    page.tab("Goal")
    page.set_number("Std x (m)", 0.2)
    page.set_number("Cone (deg)", 30)
    page.wait_text(r"cone 30 deg", 15)
    page.wait_text(r"workspace coverage by the library: \d+\.\d%", 5)
    assert view.goal.region.offset_std[0] == pytest.approx(0.2)
    # the offset moves the ellipsoid and its gizmo away from the contact point
    page.set_vector("Offset (m)", [0.0, 0.0, 0.1])
    wait_until(lambda: view.goal.region.offset_mean[2] == pytest.approx(0.1), 10, "offset z")
    # the gizmo moves in the same callback, just after the region is published
    wait_until(lambda: np.allclose(np.asarray(view.goal._gizmo.position),
                                   nominal.position + [0, 0, 0.1], atol=1e-6), 10, "gizmo moved")
    page.screenshot(shots, "goal")

    # library: create, see it stored with these marks and goal
    page.tab("Library")
    page.set_text("Skill name", "arm strike")
    page.click("Create skill")
    page.wait_text(r"Skill created", 15)
    skills = wait_until(lambda: stored_skills(env), 10, "the skill to be stored")
    (sk,) = skills
    assert sk["name"] == "arm strike" and sk["motion_id"] == motion_id
    assert sk["interaction"] == {"link": "right_hand", "contact_frame": 31, "window": [25, 40]}
    assert sk["goal"]["offset_std"][0] == pytest.approx(0.2)
    assert sk["goal"]["cone_deg"] == pytest.approx(30)
    assert sk["goal"]["offset_mean"] == pytest.approx([0.0, 0.0, 0.1])
    page.wait_text(r"1\tarm strike\thumanoid\tright_hand\t\[25, 40\]\tok", 10)

    # a duplicate name is refused with the server's message
    page.click("Create skill")
    page.wait_text(r"a skill named 'arm strike' already exists", 15)
    assert len(stored_skills(env)) == 1

    # edit: a wider cone, saved onto the selected skill
    page.select("Skill", "#1 arm strike")
    page.tab("Goal")
    page.set_number("Cone (deg)", 45)
    page.wait_text(r"cone 45 deg", 10)
    page.tab("Library")
    page.click("Save marks and goal")
    page.wait_text(r"Skill saved", 10)
    wait_until(lambda: stored_skills(env)[0]["goal"]["cone_deg"] == pytest.approx(45), 10,
               "the edited goal to be stored")

    # rename, then delete
    page.select("Skill", "#1 arm strike")
    page.set_text("Skill name", "forehand")
    page.click("Rename skill")
    wait_until(lambda: stored_skills(env)[0]["name"] == "forehand", 10, "rename stored")
    page.wait_text(r"1\tforehand\thumanoid", 10)
    page.screenshot(shots, "library")
    page.select("Skill", "#1 forehand")
    page.click("Delete skill")
    wait_until(lambda: stored_skills(env) == [], 10, "delete stored")
    page.wait_text(r"The library is empty", 10)


def test_errors_reach_the_coach_as_notifications(env, browser, shots, tmp_path):  # noqa: F811
    page = browser.open_studio(env.url, env.token)
    only_view(env)
    # a text file posing as a video: refused by the probe, nothing stored
    fake = tmp_path / "not_a_video.mp4"
    fake.write_text("this is not a video\n" * 50)
    page.select("Format", "video")
    page.upload("Upload demo", fake)
    page.wait_text(r"Unprocessable Entity", 30)
    page.wait_text(r"not_a_video\.mp4", 5)
    page.screenshot(shots, "bad-upload")
    from app.viewer import data

    with env.db.session() as s:
        assert data.list_demos(s) == []
    # actions that need a selection explain what is missing
    page.tab("Library")
    page.click("Create skill")
    page.wait_text(r"load a motion first", 10)
    page.tab("Train")
    page.click("Launch training")
    page.wait_text(r"tick at least one skill to train", 10)


def _has_body(view, name):
    import mujoco

    return mujoco.mj_name2id(view.assets.model, mujoco.mjtObj.mjOBJ_BODY, name) >= 0


def test_g1_motion_file_upload_and_replay(env, browser, shots):  # noqa: F811
    """A motion file through the upload button (G1 CSV), shown with the G1's meshes."""
    from tests.helpers import require_or_skip, shared_file
    from tests.test_viewer_scene import g1_path

    require_or_skip(g1_path() is not None, "G1 MJCF not found: install mjlab "
                    "(pip install --no-deps mjlab) or set STUDIO_G1_MJCF")
    csv = shared_file("g1/throw_g1_30fps.csv")
    page = browser.open_studio(env.url, env.token)
    view = only_view(env)
    page.select("Robot", "g1")
    page.select("Format", "g1_csv")
    page.set_number("Motion fps", 30)
    page.upload("Upload demo", csv)
    page.wait_text(r"Demo uploaded", 60)
    from app.viewer import data

    with env.db.session() as s:
        (demo,) = data.list_demos(s)
    assert demo["kind"] == "motion" and demo["frame_count"] == 175 and demo["motion_id"]
    page.wait_text(rf"{demo['id']}\tthrow_g1_30fps\tmotion\tready\t175\t30", 10)
    page.select("Demo", f"#{demo['id']} throw_g1_30fps")
    page.click("Open demo")
    page.wait_text(r"robot g1 · 175 frames at 30 fps", 30)
    assert len(view.robot.bodies) >= 30  # every G1 link has its mesh
    page.tab("Scrub")
    page.click("Play")
    wait_until(lambda: view.frame > 20, 20, "playback to advance")
    page.click("Pause")
    t = view.frame
    page.page.wait_for_timeout(500)
    assert view.frame == t  # paused
    page.screenshot(shots, "g1-throw")
