"""The whole coaching workflow of issue 6 in a real browser on a real `studio serve`.

Bundled example library + the real dancer video: upload, reconstruct, scrub, mark, shape the
goal, create the skill, launch a tiny training job, see progress and a checkpoint, replay it.
Each step asserts what the page shows and what the server stored (over REST), and saves a
screenshot under test-output/<test name>/.
"""

from __future__ import annotations

import importlib.util
import time

import pytest

from tests.browser import browser, shots, wait_until  # noqa: F401  (pytest fixtures)
from tests.helpers import require_or_skip, shared_file
from tests.studio_ws import RawTab
from tests.viewer_env import (  # noqa: F401  (env, served: pytest fixtures)
    install_examples,
    rest,
    serve_studio,
    served,
    sign_in,
)

pytestmark = [pytest.mark.browser, pytest.mark.slow]

DANCER = "video/dancer_600x600_20fps.mp4"


def test_workflow_end_to_end(served, browser, shots):  # noqa: F811
    video = shared_file(DANCER)
    t_start = time.monotonic()

    def phase(name: str) -> None:
        print(f"[workflow] {name} done at {time.monotonic() - t_start:.1f} s", flush=True)

    install_examples(served)  # a no-op when `studio serve` installed them on first start
    examples = rest(served, "skills")["items"]
    assert len(examples) >= 2, "the bundled example library is missing"
    page = browser.open_studio(served.viewer, served.admin_token)

    # the bundled example library is listed, with no warnings
    page.tab("Library")
    for ex in examples:
        page.wait_text(rf"{ex['id']}\t{ex['name']}\t{ex['robot']}\t", 10)
    page.screenshot(shots, "library-examples")

    # Demos: upload the dancer video through viser's upload button
    page.tab("Demos")
    page.select("Robot", "humanoid")
    page.select("Format", "video")
    page.upload("Upload demo", video)
    page.wait_text(r"Demo uploaded", 60)
    demos = rest(served, "demos")["items"]
    assert len(demos) == 1
    demo = demos[0]
    assert demo["kind"] == "video" and demo["frame_count"] == 102 and demo["fps"] == 20
    page.wait_text(rf"{demo['id']}\tdancer_600x600_20fps\tvideo\tready\t102\t20", 10)
    page.screenshot(shots, "demo-uploaded")
    phase("upload")

    # reconstruct it onto the humanoid: a job, whose progress the page follows
    page.select("Demo", f"#{demo['id']} dancer_600x600_20fps")
    page.click("Reconstruct")
    page.wait_text(r"Reconstruction queued", 15)
    jobs = rest(served, "jobs")["items"]
    rec = next(j for j in jobs if j["kind"] == "reconstruct")
    assert rec["config"]["demo_id"] == demo["id"] and rec["config"]["robot"] == "humanoid"
    assert rec["config"]["balance"] is True  # "Balance over the feet", on by default
    page.wait_text(rf"Reconstruction job #{rec['id']}: (queued|running|succeeded)", 10)
    deadline = time.monotonic() + 240
    while True:
        job = rest(served, f"jobs/{rec['id']}")
        if job["status"] in ("succeeded", "failed", "cancelled"):
            break
        assert time.monotonic() < deadline, f"reconstruction still {job['status']}"
        time.sleep(1)
    assert job["status"] == "succeeded", job.get("error") or served.log_tail()
    page.wait_text(rf"Reconstruction job #{rec['id']}: succeeded, 100%", 10)
    demo = rest(served, f"demos/{demo['id']}")
    assert demo["motion_id"], demo
    page.screenshot(shots, "reconstructed")
    phase("reconstruct")

    # Scrub: open the demo; the video frame, the skeleton and the robot follow the timeline
    page.select("Demo", f"#{demo['id']} dancer_600x600_20fps")
    page.click("Open demo")
    motion = rest(served, f"motions/{demo['motion_id']}")
    page.wait_text(rf"Motion: demo dancer_600x600_20fps · robot humanoid · "
                   rf"{motion['frame_count']} frames", 30)
    page.tab("Scrub")
    frame = motion["frame_count"] // 2
    page.set_number("Frame", frame)
    page.wait_text(rf"Frame {frame} / {motion['frame_count'] - 1} .*tracking: person found, "
                   r"mean confidence 0\.\d\d", 20)
    img = page.page.locator('img[src^="blob:"]').first  # the video frame panel
    img.wait_for(timeout=10000)
    wait_until(lambda: img.evaluate("e => e.naturalWidth") == 320, 10, "a 320 px video frame")
    page.screenshot(shots, "scrub")

    # Mark: the right hand at the current frame with a window around it
    page.tab("Mark")
    page.select("Link", "right_hand")
    page.set_number("Window start", frame - 6)
    page.set_number("Window end", frame + 6)
    page.click("Set contact to current frame")
    page.wait_text(rf"Contact at frame {frame} .*window \[{frame - 6}, {frame + 6}\]", 15)
    page.screenshot(shots, "mark")

    # Goal: shape the region
    page.tab("Goal")
    page.set_number("Std x (m)", 0.15)
    page.set_number("Time jitter (s)", 0.1)
    page.wait_text(r"time jitter 0\.1 s .*workspace coverage by the library: \d+\.\d%", 15)
    page.screenshot(shots, "goal")

    # Library: create the skill; the server stores exactly these marks and this goal
    page.tab("Library")
    page.set_text("Skill name", "dance reach")
    page.click("Create skill")
    page.wait_text(r"Skill created", 20)
    skills = rest(served, "skills")["items"]
    sk = next(s for s in skills if s["name"] == "dance reach")
    assert sk["motion_id"] == demo["motion_id"]
    assert sk["interaction"] == {"link": "right_hand", "contact_frame": frame,
                                 "window": [frame - 6, frame + 6]}
    assert sk["goal"]["offset_std"][0] == pytest.approx(0.15)
    assert sk["goal"]["time_jitter_s"] == pytest.approx(0.1)
    page.screenshot(shots, "skill-created")
    phase("skill")

    require_or_skip(importlib.util.find_spec("app.jobkinds.train") is not None,
                    "the train job kind (app/jobkinds/train.py) is not in this build")
    # Train: the example skill with the quick preset
    page.tab("Train")
    train_skill = examples[0]
    page.checkbox(f"#{train_skill['id']} {train_skill['name']}", True)
    page.select("Preset", "quick CPU preview")
    page.click("Launch training")
    page.wait_text(r"Training queued", 20)
    jobs = rest(served, "jobs")["items"]
    tr = next(j for j in jobs if j["kind"] == "train")
    assert tr["skill_ids"] == [train_skill["id"]]
    deadline = time.monotonic() + 300
    while True:
        job = rest(served, f"jobs/{tr['id']}")
        cks = rest(served, f"jobs/{tr['id']}/checkpoints")["items"]
        if job["status"] in ("succeeded", "failed", "cancelled"):
            break
        assert time.monotonic() < deadline, f"training still {job['status']}"
        time.sleep(1)
    assert job["status"] == "succeeded", job.get("error") or served.log_tail()
    assert cks
    page.wait_text(rf"Job #{tr['id']} \(train\) is succeeded, 100% .*{len(cks)} checkpoint", 10)
    page.wait_text(r"Iteration \d+", 10)  # the Train panel's verdict over the job's metrics
    page.screenshot(shots, "train")
    phase("train")

    # Replay: the last checkpoint on the example skill
    page.tab("Replay")
    page.select("Training job", f"#{tr['id']} succeeded")
    last = max(cks, key=lambda c: c["iteration"])
    page.select("Checkpoint", f"#{last['id']} iteration {last['iteration']}")
    page.select("Replay skill", f"#{train_skill['id']} {train_skill['name']}")
    page.click("Sample target")
    page.click("Run rollout")
    page.wait_text(rf"Rollout of checkpoint #{last['id']} on {train_skill['name']}: "
                   r"(success|miss) · .*(imitation error \d+\.\d+ m)", 120)
    rollouts = rest(served, f"checkpoints/{last['id']}/rollouts")["items"]
    assert len(rollouts) == 1 and rollouts[0]["skill_id"] == train_skill["id"]
    page.screenshot(shots, "replay")
    phase("replay")
    viewer_replays_stored_rollout(served, tr["id"], last, rollouts[0])
    phase("viewer replay")

    # evaluation: a small evaluate job and its table
    page.set_number("Episodes", 2)
    page.click("Evaluate checkpoint")
    page.wait_text(r"Evaluation queued", 20)
    ev = next(j for j in rest(served, "jobs")["items"] if j["kind"] == "evaluate")
    assert ev["config"]["checkpoint_id"] == last["id"] and ev["config"]["episodes"] == 2
    page.wait_text(r"skill\tSR\tGSR\ttarget error \(m\)", 180)
    page.wait_text(rf"{train_skill['name']}\t\d\.\d{{3}}\t\d\.\d{{3}}", 5)
    page.screenshot(shots, "evaluation")
    phase("evaluation")

    # Train again, continuing the last checkpoint, under a wall-clock budget
    page.tab("Train")
    page.set_number("Time budget (min)", 5)
    page.select("Start from checkpoint", f"#{last['id']} job #{tr['id']} iteration "
                f"{last['iteration']}")
    page.click("Launch training")
    page.wait_text(rf"from checkpoint #{last['id']}", 20)
    again = next(j for j in rest(served, "jobs")["items"]
                 if j["kind"] == "train" and j["id"] != tr["id"])
    assert again["config"]["init_checkpoint_id"] == last["id"]
    assert again["config"]["max_minutes"] == 5
    deadline = time.monotonic() + 300
    while (again := rest(served, f"jobs/{again['id']}"))["status"] not in (
            "succeeded", "failed", "cancelled"):
        assert time.monotonic() < deadline, f"the continued job is still {again['status']}"
        time.sleep(1)
    assert again["status"] == "succeeded", again.get("error") or served.log_tail()
    assert again["result"]["init_checkpoint_id"] == last["id"]
    assert again["result"]["optimizer"] == "loaded" and not again["result"]["grown"]
    phase("continued training")


def viewer_replays_stored_rollout(studio, job_id: int, ck: dict, stored: dict) -> None:
    """A viewer token may not simulate a rollout but replays the one the coach stored."""
    with studio.client() as c:
        r = c.post("tokens", json={"role": "viewer", "name": "replay viewer"})
        assert r.status_code == 201, r.text
    tab = RawTab(studio.base.replace("http://", "ws://") + "/studio",
                 sign_in(studio.viewer, r.json()["token"]), studio.base)
    try:
        tab.show()
        # the role's controls are set once the tab has its session (a moment after show)
        wait_until(lambda: tab.control("Run rollout")["props"]["disabled"] is True, 30,
                   "a viewer's Run rollout disabled")
        assert tab.control("Replay stored rollout")["props"]["disabled"] is False
        tab.set_value("Training job", f"#{job_id} succeeded")
        time.sleep(0.5)
        tab.set_value("Checkpoint", f"#{ck['id']} iteration {ck['iteration']}")
        time.sleep(0.5)
        options = tab.control("Stored rollout")["props"]["options"]
        label = next((o for o in options if o.startswith(f"#{stored['id']} ")), None)
        assert label is not None, options
        tab.set_value("Stored rollout", label)
        time.sleep(0.5)
        tab.click("Replay stored rollout")
        tab.wait_markdown(rf"Replaying stored rollout #{stored['id']} of checkpoint "
                          rf"#{ck['id']} on .*: \*\*(success|miss)\*\*", 30)
        # the replayed robot moves frame by frame, as the coach's did
        def hand_positions() -> int:
            return len(tab.positions_of("/replay/robot/right_hand")
                       | tab.positions_of("/replay/robot/left_hand"))

        wait_until(lambda: hand_positions() >= min(10, stored["frames"]), 60,
                   "the stored rollout played")
        assert not [n for n in tab.notifications() if "read-only" in n]
        assert len(rest(studio, f"checkpoints/{ck['id']}/rollouts")["items"]) == 1
    finally:
        tab.close()
