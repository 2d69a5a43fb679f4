"""The studio lists a train job's TensorBoard event files and hands them to the browser.

An in-process studio (SQLite) with a train job whose event files were uploaded as
``tensorboard`` artifacts, as the worker does (a file uploaded again supersedes the earlier
upload); a viewer tab over a plain websocket: the job shows its logs, and *Download
TensorBoard logs* sends one zip whose event file TensorBoard reads back.
"""

from __future__ import annotations

import io
import time
import zipfile

from tests.studio_ws import RawTab
from tests.viewer_env import env, sign_in  # noqa: F401  (fixture)


def _event_file(folder, steps: int) -> bytes:
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(log_dir=str(folder))
    for i in range(1, steps + 1):
        writer.add_scalar("Train/mean_reward", 0.5 * i, i)
    writer.close()
    (path,) = folder.glob("events.out.tfevents.*")
    return path.read_bytes()


def test_train_panel_lists_and_downloads_the_event_files(env, tmp_path):  # noqa: F811
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from app.services.checkpoints import add_artifact
    from storage.blobs import BlobStore
    from storage.models import Job

    blobs = BlobStore(env.settings.blob_dir)
    early, late = _event_file(tmp_path / "a", 2), _event_file(tmp_path / "b", 3)
    with env.db.session() as s:
        job = Job(kind="train", status="succeeded", config={}, skill_ids=[])
        s.add(job)
        s.flush()
        job_id = job.id
        for content in (early, late):  # the same file, uploaded at a checkpoint and at the end
            sha, size = blobs.put_bytes(content)
            add_artifact(s, job_id, "tensorboard", "events.out.tfevents.1.host", sha, size)
    env.studio.refresh()
    tab = RawTab(env.base.replace("http://", "ws://") + "/studio",
                 sign_in(env.url, env.make_token("viewer")[1]), env.base)
    try:
        tab.show()
        tab.set_value("Job", f"#{job_id} train · succeeded")
        tab.wait_markdown(rf"TensorBoard: 1 event file\(s\), \d+ KiB · `studio tensorboard "
                          rf"{job_id}` opens them", 20)
        tab.click("Download TensorBoard logs")
        deadline = time.monotonic() + 20
        while not [m for m in tab.snapshot() if m["type"] == "FileTransferStartDownload"]:
            assert time.monotonic() < deadline, tab.notifications()
            time.sleep(0.1)
        time.sleep(0.5)
        msgs = tab.snapshot()
        (start,) = [m for m in msgs if m["type"] == "FileTransferStartDownload"]
        assert start["filename"] == f"job-{job_id}-tensorboard.zip"
        parts = sorted((m for m in msgs if m["type"] == "FileTransferPart"
                        and m["transfer_uuid"] == start["transfer_uuid"]),
                       key=lambda m: m["part_index"])
        content = b"".join(m["content"] for m in parts)
        assert len(content) == start["size_bytes"]
        with zipfile.ZipFile(io.BytesIO(content)) as zf:
            assert zf.namelist() == [f"job-{job_id}/events.out.tfevents.1.host"]
            zf.extractall(tmp_path / "logs")
        acc = EventAccumulator(str(tmp_path / "logs" / f"job-{job_id}"))
        acc.Reload()
        steps = [e.step for e in acc.Scalars("Train/mean_reward")]
        assert steps == [1, 2, 3]  # the later upload, not the earlier one
        assert not [n for n in tab.notifications() if "read-only" in n]
    finally:
        tab.close()
