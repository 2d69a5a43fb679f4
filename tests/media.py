"""Test media: the shared real clips and small synthetic videos written with OpenCV."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_data() -> Path:
    """The shared data folder (STUDIO_SHARED_DATA); skip, or fail under STUDIO_REQUIRE_ALL=1."""
    root = Path(os.environ.get("STUDIO_SHARED_DATA", REPO.parent / "shared" / "data"))
    if not (root / "video").is_dir():
        reason = (f"shared data not found at {root}: set STUDIO_SHARED_DATA to the folder "
                  "holding video/dancer_600x600_20fps.mp4")
        if os.environ.get("STUDIO_REQUIRE_ALL") == "1":
            pytest.fail(reason)
        pytest.skip(reason)
    return root


def dancer_path() -> Path:
    return shared_data() / "video" / "dancer_600x600_20fps.mp4"


def write_video(path: Path, n: int, fps: float = 10.0, size=(64, 48), fourcc="MJPG") -> Path:
    """A synthetic clip whose frames all differ (a moving square and the frame number)."""
    w, h = size
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
    assert writer.isOpened(), f"cannot write {path}"
    for i in range(n):
        frame = np.full((h, w, 3), 40, np.uint8)
        x = (i * 3) % max(1, w - 10)
        frame[5:15, x:x + 10] = (0, 200, 255)
        cv2.putText(frame, str(i), (2, h - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1)
        writer.write(frame)
    writer.release()
    return path


def write_clip_of(src: Path, path: Path, frames: int, size: tuple[int, int]) -> Path:
    """The first ``frames`` frames of ``src`` resized to ``size``, as MJPG AVI."""
    cap = cv2.VideoCapture(str(src))
    fps = cap.get(cv2.CAP_PROP_FPS)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    for _ in range(frames):
        ok, frame = cap.read()
        if not ok:
            break
        writer.write(cv2.resize(frame, size, interpolation=cv2.INTER_AREA))
    writer.release()
    cap.release()
    return path
