"""POST /motions/{id}/mend on a live server (SQLite and PostgreSQL): a reconstructed motion
(its keypoint track and motion uploaded by a worker, as the reconstruct job does) trimmed,
smoothed and re-solved with a foot marked planted by hand; each edit a new motion whose meta
names what it was mended from, the old one unchanged; bad edits a 422 naming the field."""

from __future__ import annotations

import io
import json

import httpx
import pytest

from skills.retarget import retarget
from skills.robots import get_robot
from tests.helpers import StudioServer, problem
from tests.test_contacts import walk
from tests.test_mend import _missed_stance


@pytest.fixture(scope="module")
def clip() -> dict:
    """A walk whose left stance a..b the detector misses, and its retargeted motion."""
    robot = get_robot("humanoid")
    track, truth = walk(seconds=3.0)
    bad, a, b = _missed_stance(track, truth)
    buf = io.BytesIO()
    bad.save(buf)
    motion = retarget(bad, robot).motion
    return {"track": buf.getvalue(), "motion": motion.to_bytes(), "a": a, "b": b,
            "frames": motion.num_frames}


def _reconstructed(server: StudioServer, clip: dict) -> dict:
    """A motion uploaded by a (hand-driven) worker next to its ``keypoints`` artifact."""
    with server.client("worker") as w, server.client("coach") as c:
        wid = w.post("worker/register", json={"name": "mend", "kinds": ["test_files"]}).json()[
            "id"]
        job = c.post("jobs", json={"kind": "test_files", "config": {}}).json()
        for _ in range(50):  # older queued jobs of that kind may come first
            got = w.post("worker/claim", json={"worker_id": wid, "kinds": ["test_files"]}
                         ).json()["job"]
            if got["id"] == job["id"]:
                break
            w.post(f"worker/jobs/{got['id']}/finish",
                   json={"worker_id": wid, "status": "failed", "error": "cleanup"})
        up = w.post(f"worker/jobs/{job['id']}/artifacts",
                    data={"worker_id": str(wid), "kind": "keypoints"},
                    files={"file": ("walk_keypoints.npz", clip["track"])})
        assert up.status_code == 201, up.text
        up = w.post(f"worker/jobs/{job['id']}/artifacts",
                    data={"worker_id": str(wid), "kind": "motion", "name": "walk (humanoid)",
                          "meta": json.dumps({"report": {"plausibility": {"verdict": "no"}}})},
                    files={"file": ("walk.npz", clip["motion"])})
        assert up.status_code == 201, up.text
        w.post(f"worker/jobs/{job['id']}/finish", json={"worker_id": wid, "status": "succeeded"})
        return c.get(f"motions/{up.json()['id']}").json()


def test_mend_chain_over_rest(server: StudioServer, clip: dict) -> None:
    src = _reconstructed(server, clip)
    a, b, T = clip["a"], clip["b"], clip["frames"]
    with server.client("coach") as c:
        file_before = c.get(f"motions/{src['id']}/file").content
        r = c.post(f"motions/{src['id']}/mend", json={"op": "trim", "first": 10, "last": 80})
        assert r.status_code == 201, r.text
        trimmed = r.json()
        assert trimmed["id"] != src["id"] and trimmed["frame_count"] == 71
        assert trimmed["name"] == f"{src['name']} (trimmed 10-80)"
        assert trimmed["job_id"] == src["job_id"] and trimmed["demo_id"] == src["demo_id"]
        assert trimmed["meta"]["mended_from"] == src["id"]
        assert trimmed["meta"]["edits"] == [{"op": "trim", "first": 10, "last": 80}]
        assert trimmed["meta"]["track_first_frame"] == 10
        assert trimmed["report"]["plausibility"]["frames"] == 71
        assert trimmed["report_before"]["plausibility"]["frames"] == T
        assert r.headers["location"].endswith(f"/motions/{trimmed['id']}")
        assert c.get(f"motions/{trimmed['id']}").json()["meta"] == trimmed["meta"]

        # the missed stance, marked planted by hand on the trimmed motion and re-solved
        lo, hi = a - 10, b - 10
        r = c.post(f"motions/{trimmed['id']}/mend", json={
            "op": "resolve", "first": lo - 8, "last": hi + 8,
            "contacts": [{"first": lo, "last": hi, "foot": "left", "state": "planted"}]})
        assert r.status_code == 201, r.text
        fixed = r.json()
        assert fixed["meta"]["mended_from"] == trimmed["id"]
        assert [e["op"] for e in fixed["meta"]["edits"]] == ["trim", "resolve"]
        assert fixed["meta"]["contact_overrides"] == [
            {"first": a, "last": b, "foot": "left", "state": "planted"}]
        before, after = fixed["report_before"], fixed["report"]
        assert after["contact_frames"][0] >= before["contact_frames"][0] + (hi - lo + 1)
        assert after["foot_skating_planted_mm_per_frame"] != before[
            "foot_skating_planted_mm_per_frame"]
        assert "mean_keypoint_error_m" in after and "verdict" in after["plausibility"]

        r = c.post(f"motions/{fixed['id']}/mend",
                   json={"op": "smooth", "first": 20, "last": 50, "window_s": 0.3})
        assert r.status_code == 201, r.text
        assert r.json()["name"] == f"{fixed['name']} (smoothed 20-50)"
        assert r.json()["report"] != fixed["report"]
        assert c.get(f"motions/{src['id']}/file").content == file_before  # the old one kept

        # a range played 1.5 times as slowly: longer, and no longer re-solvable
        r = c.post(f"motions/{fixed['id']}/mend",
                   json={"op": "retime", "first": 20, "last": 50, "factor": 1.5})
        assert r.status_code == 201, r.text
        slow = r.json()
        assert slow["name"] == f"{fixed['name']} (retimed 20-50)"
        assert fixed["frame_count"] + 8 <= slow["frame_count"] <= fixed["frame_count"] + 15
        assert slow["meta"]["retimed"] is True
        assert len(slow["meta"]["track_frames"]) == slow["frame_count"]
        p = problem(c.post(f"motions/{slow['id']}/mend",
                           json={"op": "resolve", "first": 0, "last": 10}), 422)
        assert "retimed" in p["detail"]

        # an imported motion has no keypoint track: no re-solve, but trim and smooth
        imported = c.post("demos", data={"format": "npz", "robot": "humanoid"},
                          files={"file": ("m.npz", clip["motion"])}).json()["motion_id"]
        p = problem(c.post(f"motions/{imported}/mend",
                           json={"op": "resolve", "first": 0, "last": 10}), 422)
        assert "no keypoint track" in p["detail"]
        assert c.post(f"motions/{imported}/mend",
                      json={"op": "smooth", "first": 0, "last": 30}).status_code == 201
        # ... and a foot put on the floor by hand (Mark planted without a track)
        r = c.post(f"motions/{imported}/mend",
                   json={"op": "plant", "first": 10, "last": 30, "foot": "left"})
        assert r.status_code == 201, r.text
        planted = r.json()
        assert planted["name"].endswith("(planted left 10-30)"), planted["name"]
        assert planted["meta"]["edits"][-1] == {"op": "plant", "first": 10, "last": 30,
                                                "foot": "left"}
        assert "foot_skating_mm_per_frame" in planted["report"]

        url = f"motions/{src['id']}/mend"
        for body, field in (
                ({"op": "trim", "first": 50, "last": 10}, "last"),
                ({"op": "trim", "first": 0, "last": T}, "last"),
                ({"op": "trim", "first": T, "last": T + 1}, "first"),
                ({"op": "stretch", "first": 0, "last": 10}, "op"),
                ({"op": "trim", "first": "0", "last": 10}, "first"),
                ({"op": "trim", "first": 0, "last": 10, "bogus": 1}, "bogus"),
                ({"op": "smooth", "first": 0, "last": 10, "window_s": 0}, "window_s"),
                ({"op": "retime", "first": 0, "last": 10}, "factor"),
                ({"op": "retime", "first": 0, "last": 10, "factor": 8}, "factor"),
                ({"op": "retime", "first": 0, "last": 10, "factor": "slow"}, "factor"),
                ({"op": "trim", "first": 0, "last": 10, "factor": 2}, "factor"),
                ({"op": "trim", "first": 0, "last": 10, "window_s": 0.2}, "window_s"),
                ({"op": "trim", "first": 0, "last": 10, "contacts": [
                    {"first": 0, "last": 5, "foot": "left", "state": "planted"}]}, "contacts"),
                ({"op": "resolve", "first": 10, "last": 20, "contacts": [
                    {"first": 0, "last": 5, "foot": "left", "state": "planted"}]}, "contacts"),
                ({"op": "resolve", "first": 0, "last": 20, "contacts": [
                    {"first": 0, "last": 5, "foot": "middle", "state": "planted"}]}, "foot"),
                ({"op": "plant", "first": 0, "last": 20}, "foot"),
                ({"op": "plant", "first": 0, "last": 20, "foot": "middle"}, "foot"),
                ({"op": "trim", "first": 0, "last": 20, "foot": "left"}, "foot")):
            p = problem(c.post(url, json=body), 422)
            assert field in p["detail"], (body, p["detail"])
        problem(c.post("motions/999999/mend", json={"op": "trim", "first": 0, "last": 5}), 404)
        listed = {m["id"] for m in c.get("motions", params={"limit": 200}).json()["items"]}
    with server.client(server.token("viewer")) as v:
        problem(v.post(url, json={"op": "trim", "first": 0, "last": 10}), 403)
    with httpx.Client(base_url=server.api) as anon:
        problem(anon.post(url, json={"op": "trim", "first": 0, "last": 10}), 401)
    with server.client("coach") as c:  # nothing was stored by the refused edits
        assert {m["id"] for m in c.get("motions", params={"limit": 200}).json()["items"]} == (
            listed)
