"""Demos: upload a video or a motion file, list the demos, reconstruct a video for a robot.

Uploads go through the demos service (the same code as POST /demos: probing, refusals, frame
store); reconstruction is a ``reconstruct`` job, whose progress the poller brings back.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from app.services import jobs as jobs_service
from app.viewer import data
from app.viewer.uploads import StreamingUpload
from storage.blobs import BlobStore, BlobWriter

NONE = "(none)"
FORMATS = ("video", "g1_csv", "ballplay_pt", "npz")


def demo_label(d: dict[str, Any]) -> str:
    return f"#{d['id']} {d['name']}"


class DemosPanel:
    def __init__(self, view: Any) -> None:
        self.view = view
        gui = view.client.gui
        g = view.guard
        robots = data.robot_names()
        self.robot = gui.add_dropdown("Robot", options=tuple(robots) or ("humanoid",))
        self.format = gui.add_dropdown("Format", options=FORMATS)
        self.fps = gui.add_number("Motion fps", initial_value=30.0, min=1.0, max=1000.0,
                                  step=1.0)
        self.upload = gui.add_upload_button("Upload demo", icon=None)
        # streamed to the blob store, refused past STUDIO_MAX_UPLOAD_MB at its first message
        self.receiver = StreamingUpload(view, self.upload, view.studio.settings.max_upload_bytes,
                                        BlobStore(view.studio.settings.blob_dir), self._upload)
        self.upload_status = gui.add_markdown("")
        self.table = gui.add_markdown("No demos yet.")
        self.select = gui.add_dropdown("Demo", options=(NONE,))
        self.open = gui.add_button("Open demo")
        self.open.on_click(g(self._open))
        self.balance = gui.add_checkbox(
            "Balance over the feet", initial_value=True,
            hint="retargeting keeps the centre of mass's zero-moment point over the planted "
                 "feet (a motion a floating base can track); off: the keypoints alone")
        self.reconstruct = gui.add_button("Reconstruct")
        self.reconstruct.on_click(g(self._reconstruct))
        self.motion = gui.add_dropdown("Motion", options=(NONE,))
        self.open_motion = gui.add_button("Open motion")
        self.open_motion.on_click(g(self._open_motion))
        self.job_progress = gui.add_progress_bar(0.0, visible=False)
        self.job_info = gui.add_markdown("")
        self._demos: dict[str, dict[str, Any]] = {}
        self._motions: dict[str, dict[str, Any]] = {}
        self._job_id: int | None = None
        self._opened_motion: dict[int, int | None] = {}

    def selected(self) -> dict[str, Any] | None:
        return self._demos.get(self.select.value)

    def _upload(self, filename: str, writer: BlobWriter) -> None:
        """Store a received file (its uncommitted blob) as a demo, as POST /demos does."""
        v = self.view
        who = v.authorize("uploading a demo")
        fmt = self.format.value
        name = Path(filename).stem or "demo"
        self.upload_status.content = f"Storing **{filename}** ({writer.size / 1e6:.1f} MB)..."
        try:
            with v.studio.session() as s:
                demo = data.create_demo(s, v.studio.settings, writer.tmp_path, filename=filename,
                                        name=name, robot=self.robot.value,
                                        fmt=None if fmt == "video" else fmt,
                                        fps=float(self.fps.value), created_by=who)
        except Exception:
            self.upload_status.content = f"**{filename}** was not stored."
            raise
        self.upload_status.content = f"Uploaded **{filename}** as demo #{demo['id']}."
        v.studio.refresh()
        self.select.value = demo_label(demo)
        v.notify("Demo uploaded", f"#{demo['id']} {demo['name']} ({demo['kind']})",
                 color="green")

    def _open(self, _e: Any) -> None:
        d = self.selected()
        if d is None:
            raise ValueError("choose a demo first")
        if not d.get("motion_id"):
            raise ValueError(f"demo #{d['id']} has no motion yet: reconstruct it first")
        self.view.load_motion(d["motion_id"], label=f"demo {d['name']}", demo=d)
        self.view.skill_id = None

    def _open_motion(self, _e: Any) -> None:
        m = self._motions.get(self.motion.value)
        if m is None:
            raise ValueError("choose a motion first")
        demo = next((d for d in self.view.studio.snapshot.demos
                     if d.get("motion_id") == m["id"]), None)
        self.view.load_motion(m["id"], label=self.motion.value, demo=demo)
        self.view.skill_id = None

    def _reconstruct(self, _e: Any) -> None:
        v = self.view
        who = v.authorize("reconstructing a demo")
        d = self.selected()
        if d is None:
            raise ValueError("choose a demo first")
        config = {"demo_id": d["id"], "robot": self.robot.value,
                  "balance": bool(self.balance.value)}
        with v.studio.session() as s:
            job = jobs_service.create_job(s, v.studio.kinds(), "reconstruct", [], config,
                                          v.studio.max_attempts, created_by=who)
            out = jobs_service.job_dict(s, job)
        self._job_id = out["id"]
        v.studio.refresh()
        v.notify("Reconstruction queued", f"job #{out['id']}: demo #{d['id']} onto "
                 f"{self.robot.value}", color="green")

    def on_snapshot(self, snap: Any) -> None:
        demos = snap.demos
        self._demos = {demo_label(d): d for d in demos}
        current = self.select.value
        self.select.options = tuple(self._demos) or (NONE,)
        if current in self._demos:
            self.select.value = current
        if demos:
            lines = ["| id | name | kind | status | frames | fps | motion |",
                     "|---|---|---|---|---|---|---|"]
            for d in demos:
                fps = d.get("fps")
                lines.append(f"| {d['id']} | {d['name']} | {d['kind']} | {d['status']} | "
                             f"{d.get('frame_count') or ''} | {'' if fps is None else f'{fps:g}'}"
                             f" | {d.get('motion_id') or ''} |")
            self.table.content = "\n".join(lines)
        else:
            self.table.content = "No demos yet."
        self._motions = {f"#{m['id']} {m.get('name') or ''} ({m['robot']})".replace("  ", " "): m
                         for m in snap.motions}
        cur = self.motion.value
        self.motion.options = tuple(self._motions) or (NONE,)
        if cur in self._motions:
            self.motion.value = cur
        job = next((j for j in snap.jobs if j["id"] == self._job_id), None)
        if job is None:
            job = next((j for j in snap.jobs if j["kind"] == "reconstruct"), None)
        if job is not None:
            self.job_progress.visible = True
            self.job_progress.value = 100.0 * float(job["progress"] or 0.0)
            text = (f"Reconstruction job **#{job['id']}**: **{job['status']}**, "
                    f"{100 * float(job['progress'] or 0):.0f}%")
            if job.get("message"):
                text += f" · {job['message']}"
            if job.get("error"):
                text += f"\n\n**Error:** {job['error']}"
            self.job_info.content = text
