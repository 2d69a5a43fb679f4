"""The G1 CSV layout: per row root position (3), root quaternion x, y, z, w (4) and the 29 G1
joint angles in the MJCF's joint order (mjlab's csv_to_npz / LAFAN1-on-G1 layout), no header.

The recorded root height is a state estimate that drifts by centimetres; the importer stands
the motion on the floor (``skills.grounding``) and reports how far it moved it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from skills.grounding import ground_root
from skills.importers import MIN_FRAMES, ImportResult
from skills.kinematics import motion_from_qpos
from skills.motion import MotionError
from skills.robots.base import Robot

DEFAULT_FPS = 30.0


def parse_g1_csv(text: str, num_joints: int = 29) -> np.ndarray:
    """[T, 7 + J] float64 rows; MotionError naming the first bad row."""
    cols = 7 + num_joints
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        parts = line.split(",")
        if len(parts) != cols:
            raise MotionError(f"row {lineno} has {len(parts)} columns, expected {cols} "
                              f"(root xyz, quaternion xyzw, {num_joints} joint angles)")
        try:
            vals = [float(p) for p in parts]
        except ValueError as exc:
            raise MotionError(f"row {lineno} has a value that is not a number") from exc
        if not all(np.isfinite(vals)):
            raise MotionError(f"row {lineno} has NaN or infinite values")
        rows.append(vals)
    if len(rows) < MIN_FRAMES:
        raise MotionError(f"too few frames: {len(rows)} rows, at least {MIN_FRAMES} needed")
    return np.asarray(rows, dtype=np.float64)


def import_g1_csv(path: Path, robot: Robot, fps: float | None) -> ImportResult:
    if robot.num_joints != 29 or not robot.name.startswith("g1"):
        raise MotionError(f"a g1_csv file holds Unitree G1 joint angles; import it for robot "
                          f"'g1', not {robot.name!r}")
    try:
        text = Path(path).read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MotionError("the file is not a text CSV (not UTF-8)") from exc
    data = parse_g1_csv(text, robot.num_joints)
    quat_xyzw = data[:, 3:7]
    norm = np.linalg.norm(quat_xyzw, axis=1)
    if np.any(norm < 0.5) or np.any(norm > 1.5):
        bad = int(np.argmax((norm < 0.5) | (norm > 1.5))) + 1
        raise MotionError(f"row {bad} has a root quaternion of length {norm[bad - 1]:.3g}, "
                          "expected unit quaternions in x, y, z, w order")
    quat_wxyz = quat_xyzw[:, [3, 0, 1, 2]] / norm[:, None]
    rate = float(fps) if fps is not None else DEFAULT_FPS
    root, grounded = ground_root(robot, data[:, :3], quat_wxyz, data[:, 7:], rate)
    motion = motion_from_qpos(robot, rate, root, quat_wxyz, data[:, 7:],
                              meta={"source": Path(path).name, "format": "g1_csv"})
    report = {"format": "g1_csv", "frames": motion.num_frames, "fps": rate,
              "duration_s": motion.duration_s, "max_quat_norm_error": float(np.abs(norm - 1).max()),
              **grounded}
    return ImportResult(motion=motion, report=report)
