"""Demos, motions and uploads on SQLite and PostgreSQL: motion files (npz, G1 CSV), videos
(probe, frames, original file, reconstruct job), and bad uploads that must leave nothing."""

from __future__ import annotations

import io
from pathlib import Path

import httpx
import numpy as np
import pytest

from skills.motion import Motion
from tests.helpers import StudioServer, problem, require_or_skip, shared_file


@pytest.fixture(scope="module")
def motion_bytes() -> bytes:
    """A real humanoid motion (bodies from MuJoCo): a slow arm raise over 20 frames."""
    from skills.kinematics import motion_from_qpos
    from skills.robots import get_robot

    robot = get_robot("humanoid")
    T = 20
    J = len(robot.joint_names)
    root_pos = np.tile([0.0, 0.0, 1.0], (T, 1))
    root_quat = np.tile([1.0, 0.0, 0.0, 0.0], (T, 1))
    joint_pos = np.zeros((T, J))
    joint_pos[:, 0] = np.linspace(0, 0.3, T)
    m = motion_from_qpos(robot, 30.0, root_pos, root_quat, joint_pos, meta={"src": "test"})
    return m.to_bytes()


def _blob_files(server: StudioServer) -> set[Path]:
    root = server.data_dir / "blobs"
    return {p for p in root.rglob("*") if p.is_file() and "tmp" not in p.relative_to(root).parts}


def _tmp_files(server: StudioServer) -> list[Path]:
    tmp = server.data_dir / "blobs" / "tmp"
    return sorted(tmp.iterdir()) if tmp.exists() else []


def _last_demo(c: httpx.Client) -> int:
    items = c.get("demos", params={"limit": 1}).json()["items"]
    return items[0]["id"] if items else 0


def test_npz_motion_upload_roundtrip(server: StudioServer, motion_bytes: bytes) -> None:
    with server.client("coach") as c:
        r = c.post("demos", data={"name": "arm raise", "robot": "humanoid", "format": "npz"},
                   files={"file": ("raise.npz", motion_bytes)})
        assert r.status_code == 201, r.text
        demo = r.json()
        assert demo["kind"] == "motion" and demo["status"] == "ready"
        assert demo["frame_count"] == 20 and demo["fps"] == 30.0 and demo["motion_id"]
        assert demo["name"] == "arm raise" and demo["filename"] == "raise.npz"
        assert c.get(f"demos/{demo['id']}").json() == demo
        assert c.get(f"demos/{demo['id']}/file").content == motion_bytes
        meta = c.get(f"motions/{demo['motion_id']}").json()
        assert meta["robot"] == "humanoid" and meta["frame_count"] == 20
        assert meta["demo_id"] == demo["id"]
        got = Motion.load(io.BytesIO(c.get(f"motions/{demo['motion_id']}/file").content))
        ref = Motion.load(io.BytesIO(motion_bytes))
        assert got.joint_names == ref.joint_names
        np.testing.assert_allclose(got.body_pos_w, ref.body_pos_w, atol=1e-6)
        listed = c.get("motions", params={"robot": "humanoid"}).json()["items"]
        assert demo["motion_id"] in [m["id"] for m in listed]
        kinds = {d["kind"] for d in c.get("demos", params={"kind": "motion"}).json()["items"]}
        assert kinds == {"motion"}
        # a motion demo has no frames and cannot be reconstructed
        problem(c.get(f"demos/{demo['id']}/frames/0"), 409)
        problem(c.post(f"demos/{demo['id']}/reconstruct", json={"robot": "humanoid"}), 409)
        # delete
        assert c.delete(f"demos/{demo['id']}").status_code == 204
        problem(c.get(f"demos/{demo['id']}"), 404)
        assert c.get(f"motions/{demo['motion_id']}").json()["demo_id"] is None


def test_g1_csv_import(server: StudioServer) -> None:
    from skills.robots import list_robots

    g1 = next(r for r in list_robots() if r["name"] == "g1")
    require_or_skip(g1["available"], f"G1 MJCF unavailable: {g1['reason']} (install mjlab "
                    "--no-deps or set STUDIO_G1_MJCF)")
    path = shared_file("g1/throw_g1_30fps.csv")
    with server.client("coach") as c:
        r = c.post("demos", data={"name": "throw", "robot": "g1", "format": "g1_csv",
                                  "fps": "30"}, files={"file": (path.name, path.read_bytes())})
        assert r.status_code == 201, r.text
        demo = r.json()
        assert demo["robot"] == "g1" and demo["frame_count"] == 175
        m = c.get(f"motions/{demo['motion_id']}").json()
        assert m["robot"] == "g1" and m["fps"] == 30.0
        # checked for a floating base as a video's motion is, stored with the motion
        check = m["meta"]["plausibility"]
        assert check["verdict"] == "no" and check["frames_failing"], check
        assert any("hovers" in h and "Mark planted" in h for h in check["hints"]), check
        assert m["report"]["plausibility"]["verdict"] == "no"
        robots = c.get("robots").json()["items"]
        assert {"humanoid", "g1"} <= {x["name"] for x in robots}


def test_video_upload_frames_and_reconstruct(server: StudioServer) -> None:
    path = shared_file("video/dancer_600x600_20fps.mp4")
    data = path.read_bytes()
    with server.client("coach") as c:
        r = c.post("demos", data={"name": "dancer"}, files={"file": (path.name, data)})
        assert r.status_code == 201, r.text
        demo = r.json()
        assert demo["kind"] == "video" and demo["frame_count"] == 102 and demo["fps"] == 20
        assert (demo["width"], demo["height"]) == (600, 600) and demo["motion_id"] is None
        assert c.get(f"demos/{demo['id']}/file").content == data
        f0 = c.get(f"demos/{demo['id']}/frames/0")
        assert f0.status_code == 200 and f0.headers["content-type"] == "image/jpeg"
        assert f0.content[:2] == b"\xff\xd8"
        small = c.get(f"demos/{demo['id']}/frames/101", params={"width": 120})
        import cv2

        img = cv2.imdecode(np.frombuffer(small.content, np.uint8), cv2.IMREAD_COLOR)
        assert img.shape[:2] == (120, 120)
        problem(c.get(f"demos/{demo['id']}/frames/102"), 404)
        problem(c.get(f"demos/{demo['id']}/frames/-1"), 404)
        problem(c.get(f"demos/{demo['id']}/frames/0", params={"width": 0}), 422)
        problem(c.get("demos/999999/frames/0"), 404)
        job = c.post(f"demos/{demo['id']}/reconstruct", json={"robot": "humanoid"})
        assert job.status_code == 202, job.text
        body = job.json()
        assert body["kind"] == "reconstruct" and body["config"]["demo_id"] == demo["id"]
        assert c.post(f"jobs/{body['id']}/cancel").json()["status"] == "cancelled"
        problem(c.post(f"demos/{demo['id']}/reconstruct", json={"robot": "humanoid",
                                                                "bogus": 1}), 422)
        problem(c.post(f"demos/{demo['id']}/reconstruct", json={"robot": "humanoid",
                                                                "demo_id": 1234567}), 422)
        problem(c.post("demos/999999/reconstruct", json={"robot": "humanoid"}), 404)


def _refused(server: StudioServer, c: httpx.Client, status: int, **kwargs) -> dict:  # type: ignore[no-untyped-def]
    blobs, last = _blob_files(server), _last_demo(c)
    body = problem(c.post("demos", **kwargs), status)
    assert _blob_files(server) == blobs, "a refused upload left a blob"
    assert _tmp_files(server) == [], "a refused upload left a temporary file"
    assert _last_demo(c) == last, "a refused upload created a demo"
    assert not any(p.name.startswith("tmp-") for p in (server.data_dir / "frames").glob("*")) \
        if (server.data_dir / "frames").exists() else True
    return body


def test_bad_uploads_change_nothing(server: StudioServer, motion_bytes: bytes) -> None:
    with server.client("coach") as c:
        body = _refused(server, c, 400, data={"format": "npz"}, files={"file": ("e.npz", b"")})
        assert "empty" in body["detail"]
        body = _refused(server, c, 422, data={"format": "fbx", "robot": "humanoid"},
                        files={"file": ("m.fbx", motion_bytes)})
        assert "fbx" in body["detail"]
        body = _refused(server, c, 422, data={"format": "npz", "robot": "humanoid"},
                        files={"file": ("m.npz", b"PK\x03\x04 not really a zip")})
        assert "npz" in body["detail"] or "motion" in body["detail"]
        body = _refused(server, c, 422, data={"name": "notes"},
                        files={"file": ("notes.mp4", b"this is plain text, not a video\n" * 50)})
        assert "video" in body["detail"].lower() or "decod" in body["detail"].lower()
        _refused(server, c, 422, data={"format": "npz", "robot": "humanoid", "fps": "abc"},
                 files={"file": ("m.npz", motion_bytes)})
        _refused(server, c, 422, data={"format": "npz", "robot": "humanoid", "fps": "nan"},
                 files={"file": ("m.npz", motion_bytes)})
        _refused(server, c, 422, data={"format": "npz", "robot": "humanoid", "fps": "1e400"},
                 files={"file": ("m.npz", motion_bytes)})
        _refused(server, c, 422, data={"format": "npz", "robot": "no_such_robot"},
                 files={"file": ("m.npz", motion_bytes)})
        _refused(server, c, 422, data={"format": "npz", "colour": "red"},
                 files={"file": ("m.npz", motion_bytes)})
        _refused(server, c, 400, data={"format": "npz"})  # no file part
        _refused(server, c, 400, content=b"raw bytes", headers={"content-type":
                                                                "application/octet-stream"})
        _refused(server, c, 400, content=b"--x\r\nbroken", headers={
            "content-type": "multipart/form-data; boundary=x"})
        problem(c.get("demos/0"), 422)
        problem(c.get("demos/999999"), 404)
        problem(c.get("demos/999999/file"), 404)
        problem(c.get("motions/999999"), 404)
        problem(c.get("motions/999999/file"), 404)
        problem(c.delete("demos/999999"), 404)
        problem(c.get("demos", params={"kind": "audio"}), 422)


@pytest.fixture(scope="module", params=["sqlite", "postgres"])
def small_server(request: pytest.FixtureRequest, server_pool) -> StudioServer:  # type: ignore[no-untyped-def]
    """A server that accepts at most 1 MB per upload."""
    return server_pool.start(request.param, key=f"small-{request.param}",
                             env={"STUDIO_MAX_UPLOAD_MB": "1"})


def test_oversized_upload_stopped_while_streaming(small_server: StudioServer) -> None:
    server = small_server
    chunk = b"\0" * (256 * 1024)
    with server.client("coach") as c:
        blobs, last = _blob_files(server), _last_demo(c)

        def stream():  # type: ignore[no-untyped-def]
            # chunked, no Content-Length: the server must count while it streams
            yield b"--bnd\r\nContent-Disposition: form-data; name=\"format\"\r\n\r\nnpz\r\n"
            yield (b"--bnd\r\nContent-Disposition: form-data; name=\"file\"; "
                   b"filename=\"big.npz\"\r\n\r\n")
            for _ in range(12):  # 3 MB
                yield chunk
            yield b"\r\n--bnd--\r\n"

        try:
            r = c.post("demos", content=stream(),
                       headers={"content-type": "multipart/form-data; boundary=bnd"})
            body = problem(r, 413)
            assert "limit" in body["detail"]
        except httpx.WriteError:
            pass  # the server answered 413 and closed before the client finished sending
        # with a declared Content-Length over the limit it is refused before reading
        big = b"\0" * (3 * 1024 * 1024)
        body = problem(c.post("demos", data={"format": "npz"}, files={"file": ("b.npz", big)}),
                       413)
        assert _blob_files(server) == blobs and _tmp_files(server) == []
        assert _last_demo(c) == last
        # just under the limit still gets through to validation (and is refused there: 422)
        problem(c.post("demos", data={"format": "npz", "robot": "humanoid"},
                       files={"file": ("ok.npz", b"\1" * (1024 * 1024 - 10))}), 422)
        assert _blob_files(server) == blobs and _tmp_files(server) == []
