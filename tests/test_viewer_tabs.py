"""Two browser tabs on a real `studio serve`: each keeps its own view, and each sees changes
made by the other tab or through the REST API within a second or two."""

from __future__ import annotations

import time

import pytest

from tests.browser import browser, shots  # noqa: F401  (pytest fixtures)
from tests.viewer_env import serve_studio, swing_motion

pytestmark = pytest.mark.browser


@pytest.fixture
def served(tmp_path):
    s = serve_studio(tmp_path / "studio-data", workers=0)
    yield s
    s.stop()


def upload_motion(served, tmp_path, name: str) -> dict:
    path = tmp_path / f"{name}.npz"
    swing_motion().save(path)
    with served.client() as c, open(path, "rb") as f:
        r = c.post("demos", files={"file": (path.name, f, "application/octet-stream")},
                   data={"name": name, "format": "npz", "robot": "humanoid"})
    assert r.status_code == 201, r.text
    return r.json()


def test_two_tabs_see_each_other_and_rest(served, browser, shots, tmp_path):  # noqa: F811
    demo = upload_motion(served, tmp_path, "swing a")
    a = browser.open_studio(served.viewer, served.admin_token)
    b = browser.open_studio(served.viewer, served.admin_token)
    # a change through REST shows up in both open tabs
    a.wait_text(r"swing a", 10)
    b.wait_text(r"swing a", 10)

    # tab A opens the motion and scrubs; tab B keeps its own (empty) view
    a.select("Motion", f"#{demo['motion_id']} swing a (humanoid)")
    a.click("Open motion")
    a.wait_text(r"Motion: .*swing a", 30)
    a.tab("Scrub")
    a.set_number("Frame", 12)
    a.wait_text(r"Frame 12 / 59", 10)
    assert "Motion: none loaded" in b.text()

    # tab A creates a skill; tab B's library lists it without a reload
    a.tab("Mark")
    a.select("Link", "right_hand")
    a.click("Set contact to current frame")
    a.wait_text(r"Contact at frame 12", 15)
    a.tab("Library")
    a.set_text("Skill name", "tab skill")
    a.click("Create skill")
    a.wait_text(r"Skill created", 15)
    b.tab("Library")
    t0 = time.monotonic()
    b.wait_text(r"tab skill\thumanoid\tright_hand", 5)
    assert time.monotonic() - t0 < 3.0
    with served.client() as c:
        skills = c.get("skills").json()["items"]
    mine = [s for s in skills if s["name"] == "tab skill"]
    assert len(mine) == 1 and mine[0]["interaction"]["contact_frame"] == 12

    # a rename through REST reaches both tabs within two seconds
    sid = mine[0]["id"]
    r = served.client().patch(f"skills/{sid}", json={"name": "renamed by rest"})
    assert r.status_code == 200, r.text
    t0 = time.monotonic()
    b.wait_text(r"renamed by rest", 5)
    a.wait_text(r"renamed by rest", 5)
    assert time.monotonic() - t0 < 3.0
    a.screenshot(shots, "tab-a")
    b.screenshot(shots, "tab-b")

    # a training job launched in tab A (no worker: it stays queued) is cancelled in tab B
    a.tab("Train")
    a.checkbox(f"#{sid} renamed by rest", True)
    a.select("Preset", "full")
    a.click("Launch training")
    a.wait_text(r"Training queued", 15)
    job = served.client().get("jobs").json()["items"][0]
    assert job["kind"] == "train" and job["status"] == "queued" and job["skill_ids"] == [sid]
    assert job["config"]["iterations"] == 3000
    b.tab("Train")
    # no worker runs: the job table says why it waits, and that no worker has it
    b.wait_text(rf"#{job['id']}\ttrain\tqueued: waiting, no live worker: none has been seen "
                r"within the lease \(start studio worker\)\t—\t0%", 5)
    b.select("Job", f"#{job['id']} train · queued")
    b.click("Cancel job")
    b.wait_text(r"Cancel requested", 10)
    assert served.client().get(f"jobs/{job['id']}").json()["status"] == "cancelled"
    a.wait_text(rf"#{job['id']}\ttrain\tcancelled", 5)
    b.screenshot(shots, "cancelled")
