"""``.npz`` files already in the Motion format: validated against the robot."""

from __future__ import annotations

from pathlib import Path

from skills.importers import ImportResult
from skills.kinematics import resample
from skills.motion import Motion, MotionError
from skills.robots.base import Robot


def import_npz(path: Path, robot: Robot, fps: float | None) -> ImportResult:
    motion = Motion.load(path)
    if motion.robot != robot.name:
        raise MotionError(f"the motion is for robot {motion.robot!r}, not {robot.name!r}")
    motion.validate(robot.joint_names)
    body_missing = [b for b in motion.body_names if b not in robot.body_names]
    if body_missing:
        raise MotionError(f"bodies not tracked by robot {robot.name}: {body_missing[:5]}")
    report = {"format": "npz", "source_fps": motion.fps, "source_frames": motion.num_frames}
    if fps is not None and abs(fps - motion.fps) > 1e-9:
        motion = resample(motion, fps)
    report.update(frames=motion.num_frames, fps=motion.fps, duration_s=motion.duration_s)
    return ImportResult(motion=motion.with_meta(source=path.name, format="npz"), report=report)
