"""Jobs API on SQLite and PostgreSQL: create, validate, list/paginate, run, metrics, SSE,
cancel, checkpoints and artifacts uploaded by a real worker."""

from __future__ import annotations

import json

import httpx

from tests.helpers import problem


def _create(c: httpx.Client, kind: str = "test_echo", **config) -> dict:  # type: ignore[no-untyped-def]
    r = c.post("jobs", json={"kind": kind, "config": config})
    assert r.status_code == 202, r.text
    return r.json()


def test_job_runs_on_worker_with_progress_and_metrics(server, start_worker) -> None:
    with server.client("coach") as c:
        job = _create(c, value=42, sleep_s=0.3, steps=3)
        assert job["status"] == "queued" and job["attempts"] == 0
        assert job["config"] == {"value": 42, "sleep_s": 0.3, "steps": 3, "fail": None,
                                 "ignore_cancel": False, "mark_dir": None,
                                 "report": True}
        start_worker(server, kinds=["test_echo", "test_files", "test_crash"])
        done = server.wait_job(job["id"])
        assert done["status"] == "succeeded", done
        assert done["result"]["value"] == 42 and done["result"]["workdir_exists"] is True
        assert done["progress"] == 1.0 and done["attempts"] == 1
        assert done["started_at"] and done["finished_at"] and done["worker"]
        assert [h["outcome"] for h in done["history"]] == ["succeeded"]
        m = c.get(f"jobs/{job['id']}/metrics").json()["items"]
        assert [x["iteration"] for x in m] == [0, 1, 2]
        assert m[1]["values"] == {"step": 1.0, "value": 42.0}
        after = c.get(f"jobs/{job['id']}/metrics", params={"after": 1}).json()["items"]
        assert [x["iteration"] for x in after] == [2]


def test_failed_and_crashed_jobs_report_reason(server, start_worker) -> None:
    with server.client("coach") as c:
        failing = _create(c, fail="target out of reach")
        segv = _create(c, "test_crash", how="segv")
        bug = _create(c, "test_crash", how="raise")
        exited = _create(c, "test_crash", how="exit")
        ok = _create(c, value=1)
        start_worker(server, kinds=["test_echo", "test_crash"])
        assert server.wait_job(failing["id"])["error"] == "target out of reach"
        assert server.wait_job(segv["id"])["error"] == "job process was killed by SIGSEGV"
        err = server.wait_job(bug["id"])["error"]
        assert err.startswith("ZeroDivisionError: the handler divided by zero"), err
        assert "exited with code 3" in server.wait_job(exited["id"])["error"]
        # the worker survived the crashes and still runs jobs
        assert server.wait_job(ok["id"])["status"] == "succeeded"


def test_checkpoints_and_artifacts_from_worker(server, start_worker) -> None:
    with server.client("coach") as c:
        job = _create(c, "test_files", payload="weights v1")
        start_worker(server, kinds=["test_files"])
        done = server.wait_job(job["id"])
        assert done["status"] == "succeeded", done
        res = done["result"]
        assert res["resume_from"] is None
        ck = res["checkpoint"]
        assert ck["iteration"] == 7 and res["latest"]["id"] == ck["id"]
        lst = c.get(f"jobs/{job['id']}/checkpoints").json()
        assert [x["id"] for x in lst["items"]] == [ck["id"]] and lst["next"] is None
        assert c.get(f"checkpoints/{ck['id']}").json()["job_id"] == job["id"]
        f = c.get(f"checkpoints/{ck['id']}/file")
        assert f.status_code == 200 and f.content == b"weights v1"
        arts = c.get(f"jobs/{job['id']}/artifacts").json()["items"]
        assert [(a["kind"], a["name"]) for a in arts] == [("report", "report.json")]
        assert c.get(f"artifacts/{arts[0]['id']}/file").json() == {"ok": True}
        assert c.get("artifacts", params={"kind": "report", "job_id": job["id"]}).json()[
            "items"][0]["id"] == arts[0]["id"]
        problem(c.get("checkpoints/999999"), 404)
        problem(c.get("checkpoints/999999/file"), 404)
        problem(c.get("artifacts/999999"), 404)
        problem(c.get("jobs/999999/checkpoints"), 404)
        problem(c.get("jobs/999999/artifacts"), 404)


def test_sse_streams_status_and_metrics_until_final(server, start_worker) -> None:
    with server.client("coach") as c:
        job = _create(c, value=3, sleep_s=1.0, steps=4)
        start_worker(server, kinds=["test_echo"])
        events: list[tuple[str, object]] = []
        with c.stream("GET", f"jobs/{job['id']}/events", timeout=60) as r:
            assert r.status_code == 200
            assert r.headers["content-type"].startswith("text/event-stream")
            event = None
            for line in r.iter_lines():
                if line.startswith("event: "):
                    event = line[7:]
                elif line.startswith("data: "):
                    events.append((event, json.loads(line[6:])))
        kinds = [e for e, _ in events]
        assert kinds[0] == "status" and kinds[-1] == "end"
        assert events[-1][1] == {"status": "succeeded"}
        statuses = [d["status"] for e, d in events if e == "status"]
        assert "running" in statuses and statuses[-1] == "succeeded"
        iters = [m["iteration"] for e, d in events if e == "metrics" for m in d]
        assert iters == [0, 1, 2, 3]
        problem(c.get("jobs/999999/events"), 404)


def test_cancel_queued_and_finished(server) -> None:
    with server.client("coach") as c:
        job = _create(c, "test_echo", value=9)
        r = c.post(f"jobs/{job['id']}/cancel")
        assert r.status_code == 200 and r.json()["status"] == "cancelled"
        assert c.get(f"jobs/{job['id']}").json()["status"] == "cancelled"
        problem(c.post(f"jobs/{job['id']}/cancel"), 409)
        problem(c.post("jobs/999999/cancel"), 404)


def test_job_validation_changes_nothing(server) -> None:
    with server.client("coach") as c:
        before = c.get("jobs", params={"limit": 1}).json()["items"]
        bad = [
            {"kind": "no_such_kind", "config": {}},
            {"kind": "test_echo", "config": {"value": 10**9}},
            {"kind": "test_echo", "config": {"sleep_s": 1e300}},
            {"kind": "test_echo", "config": {"unknown_field": 1}},
            {"kind": "test_echo", "config": {"value": "NaN"}},
            {"kind": "test_echo", "config": []},
            {"kind": "test_echo", "skill_ids": [0]},
            {"kind": "test_echo", "skill_ids": [2**40]},
            {"kind": "", "config": {}},
            {"kind": "test_echo", "extra": 1},
            {"kind": "test_echo", "config": {"fail": "a\u0000b"}},
        ]
        for body in bad:
            problem(c.post("jobs", json=body), 422)
        for raw in (b'{"kind": "test_echo", "config": {"value": NaN}}',
                    b'{"kind": "test_echo", "config": {"sleep_s": Infinity}}'):
            r = c.post("jobs", content=raw, headers={"content-type": "application/json"})
            assert r.status_code in (400, 422), r.text
            problem(r, r.status_code)
        problem(c.post("jobs", content=b'{"kind": ', headers={"content-type":
                                                              "application/json"}), 400)
        problem(c.post("jobs", content=b"not json", headers={"content-type":
                                                             "application/json"}), 400)
        # a JSON body too large to be read into memory: 413, declared or streamed
        huge = b'{"kind": "test_echo", "config": {"fail": "' + b"x" * (17 * 1024 * 1024) + b'"}}'
        problem(c.post("jobs", content=huge, headers={"content-type": "application/json"}), 413)
        r = c.post("jobs", content=iter([huge[i:i + 1 << 20] for i in range(0, len(huge),
                                                                             1 << 20)]),
                   headers={"content-type": "application/json"})
        problem(r, 413)
        after = c.get("jobs", params={"limit": 1}).json()["items"]
        assert [j["id"] for j in after] == [j["id"] for j in before]


def test_list_pagination_and_filters(server) -> None:
    with server.client("coach") as c:
        ids = [_create(c, value=i)["id"] for i in range(5)]
        for jid in ids:
            c.post(f"jobs/{jid}/cancel")
        seen: list[int] = []
        cursor = None
        while True:
            params = {"limit": 2, "kind": "test_echo", "status": "cancelled"}
            if cursor:
                params["cursor"] = cursor
            page = c.get("jobs", params=params).json()
            assert len(page["items"]) <= 2
            seen += [j["id"] for j in page["items"]]
            cursor = page["next"]
            if cursor is None:
                break
        assert seen == sorted(seen, reverse=True) and set(ids) <= set(seen)
        assert len(seen) == len(set(seen))
        problem(c.get("jobs", params={"limit": 0}), 422)
        problem(c.get("jobs", params={"limit": 201}), 422)
        problem(c.get("jobs", params={"cursor": "abc"}), 422)
        problem(c.get("jobs/0"), 422)
        problem(c.get("jobs/99999999999999999999"), 422)
        problem(c.get("jobs/abc"), 422)
        problem(c.get("jobs/999999"), 404)
        problem(c.get("jobs/1/metrics", params={"after": "x"}), 422)


def test_worker_uploads_motion_linked_to_demo(server, start_worker) -> None:  # type: ignore[no-untyped-def]
    """kind "motion" artifacts are validated .npz motions; meta.demo_id links the demo."""
    import numpy as np

    from skills.kinematics import motion_from_qpos
    from skills.robots import get_robot

    robot = get_robot("humanoid")
    T, J = 10, len(robot.joint_names)
    m = motion_from_qpos(robot, 20.0, np.tile([0, 0, 1.0], (T, 1)),
                         np.tile([1.0, 0, 0, 0], (T, 1)), np.zeros((T, J)))
    with server.client("coach") as c:
        demo = c.post("demos", data={"format": "npz", "robot": "humanoid"},
                      files={"file": ("m.npz", m.to_bytes())}).json()
        src = demo["motion_id"]
        job = _create(c, "test_files", motion_id=src, demo_id=demo["id"])
        start_worker(server, kinds=["test_files"])
        done = server.wait_job(job["id"])
        assert done["status"] == "succeeded", done
        new = done["result"]["motion"]
        assert new["kind"] == "motion" and new["id"] != src and new["job_id"] == job["id"]
        assert new["demo_id"] == demo["id"] and new["report"] == {"copied_from": src}
        assert done["result"]["motion_meta"]["id"] == src
        linked = c.get(f"demos/{demo['id']}").json()
        assert linked["motion_id"] == new["id"] and linked["status"] == "ready"
        assert c.get(f"motions/{new['id']}/file").content == c.get(f"motions/{src}/file").content
