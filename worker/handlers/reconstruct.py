"""Worker side of the ``reconstruct`` job: download the video, pose, retarget, upload.

Progress: the pose stage is the first 70 % (frames done / total), retargeting the next 25 %,
then the physical plausibility check (skills/plausibility.py: can a floating-base robot track
the motion?), whose verdict, reasons and figures go into the motion's ``meta["plausibility"]``
and its report's ``plausibility``, next to the retargeting's contact figures.
The keypoint track is uploaded as a ``keypoints`` artifact and the motion as a ``motion``
artifact linked to the demo (which then points at it). Any reason the video cannot become a
motion (no person found in most frames, an unreadable file, an unavailable robot) fails the
job with that reason.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

KIND = "reconstruct"
POSE_SHARE = 0.7
RETARGET_SHARE = 0.25


class _Stopped(Exception):
    """Raised from a progress callback once the job is cancelled (the child reports it)."""


def _jsonable(value: Any) -> Any:
    """Reports may hold numpy scalars; the job result must be plain JSON."""
    return json.loads(json.dumps(value, default=lambda o: o.item() if hasattr(o, "item")
                                 else o.tolist() if isinstance(o, np.ndarray) else str(o)))


def _download_video(ctx, demo_id: int) -> tuple[dict, Path]:
    from worker.context import JobFailed

    demo = ctx.get_json(f"demos/{demo_id}")
    if demo.get("kind") != "video":
        raise JobFailed(f"demo {demo_id} is not a video demo")
    suffix = Path(demo.get("filename") or "video.mp4").suffix or ".mp4"
    path = ctx.download(f"demos/{demo_id}/file", ctx.workdir / f"demo_{demo_id}{suffix}")
    return demo, path


def run(ctx) -> dict:
    from skills.motion import MotionError
    from skills.pose import PoseConfig, PoseError
    from skills.robots import RobotError, get_robot
    from skills.video import VideoError
    from worker.context import JobFailed

    cfg = ctx.config
    demo_id = int(cfg["demo_id"])
    pose_cfg = PoseConfig(cutoff_hz=float(cfg.get("cutoff_hz", 6.0)),
                          camera_follows=bool(cfg.get("camera_follows", False)),
                          fov_deg=float(cfg.get("fov_deg", 60.0)),
                          min_detected_fraction=float(cfg.get("min_detected_fraction", 0.5)))
    views = cfg.get("views") or []
    try:
        robot = get_robot(cfg["robot"])  # fail fast, before minutes of pose estimation
        if views:
            demo = ctx.get_json(f"demos/{demo_id}")
        else:
            demo, video = _download_video(ctx, demo_id)
        total = int(demo.get("frame_count") or 0)

        def pose_progress(fraction: float) -> None:
            if ctx.cancelled():  # stop within a few frames, not after the whole video
                raise _Stopped("cancelled")
            done = round(fraction * total) if total else None
            msg = f"pose: {done}/{total} frames" if done is not None else "pose"
            ctx.progress(POSE_SHARE * fraction, msg)

        if views:
            result = _multiview(ctx, views, pose_cfg, pose_progress)
        else:
            from skills.pose import reconstruct_track

            result = reconstruct_track(video, pose_cfg, pose_progress)
        track, quality = result
        if ctx.cancelled():
            return {"cancelled": True}
        track_path = ctx.workdir / f"demo_{demo_id}_keypoints.npz"
        track.save(track_path)
        ctx.upload_artifact(track_path, "keypoints", track_path.name,
                            meta={"demo_id": demo_id, "quality": _jsonable(quality)})

        from skills.retarget import RetargetConfig, retarget

        ctx.progress(POSE_SHARE, f"retargeting onto {robot.name}")

        def retarget_progress(fraction: float) -> None:
            if ctx.cancelled():
                raise _Stopped("cancelled")
            ctx.progress(POSE_SHARE + RETARGET_SHARE * float(fraction),
                         f"retargeting onto {robot.name}")

        balance = bool(cfg.get("balance", True))
        rt = retarget(track, robot, RetargetConfig(balance=balance), progress=retarget_progress)
        ctx.progress(POSE_SHARE + RETARGET_SHARE, "checking physical plausibility")
        from skills.plausibility import summary

        plausibility = summary(robot, rt.motion)
    except _Stopped:
        return {"cancelled": True}
    except (PoseError, VideoError, RobotError, MotionError, ValueError) as exc:
        raise JobFailed(str(exc)) from exc
    if ctx.cancelled():
        return {"cancelled": True}
    motion = rt.motion
    motion.meta = {**(motion.meta or {}), "source": "video", "demo_id": demo_id,
                   "demo_name": demo.get("name"), "pose_quality": _jsonable(quality),
                   "views": [v["demo_id"] for v in views] or [demo_id], "balance": balance,
                   "plausibility": plausibility}
    name = cfg.get("name") or f"{demo.get('name') or f'demo {demo_id}'} ({robot.name})"
    motion_path = ctx.workdir / f"demo_{demo_id}_{robot.name}.npz"
    motion.save(motion_path)
    report = _jsonable({**rt.report, "plausibility": plausibility})
    uploaded = ctx.upload_artifact(motion_path, "motion", name,
                                   meta={"demo_id": demo_id, "report": report})
    ctx.progress(1.0, "done")
    return {"motion_id": (uploaded or {}).get("id"), "robot": robot.name,
            "frames": motion.num_frames, "fps": motion.fps, "duration_s": motion.duration_s,
            "pose": {k: v for k, v in _jsonable(quality).items() if k != "config"},
            "retarget": report}




def _multiview(ctx, views: list[dict], pose_cfg, progress):
    """Download every view, detect in each, fuse with the given camera poses."""
    from skills.multiview import CameraPose, fuse_landmarks
    from skills.pose import detect_landmarks

    landmarks, cameras = [], []
    for i, view in enumerate(views):
        _, path = _download_video(ctx, int(view["demo_id"]))
        cameras.append(CameraPose(rotation=np.asarray(view["rotation"], float),
                                  position=np.asarray(view["position"], float)))
        landmarks.append(detect_landmarks(
            path, pose_cfg, lambda f, i=i: progress((i + f) / len(views))))
    return fuse_landmarks(landmarks, cameras, pose_cfg)
