"""Benchmark media: a 720p clip made from the shared dancer video (run by hand)."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]


def dancer() -> Path:
    root = Path(os.environ.get("STUDIO_SHARED_DATA", REPO.parent / "shared" / "data"))
    path = root / "video" / "dancer_600x600_20fps.mp4"
    if not path.is_file():
        raise SystemExit(f"{path} not found: set STUDIO_SHARED_DATA")
    return path


def make_720p(out: Path, loops: int = 2) -> Path:
    """The dancer at 720x720 centred on a 1280x720 canvas, played forward then backward."""
    cap = cv2.VideoCapture(str(dancer()))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        canvas = np.full((720, 1280, 3), 90, np.uint8)
        canvas[:, 280:1000] = cv2.resize(f, (720, 720), interpolation=cv2.INTER_CUBIC)
        frames.append(canvas)
    cap.release()
    seq = []
    for i in range(loops):
        seq += frames if i % 2 == 0 else frames[::-1]
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), 20.0, (1280, 720))
    for f in seq:
        writer.write(f)
    writer.release()
    return out
