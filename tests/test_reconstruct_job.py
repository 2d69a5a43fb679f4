"""The video path end to end through a real server, job queue and worker process.

Upload the dancer (metadata, every frame served as the sequential decode's frame), refusals
that store nothing, then reconstruct onto ``humanoid`` and ``g1`` with a real worker and check
the motion: person found in >= 95 % of frames, the video's duration, feet on the floor in
stance, no joint-limit violation. About 40 s on 2 cores (SQLite; uploads also on PostgreSQL).
"""

from __future__ import annotations

import io
import time

import cv2
import mujoco
import numpy as np
import pytest

from skills.keypoints import KeypointTrack
from skills.kinematics import robot_model
from skills.motion import Motion
from skills.pose import FOOT_POINTS
from skills.retarget import floor_model, lowest_point
from skills.robots import get_robot
from skills.robots.g1 import find_g1_mjcf
from skills.video import encode_jpeg, iter_frames
from tests.helpers import problem, require_or_skip
from tests.media import dancer_path, write_clip_of, write_video

pytestmark = pytest.mark.slow


def _upload(c, path, name: str | None = None, filename: str | None = None):
    with open(path, "rb") as fh:
        return c.post("demos", files={"file": (filename or path.name, fh, "video/mp4")},
                      data={"name": name or path.stem})


def _blobs(server) -> set[str]:
    root = server.data_dir / "blobs"
    return {p.name for p in root.rglob("*") if p.is_file()} if root.exists() else set()


@pytest.fixture(scope="module")
def dancer_demo(sqlite_server) -> dict:
    with sqlite_server.client("coach") as c:
        r = _upload(c, dancer_path(), name="dancer")
        assert r.status_code == 201, r.text
        return r.json()


def test_upload_metadata_and_every_frame(server):
    with server.client("coach") as c:
        r = _upload(c, dancer_path(), name="dancer upload")
        assert r.status_code == 201, r.text
        demo = r.json()
        assert demo["kind"] == "video" and demo["status"] == "ready"
        assert demo["frame_count"] == 102 and demo["fps"] == pytest.approx(20.0)
        assert (demo["width"], demo["height"]) == (600, 600)
        assert demo["duration_s"] == pytest.approx(5.1)
        for i, frame in enumerate(iter_frames(dancer_path())):
            got = c.get(f"demos/{demo['id']}/frames/{i}")
            assert got.status_code == 200 and got.headers["content-type"] == "image/jpeg"
            assert got.content == encode_jpeg(frame), f"frame {i} is not frame {i}"
        small = c.get(f"demos/{demo['id']}/frames/7", params={"width": 200})
        assert small.status_code == 200 and small.content[:2] == b"\xff\xd8"
        problem(c.get(f"demos/{demo['id']}/frames/102"), 404)


def _bad_file(kind: str, tmp_path):
    if kind == "text":
        path = tmp_path / "notes.mp4"
        path.write_text("not a video at all\n" * 50)
    elif kind == "long_text":
        path = tmp_path / "essay.mp4"
        path.write_text("a long text renamed to look like a video\n" * 5000)
    elif kind == "truncated":
        data = dancer_path().read_bytes()
        path = tmp_path / "cut.mp4"
        path.write_bytes(data[: len(data) // 2])
    elif kind == "image":
        path = tmp_path / "photo.png"
        noise = np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)
        cv2.imwrite(str(path), noise)  # a photo-sized file (about 230 KB)
    else:
        path = tmp_path / "empty.mp4"
        path.write_bytes(b"")
    return path


@pytest.mark.parametrize("kind,words", [
    ("text", "notes.mp4: not a video"), ("long_text", "essay.mp4: not a video"),
    ("truncated", "cut.mp4: not a video OpenCV can decode, or the file is corrupt or truncated"),
    ("image", "photo.png: this is a still image"), ("empty", "empty")])
def test_refusals_store_nothing(sqlite_server, tmp_path, kind, words):
    path = _bad_file(kind, tmp_path)
    with sqlite_server.client("coach") as c:
        before = _blobs(sqlite_server)
        count = len(c.get("demos", params={"limit": 200}).json()["items"])
        r = _upload(c, path)
        body = problem(r, 400 if kind == "empty" and r.status_code == 400 else 422)
        assert words in body["detail"], body
        assert _blobs(sqlite_server) == before
        assert len(c.get("demos", params={"limit": 200}).json()["items"]) == count


def test_over_long_video_refused(server_pool, tmp_path):
    srv = server_pool.start("sqlite", key="short-videos", env={"STUDIO_MAX_VIDEO_S": "3"})
    long = write_video(tmp_path / "long.mp4", n=40, fps=10.0, fourcc="mp4v")  # 4 s
    with srv.client("coach") as c:
        body = problem(_upload(c, long), 422)
        assert "longer than the 3 s allowed" in body["detail"]
        assert not _blobs(srv)
        ok = write_video(tmp_path / "ok.mp4", n=25, fps=10.0, fourcc="mp4v")
        assert _upload(c, ok).status_code == 201


def _watch(c, job_id: int, timeout: float) -> list[tuple[float, str | None]]:
    """Poll the job until it ends; the (progress, message) pairs seen on the way."""
    seen: list[tuple[float, str | None]] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = c.get(f"jobs/{job_id}").json()
        if not seen or seen[-1] != (job["progress"], job["message"]):
            seen.append((job["progress"], job["message"]))
        if job["status"] in ("succeeded", "failed", "cancelled"):
            return seen
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} did not end in {timeout} s: {seen[-3:]}")


def _lower_foot_heights(robot_name: str, motion: Motion) -> np.ndarray:
    """Lowest point of the foot geoms per frame, posed by MuJoCo."""
    robot = get_robot(robot_name)
    model = floor_model(robot)  # the robot over a floor plane: MuJoCo measures the gap
    data = mujoco.MjData(model)
    feet = {int(model.site_bodyid[model.site(s).id]) for s in robot.foot_sites}
    geoms = [g for g in range(model.ngeom) if int(model.geom_bodyid[g]) in feet
             and model.geom_contype[g] | model.geom_conaffinity[g]]
    assert geoms, f"{robot_name} has no foot geoms"
    jq = [model.jnt_qposadr[model.joint(n).id] for n in motion.joint_names]
    low = np.zeros(motion.num_frames)
    for t in range(motion.num_frames):
        data.qpos[:3] = motion.root_pos[t]
        data.qpos[3:7] = motion.root_quat[t]
        data.qpos[jq] = motion.joint_pos[t]
        mujoco.mj_kinematics(model, data)
        low[t] = lowest_point(model, data, geoms)
    return low


def _joint_limit_violations(robot_name: str, motion: Motion) -> int:
    m = robot_model(get_robot(robot_name))
    bad = 0
    for j, name in enumerate(motion.joint_names):
        jid = m.joint(name).id
        if m.jnt_limited[jid]:
            lo, hi = m.jnt_range[jid]
            bad += int(np.sum((motion.joint_pos[:, j] < lo - 1e-4)
                              | (motion.joint_pos[:, j] > hi + 1e-4)))
    return bad


@pytest.mark.parametrize("robot", ["humanoid", "g1"])
def test_reconstruct_dancer_through_the_queue(sqlite_server, start_worker, dancer_demo, robot,
                                              tmp_path):
    if robot == "g1":
        path, reason = find_g1_mjcf()
        require_or_skip(path is not None, f"the G1 MJCF is needed: {reason}")
    start_worker(sqlite_server, kinds=["reconstruct"], name=f"rec-{robot}")
    with sqlite_server.client("coach") as c:
        r = c.post(f"demos/{dancer_demo['id']}/reconstruct", json={"robot": robot})
        assert r.status_code == 202, r.text
        seen = _watch(c, r.json()["id"], timeout=240)
        job = sqlite_server.wait_job(r.json()["id"], timeout=10)
        # Progress arrives while it runs, as frames done / total.
        assert any(0 < p < 1 and "/102 frames" in (m or "") for p, m in seen), seen
        assert [p for p, _ in seen] == sorted(p for p, _ in seen)
        assert job["status"] == "succeeded", job
        assert job["progress"] == pytest.approx(1.0)
        result = job["result"]
        assert result["pose"]["detected_fraction"] >= 0.95
        motion_id = result["motion_id"]
        meta = c.get(f"motions/{motion_id}").json()
        assert meta["robot"] == robot and meta["demo_id"] == dancer_demo["id"]
        blob = c.get(f"motions/{motion_id}/file")
        assert blob.status_code == 200
        motion = Motion.load(io.BytesIO(blob.content))
        demo = c.get(f"demos/{dancer_demo['id']}").json()
        assert demo["motion_id"] == motion_id
        arts = c.get(f"jobs/{job['id']}/artifacts").json()["items"]
        kp = [a for a in arts if a["kind"] == "keypoints"]
        assert len(kp) == 1, arts
        track_file = tmp_path / "track.npz"
        track_file.write_bytes(c.get(f"artifacts/{kp[0]['id']}/file").content)
        track = KeypointTrack.load(track_file)
    # The motion lasts as long as the video: one pose per video frame at the video's rate.
    assert motion.fps == pytest.approx(20.0) and motion.num_frames == 102
    assert motion.num_frames / motion.fps == pytest.approx(dancer_demo["duration_s"])
    assert _joint_limit_violations(robot, motion) == 0
    assert result["retarget"]["joint_limit_violations"] == 0
    low = _lower_foot_heights(robot, motion)
    assert np.all(low > -0.01), f"feet below the floor by {-low.min():.3f} m"
    # Stance: the dancer's lower foot is on the floor (keypoints within 3 cm of it); the
    # robot's lower foot must then touch the floor within a few centimetres.
    assert track.detected.mean() >= 0.95 and track.num_frames == motion.num_frames
    stance = track.positions[:, FOOT_POINTS, 2].min(axis=1) < 0.03
    assert stance.sum() > 50
    assert np.mean(low[stance] < 0.05) >= 0.9, f"feet off the floor: {np.round(low, 3)}"
    assert np.median(low[stance]) < 0.02


def test_no_person_fails_with_reason(sqlite_server, start_worker, tmp_path):
    empty_room = write_video(tmp_path / "empty_room.mp4", n=20, size=(160, 120), fourcc="mp4v")
    start_worker(sqlite_server, kinds=["reconstruct"], name="rec-none")
    with sqlite_server.client("coach") as c:
        demo = _upload(c, empty_room).json()
        r = c.post(f"demos/{demo['id']}/reconstruct", json={"robot": "humanoid"})
        job = sqlite_server.wait_job(r.json()["id"], timeout=120)
        assert job["status"] == "failed"
        assert "no person found in 100% of frames" in job["error"]
        assert c.get(f"demos/{demo['id']}").json()["motion_id"] is None


def test_cancel_stops_the_pose_stage(sqlite_server, start_worker, dancer_demo):
    start_worker(sqlite_server, kinds=["reconstruct"], name="rec-cancel")
    with sqlite_server.client("coach") as c:
        job_id = c.post(f"demos/{dancer_demo['id']}/reconstruct",
                        json={"robot": "humanoid", "name": "to be cancelled"}).json()["id"]
        deadline = time.monotonic() + 120
        while c.get(f"jobs/{job_id}").json()["progress"] <= 0:
            assert time.monotonic() < deadline, "the job never started"
            time.sleep(0.05)
        assert c.post(f"jobs/{job_id}/cancel").status_code == 200
        job = sqlite_server.wait_job(job_id, timeout=30)
        assert job["status"] == "cancelled", job
        names = [m["name"] for m in c.get("motions", params={"limit": 200}).json()["items"]]
        assert "to be cancelled" not in names


def test_a_balanced_reconstruction_keeps_its_zmp_over_the_feet(sqlite_server, start_worker,
                                                                dancer_demo):
    """``balance`` (on unless the coach turns it off): the job retargets with the balance
    pass, and its report says what it did: the dancer's ZMP left the planted soles by metres
    on 96 of 102 frames (frame-to-frame jitter is acceleration); after the pass on about 40,
    by less than a fifth as much at worst. With ``"balance": false`` the keypoints alone."""
    start_worker(sqlite_server, kinds=["reconstruct"], name="rec-balance")
    with sqlite_server.client("coach") as c:
        r = c.post(f"demos/{dancer_demo['id']}/reconstruct", json={"robot": "humanoid"})
        assert r.status_code == 202, r.text
        job = sqlite_server.wait_job(r.json()["id"], timeout=240)
        plain = c.post(f"demos/{dancer_demo['id']}/reconstruct",
                       json={"robot": "humanoid", "balance": False})
        assert plain.status_code == 202, plain.text
        plain = sqlite_server.wait_job(plain.json()["id"], timeout=240)
        assert job["status"] == "succeeded", job
        motion = c.get(f"motions/{job['result']['motion_id']}").json()
        assert motion["meta"]["balance"] is True
    assert plain["status"] == "succeeded", plain
    assert plain["result"]["retarget"]["balance_passes"] == 0
    rep = job["result"]["retarget"]
    assert rep["balance_passes"] == 1
    assert rep["zmp_outside_planted_max_mm_unbalanced"] > 1000
    assert rep["zmp_outside_planted_frames"] <= 0.5 * rep["zmp_outside_planted_frames_unbalanced"]
    assert rep["zmp_outside_planted_max_mm"] < 0.2 * rep["zmp_outside_planted_max_mm_unbalanced"]
    assert rep["foot_skating_planted_mm_per_frame"] <= 2.0


def test_config_is_checked_before_queueing(sqlite_server, dancer_demo, tmp_path):
    with sqlite_server.client("coach") as c:
        body = problem(c.post(f"demos/{dancer_demo['id']}/reconstruct",
                              json={"robot": "no_such_robot"}), 422)
        assert "unknown robot" in body["detail"]
        body = problem(c.post(f"demos/{dancer_demo['id']}/reconstruct",
                              json={"robot": "humanoid", "cutoff_hz": -1}), 422)
        assert "cutoff_hz" in body["detail"]
        body = problem(c.post(f"demos/{dancer_demo['id']}/reconstruct",
                              json={"robot": "humanoid", "balance": "sometimes"}), 422)
        assert "balance" in body["detail"]
        body = problem(c.post("jobs", json={"kind": "reconstruct", "skill_ids": [],
                                            "config": {"demo_id": 999999,
                                                       "robot": "humanoid"}}), 422)
        assert "demo 999999 does not exist" in body["detail"]


def test_camera_follows_keeps_root_in_place(sqlite_server, start_worker, tmp_path):
    clip = write_clip_of(dancer_path(), tmp_path / "dancer_short.avi", 40, (300, 300))
    start_worker(sqlite_server, kinds=["reconstruct"], name="rec-follow")
    with sqlite_server.client("coach") as c:
        demo = _upload(c, clip).json()
        r = c.post(f"demos/{demo['id']}/reconstruct",
                   json={"robot": "humanoid", "camera_follows": True, "cutoff_hz": 4.0})
        job = sqlite_server.wait_job(r.json()["id"], timeout=180)
        assert job["status"] == "succeeded", job
        blob = c.get(f"motions/{job['result']['motion_id']}/file").content
    motion = Motion.load(io.BytesIO(blob))
    assert motion.num_frames == 40
    assert np.ptp(motion.root_pos[:, 0]) < 0.15 and np.ptp(motion.root_pos[:, 1]) < 0.15


def test_multiview_job_fuses_two_views(sqlite_server, start_worker, tmp_path):
    """Two synchronised views (here the same short clip twice, from one camera pose)."""
    clip = write_clip_of(dancer_path(), tmp_path / "view.avi", 30, (300, 300))
    cam = {"rotation": [[1, 0, 0], [0, 0, 1], [0, -1, 0]], "position": [0.0, -3.5, 1.0]}
    start_worker(sqlite_server, kinds=["reconstruct"], name="rec-mv")
    with sqlite_server.client("coach") as c:
        a = _upload(c, clip, name="view a").json()
        b = _upload(c, clip, name="view b").json()
        bad = problem(c.post(f"demos/{a['id']}/reconstruct", json={
            "robot": "humanoid", "views": [{"demo_id": a["id"], **cam}]}), 422)
        assert "at least two views" in bad["detail"]
        r = c.post(f"demos/{a['id']}/reconstruct", json={
            "robot": "humanoid",
            "views": [{"demo_id": a["id"], **cam}, {"demo_id": b["id"], **cam}]})
        assert r.status_code == 202, r.text
        job = sqlite_server.wait_job(r.json()["id"], timeout=180)
        assert job["status"] == "succeeded", job
        assert job["result"]["pose"]["views"] == 2
        motion = Motion.load(io.BytesIO(
            c.get(f"motions/{job['result']['motion_id']}/file").content))
    assert motion.num_frames == 30
    assert motion.meta["views"] == [a["id"], b["id"]]
