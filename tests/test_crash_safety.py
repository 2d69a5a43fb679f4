"""Crash safety: supervised local workers and their liveness, left-overs swept at start (partial
uploads, job folders of killed workers), safe file names, owner-only data files.

Real `studio serve` and `studio worker` processes; crashes are real SIGKILLs.
"""

from __future__ import annotations

import os
import re
import signal
import stat
import time
import uuid
from datetime import UTC, datetime
from pathlib import Path
from urllib.parse import unquote

import pytest

from tests.helpers import StudioServer, start_server
from tests.media import write_video


def wait_for(what: str, check, timeout: float = 30.0, every: float = 0.2):  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while True:
        value = check()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(every)


def children(pid: int) -> list[int]:
    """Direct child processes of ``pid`` (every thread's children, from /proc)."""
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            continue
    return out


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def mode(path: Path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


# --- 1. local workers: restarted when they die; /workers shows who is alive ------------------

def test_serve_restarts_its_dead_local_worker_and_workers_shows_liveness(tmp_path: Path) -> None:
    srv = start_server(tmp_path / "srv", workers=1, env={"STUDIO_LEASE_S": "3",
                                                          "STUDIO_WORKER_RESTARTS": "1"})
    try:
        with srv.client("coach") as c:
            def local_workers() -> list[dict]:
                return [w for w in c.get("workers").json()["items"] if w["name"] == "local-0"]

            first = wait_for("the local worker to register",
                             lambda: [w for w in local_workers() if w["alive"]])[0]
            assert first["seconds_since_seen"] < 3 and first["last_seen_at"].endswith("Z")
            pids = wait_for("the worker process", lambda: [
                p for p in children(srv.proc.pid) if " worker " in cmdline(p)])
            assert len(pids) == 1
            registered = datetime.fromisoformat(first["created_at"].rstrip("Z"))
            age = (datetime.now(UTC).replace(tzinfo=None) - registered).total_seconds()
            time.sleep(max(0.0, 4.0 - age))  # longer than the lease, idle in claims
            idle = [w for w in local_workers() if w["id"] == first["id"]][0]
            assert idle["alive"] and idle["seconds_since_seen"] < 3, idle

            os.kill(pids[0], signal.SIGKILL)
            restarted = wait_for("the restart", lambda: [
                p for p in children(srv.proc.pid) if " worker " in cmdline(p)
                and p != pids[0]])
            assert f"exited with code -9; restarted as pid {restarted[0]}" in srv.log_tail()

            def dead_and_new() -> dict | None:
                rows = {w["id"]: w for w in local_workers()}
                new = [w for i, w in rows.items() if i != first["id"] and w["alive"]]
                return new[0] if new and not rows[first["id"]]["alive"] else None

            new = wait_for("the old worker reported dead, the new one alive", dead_and_new,
                           timeout=15)
            old = [w for w in local_workers() if w["id"] == first["id"]][0]
            assert old["seconds_since_seen"] > 3 and old["running_jobs"] == []
            # the restarted worker runs jobs
            job = c.post("jobs", json={"kind": "test_echo", "config": {"value": 7}}).json()
            done = srv.wait_job(job["id"], timeout=30)
            assert done["status"] == "succeeded" and done["worker"] == "local-0"
            assert new["id"] in [h["worker"] for h in done["history"]]
            # bounded: past STUDIO_WORKER_RESTARTS in ten minutes it gives up, saying so
            os.kill(restarted[0], signal.SIGKILL)
            wait_for("the refusal to restart", lambda: "not restarted: 1 restarts in the last"
                     in srv.log_tail())
            time.sleep(1.0)
            assert [p for p in children(srv.proc.pid) if " worker " in cmdline(p)] == []
            assert srv.proc.poll() is None and c.get("health").status_code == 200
    finally:
        srv.stop()
    assert all(cmdline(p) == "" for p in restarted), "local workers outlived the server"


# --- 2 and 6. a data dir reopened after a crash; owner-only files -------------------------------

@pytest.fixture(scope="module")
def reopened(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """A server started on a data dir where a crash left two partial uploads: one of an hour
    ago and one being written right now (by another server sharing the store)."""
    data = tmp_path_factory.mktemp("reopened") / "data"
    tmp = data / "blobs" / "tmp"
    tmp.mkdir(parents=True)
    stale, live = tmp / "up-crashed.mp4", tmp / "up-in-flight.mp4"
    stale.write_bytes(b"\0" * 4096)
    live.write_bytes(b"\0" * 4096)
    two_hours_ago = time.time() - 7200
    os.utime(stale, (two_hours_ago, two_hours_ago))
    frames = data / "frames"
    frames.mkdir(mode=0o700)  # as the previous run made it
    half_built, building = frames / "tmp-crashed", frames / "tmp-building"
    for folder in (half_built, building):
        folder.mkdir()
        (folder / "frames.bin.part").write_bytes(b"\xff\xd8" * 100)
    for path in (half_built / "frames.bin.part", half_built):
        os.utime(path, (two_hours_ago, two_hours_ago))
    srv = start_server(data)
    srv.swept = (half_built, building)  # type: ignore[attr-defined]
    yield srv, stale, live
    srv.stop()


def test_partial_uploads_are_swept_at_start(reopened) -> None:  # type: ignore[no-untyped-def]
    srv, stale, live = reopened
    assert not stale.exists(), "the partial upload left by a crash is still there"
    assert live.exists(), "an upload in flight was removed"
    assert "removed 1 partial upload(s)" in srv.log_tail()
    half_built, building = srv.swept
    assert not half_built.exists() and building.is_dir()
    assert "removed 1 half-built frame cache(s)" in srv.log_tail()


def test_database_and_frame_caches_are_owner_only(reopened, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    srv: StudioServer = reopened[0]
    clip = write_video(tmp_path / "clip.avi", 6)
    with srv.client("coach") as c:
        r = c.post("demos", files={"file": ("clip.avi", clip.read_bytes())})
        assert r.status_code == 201, r.text
        demo = r.json()
        assert c.get(f"demos/{demo['id']}/frames/0").status_code == 200
    data = srv.data_dir
    db = data / "studio.db"
    for f in (db, Path(f"{db}-wal"), Path(f"{db}-shm")):
        assert f.is_file() and mode(f) == 0o600, f"{f.name}: {oct(mode(f))}"
    frames = data / "frames"
    folder = frames / str(demo["id"])
    assert mode(frames) == 0o700 and mode(folder) == 0o700
    files = list(folder.iterdir())
    assert len(files) == 3 and all(mode(f) == 0o600 for f in files), \
        {f.name: oct(mode(f)) for f in files}
    assert mode(data / "blobs") == 0o700 and mode(data / "admin-token") == 0o600
    blob = data / "blobs" / demo["sha256"][:2] / demo["sha256"][2:4] / demo["sha256"]
    assert mode(blob) == 0o600


# --- 3. job folders: removed when the job ends; those of a killed worker swept at start ---------

def job_folders(root: Path) -> list[Path]:
    return sorted(root.glob("worker-*/job*"))


def test_job_folders_removed_at_job_end_and_left_overs_swept(sqlite_server: StudioServer,
                                                             start_worker,  # type: ignore[no-untyped-def]
                                                             tmp_path: Path) -> None:
    srv = sqlite_server
    root = tmp_path / "work"
    marks = tmp_path / "marks"
    marks.mkdir()
    name = f"folders-{uuid.uuid4().hex[:6]}"
    w1 = start_worker(srv, kinds=["test_echo"], name=name, args=["--workdir", str(root)])
    with srv.client("coach") as c:
        job = c.post("jobs", json={"kind": "test_echo", "config": {
            "sleep_s": 1.5, "steps": 3}}).json()
        wait_for("the job's folder", lambda: job_folders(root))
        assert srv.wait_job(job["id"])["status"] == "succeeded"
        wait_for("the job folder to go", lambda: not job_folders(root), timeout=5)
        assert mode(root) == 0o700

        job = c.post("jobs", json={"kind": "test_echo", "config": {
            "sleep_s": 20, "steps": 40, "mark_dir": str(marks)}}).json()
        srv.wait_job(job["id"], states=("running",))
        child = int(wait_for("the job process", lambda: (marks / "runs.log").is_file()
                             and (marks / "runs.log").read_text().split()[2:3])[0])
        left = wait_for("the job's folder", lambda: job_folders(root))
        os.kill(w1.pid, signal.SIGKILL)  # the worker and its job die at once (OOM, power)
        os.kill(child, signal.SIGKILL)
        w1.proc.wait(10)
        time.sleep(1.0)
        assert all(p.is_dir() for p in left), "nothing was left over to sweep"

        w2 = start_worker(srv, kinds=["test_echo"], name=name, args=["--workdir", str(root)])
        wait_for("the sweep", lambda: not any(p.exists() for p in left) and
                 "removed 1 job folder(s) left by killed workers" in w2.log(), timeout=30)
        assert [p.name for p in root.iterdir() if p.name.startswith("worker-")] != [], \
            "the new worker has no folder of its own"
        c.post(f"jobs/{job['id']}/cancel")
        w2.stop()
    assert not list(root.iterdir()), "a worker that stopped cleanly left its folder"


# --- 4. uploaded file names and download headers ------------------------------------------------

def multipart(filename: bytes, data: bytes) -> tuple[bytes, str]:
    """A body naming the file exactly as given (httpx would escape what a hostile client
    sends raw)."""
    boundary = uuid.uuid4().hex
    body = (f"--{boundary}\r\n".encode()
            + b'Content-Disposition: form-data; name="file"; filename="' + filename + b'"\r\n'
            + b"Content-Type: application/octet-stream\r\n\r\n" + data
            + f"\r\n--{boundary}--\r\n".encode())
    return body, f"multipart/form-data; boundary={boundary}"


@pytest.mark.parametrize("sent, stored", [
    (b"../../../etc/cron.d/clip.avi", "clip.avi"),
    (b"C:\\\\Users\\\\coach\\\\Videos\\\\clip.avi", "clip.avi"),
    ("sub/T\u00e4nzer \u202egpj.avi".encode(), "T\u00e4nzer gpj.avi"),
    (b"/tmp/a\x1b[31mb\x7f.avi", "a[31mb.avi"),
])
def test_upload_names_are_base_names_and_downloads_are_safe(server: StudioServer, tmp_path: Path,
                                                            sent: bytes, stored: str) -> None:
    data = write_video(tmp_path / "v.avi", 4).read_bytes()
    body, ctype = multipart(sent, data)
    with server.client("coach") as c:
        r = c.post("demos", content=body, headers={"Content-Type": ctype})
        assert r.status_code == 201, r.text
        demo = r.json()
        assert demo["filename"] == stored and demo["name"] == stored
        got = c.get(f"demos/{demo['id']}/file")
        assert got.status_code == 200 and got.content == data
        header = got.headers["content-disposition"]
        assert header.isascii() and "\r" not in header and "\n" not in header
        m = re.fullmatch(r'attachment; filename="([^"]*)"; filename\*=UTF-8\'\'(\S+)', header)
        assert m, header
        fallback, exact = m.group(1), unquote(m.group(2), errors="strict")
        assert fallback and "/" not in fallback and "\\" not in fallback, header
        assert exact == stored
        c.delete(f"demos/{demo['id']}")


def test_a_name_that_is_only_a_folder_is_no_name(server: StudioServer, tmp_path: Path) -> None:
    data = write_video(tmp_path / "v.avi", 4).read_bytes()
    body, ctype = multipart(b"../..", data)
    with server.client("coach") as c:
        r = c.post("demos", content=body, headers={"Content-Type": ctype})
        assert r.status_code == 201, r.text
        demo = r.json()
        assert demo["filename"] is None and ".." not in demo["name"]
        header = c.get(f"demos/{demo['id']}/file").headers["content-disposition"]
        assert f'filename="demo-{demo["id"]}"' in header
        c.delete(f"demos/{demo['id']}")


def test_studio_uploads_store_base_names_too(tmp_path: Path) -> None:
    """The studio's upload button stores through app/services/uploads (no HTTP multipart)."""
    from app.db import Database
    from app.services.uploads import store_demo_file
    from app.settings import Settings
    from storage.migrate import upgrade

    settings = Settings(data_dir=tmp_path / "data")
    settings.data_dir.mkdir()
    db = Database(settings.db_url)
    upgrade(db.engine)
    clip = write_video(tmp_path / "clip.avi", 4)
    try:
        with db.session() as s:
            demo = store_demo_file(s, settings, clip, filename="..\\..\\x/../T\u00e4nzer\x07.avi",
                                   name="", robot=None, fps=None, fmt=None)
        assert demo["filename"] == "T\u00e4nzer.avi" and demo["name"] == "T\u00e4nzer.avi"
    finally:
        db.dispose()
