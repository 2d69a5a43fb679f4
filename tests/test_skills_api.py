"""/skills through the real server (SQLite and PostgreSQL): create with the nominal interaction
computed from an uploaded motion, list/paginate, get, patch, delete; refusals name the field.
The motion is the bundled keyframed kick, uploaded as an .npz demo. About 10 s per database.
"""

from __future__ import annotations

import httpx
import numpy as np
import pytest

from skills.examples import get_example
from tests.helpers import problem


@pytest.fixture(scope="module")
def kick_npz() -> bytes:
    return get_example("example-kick").motion().to_bytes()


def _upload(c: httpx.Client, data: bytes, name: str) -> int:
    r = c.post("demos", files={"file": (f"{name}.npz", data, "application/octet-stream")},
               data={"name": name, "format": "npz", "robot": "humanoid"})
    assert r.status_code == 201, r.text
    return r.json()["motion_id"]


def _body(motion_id: int, name: str, **extra) -> dict:  # type: ignore[no-untyped-def]
    return {"name": name, "motion_id": motion_id,
            "interaction": {"link": "right_foot", "contact_frame": 75, "window": [73, 77]},
            "goal": {"offset_std": [0.05, 0.05, 0.02], "cone_deg": 12.0}, **extra}


def test_skill_crud_and_refusals(server, kick_npz) -> None:  # type: ignore[no-untyped-def]
    suffix = server.dialect
    with server.client("coach") as c:
        motion_id = _upload(c, kick_npz, f"kick-{suffix}")
        r = c.post("skills", json=_body(motion_id, f"kick-{suffix}"))
        assert r.status_code == 201, r.text
        skill = r.json()
        assert skill["robot"] == "humanoid" and skill["motion_id"] == motion_id
        assert skill["interaction"] == {"link": "right_foot", "contact_frame": 75,
                                        "window": [73, 77]}
        assert skill["goal"]["offset_std"] == [0.05, 0.05, 0.02]
        assert skill["goal"]["confidence"] == 0.95 and skill["goal"]["time_jitter_s"] == 0.05
        assert skill["object"] == {"kind": "none"}
        nom = skill["nominal"]
        expect = get_example("example-kick").skill().nominal
        np.testing.assert_allclose(nom["position"], expect.position, atol=1e-4)
        np.testing.assert_allclose(nom["direction"], expect.direction, atol=1e-3)
        assert nom["frame"] == 75 and nom["time_s"] == pytest.approx(1.5)
        sid = skill["id"]
        assert c.get(f"skills/{sid}").json()["nominal"] == nom

        # refusals, each naming the field, nothing stored
        bad = [
            ({"interaction": {"link": "racket_sweet_spot", "contact_frame": 75,
                              "window": [73, 77]}}, "interaction.link"),
            ({"interaction": {"link": "right_foot", "contact_frame": 75, "window": [73, 900]}},
             "interaction.window"),
            ({"interaction": {"link": "right_foot", "contact_frame": 90, "window": [73, 77]}},
             "interaction.contact_frame"),
            ({"goal": {"offset_std": [0.1, -0.1, 0.1]}}, "goal.offset_std"),
            ({"goal": {"cone_deg": 181}}, "goal.cone_deg"),
            ({"object": {"kind": "ball"}}, "object.radius"),
            ({"motion_id": 999999}, "motion_id"),
        ]
        for extra, field in bad:
            body = {**_body(motion_id, f"bad-{suffix}"), **extra}
            p = problem(c.post("skills", json=body), 422)
            assert field in p["detail"], (field, p)
        p = problem(c.post("skills", content=b'{"name": "x", "motion_id": 1, "interaction": '
                           b'{"link": "right_foot", "contact_frame": 75, "window": [73, 77]},'
                           b' "goal": {"offset_std": [NaN, 0.1, 0.1]}}',
                           headers={"content-type": "application/json"}), 422)
        assert "offset_std" in p["detail"] or "offset_std" in str(p)
        problem(c.post("skills", json=_body(motion_id, f"kick-{suffix}")), 409)
        names = [s["name"] for s in c.get("skills", params={"limit": 200}).json()["items"]]
        assert f"bad-{suffix}" not in names

        # patch: nested merge, nominal recomputed, refusal leaves the skill untouched
        r = c.patch(f"skills/{sid}", json={"interaction": {"contact_frame": 76},
                                           "goal": {"cone_deg": 20}})
        assert r.status_code == 200, r.text
        patched = r.json()
        assert patched["interaction"]["contact_frame"] == 76
        assert patched["goal"]["cone_deg"] == 20 and patched["goal"]["offset_std"] == \
            [0.05, 0.05, 0.02]
        assert patched["nominal"]["frame"] == 76 and patched["nominal"]["position"] != \
            nom["position"]
        problem(c.patch(f"skills/{sid}", json={"goal": {"offset_std": [0, 0, -1]}}), 422)
        assert c.get(f"skills/{sid}").json()["goal"]["cone_deg"] == 20

        # pagination
        ids = [sid]
        for i in range(3):
            r = c.post("skills", json=_body(motion_id, f"kick-{suffix}-{i}"))
            assert r.status_code == 201, r.text
            ids.append(r.json()["id"])
        seen, cursor = [], None
        while True:
            params = {"limit": 2, "robot": "humanoid"}
            if cursor:
                params["cursor"] = cursor
            page = c.get("skills", params=params).json()
            seen += [s["id"] for s in page["items"]]
            cursor = page["next"]
            if not cursor:
                break
        assert set(ids) <= set(seen) and len(seen) == len(set(seen))
        problem(c.get("skills", params={"cursor": "nope"}), 422)

        # delete; a skill used by an unfinished job cannot go
        job = c.post("jobs", json={"kind": "test_echo", "skill_ids": [ids[1]],
                                   "config": {"value": 1}})
        if job.status_code == 202 and job.json()["status"] in ("queued", "running"):
            problem(c.delete(f"skills/{ids[1]}"), 409)
            c.post(f"jobs/{job.json()['id']}/cancel")
        assert c.delete(f"skills/{sid}").status_code == 204
        problem(c.get(f"skills/{sid}"), 404)
        problem(c.delete(f"skills/{sid}"), 404)
        problem(c.patch(f"skills/{sid}", json={"goal": {"cone_deg": 5}}), 404)
    with server.client("worker") as w:
        assert w.get(f"skills/{ids[2]}").status_code == 200
        problem(w.post("skills", json=_body(motion_id, "worker-made")), 403)
    with server.client(None) as anon:
        problem(anon.get("skills"), 401)
