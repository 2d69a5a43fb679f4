"""Importers: motion files from elsewhere into the studio's Motion format.

import_motion_file(path, fmt, robot, fps=None) -> ImportResult(motion, report). Formats:
``g1_csv`` (root pose + 29 G1 joint angles per row), ``ballplay_pt`` (SkillMimic BallPlay-M
clips: human body positions retargeted onto the robot, ball track and contact flags kept) and
``npz`` (files already in the Motion format). A malformed file raises MotionError saying what
is wrong; nothing is produced.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from skills.motion import Motion, MotionError

FORMATS = ("g1_csv", "ballplay_pt", "npz")
MIN_FRAMES = 10


@dataclass
class ImportResult:
    motion: Motion
    report: dict[str, Any]


def import_motion_file(path: Path, fmt: str, robot: str, fps: float | None = None) -> ImportResult:
    """Read ``path`` as ``fmt`` for the robot named ``robot``."""
    from skills.robots import RobotError, get_robot

    if fmt not in FORMATS:
        raise MotionError(f"unknown motion format {fmt!r} (expected one of {', '.join(FORMATS)})")
    if fps is not None and not (isinstance(fps, int | float) and 1 <= fps <= 1000):
        raise MotionError(f"fps must be a positive number from 1 to 1000, got {fps}")
    path = Path(path)
    if not path.is_file():
        raise MotionError(f"motion file {path.name} does not exist")
    try:
        rob = get_robot(robot)
    except RobotError as exc:
        raise MotionError(str(exc)) from exc
    try:
        if fmt == "g1_csv":
            from skills.importers.g1_csv import import_g1_csv

            return import_g1_csv(path, rob, fps)
        if fmt == "ballplay_pt":
            from skills.importers.ballplay import import_ballplay

            return import_ballplay(path, rob, fps)
        from skills.importers.npz import import_npz

        return import_npz(path, rob, fps)
    except MotionError:
        raise
    except (ValueError, RobotError, ArithmeticError) as exc:
        # last guard: numerically absurd input that passed the format checks
        raise MotionError(f"cannot import the {fmt} file: {str(exc).splitlines()[0]}") from exc
