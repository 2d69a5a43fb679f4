"""KeypointTrack: named 3D human keypoints per frame, the input to retargeting.

Names follow MediaPipe's BlazePose landmark names in lower snake case (``left_shoulder``,
``right_wrist``, ``left_heel``, ``left_foot_index``, ``nose`` ...), so that video
reconstruction and motion-capture importers feed the same retargeter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BLAZEPOSE_NAMES: list[str] = [
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye",
    "right_eye_outer", "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_pinky",
    "right_pinky", "left_index", "right_index", "left_thumb", "right_thumb", "left_hip",
    "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle", "left_heel",
    "right_heel", "left_foot_index", "right_foot_index",
]


class KeypointError(ValueError):
    """A keypoint track is malformed."""


@dataclass
class KeypointTrack:
    """World positions in metres, z up, floor at z = 0."""

    fps: float
    names: list[str]
    positions: np.ndarray  # [T, K, 3]
    confidence: np.ndarray  # [T, K] in [0, 1]
    detected: np.ndarray  # [T] bool: a person was found in this frame
    image_xy: np.ndarray | None = None  # [T, K, 2] normalised image coordinates

    @property
    def num_frames(self) -> int:
        return int(self.positions.shape[0])

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError as exc:
            raise KeypointError(f"track has no keypoint {name!r}") from exc

    def get(self, name: str) -> np.ndarray:
        """[T, 3] positions of one keypoint."""
        return self.positions[:, self.index(name)]

    def validate(self) -> None:
        T, K = self.positions.shape[:2]
        if self.positions.shape != (T, K, 3):
            raise KeypointError(f"positions has shape {self.positions.shape}, expected (T, K, 3)")
        if len(self.names) != K:
            raise KeypointError(f"{len(self.names)} names for {K} keypoints")
        if self.confidence.shape != (T, K):
            raise KeypointError(f"confidence has shape {self.confidence.shape}, expected {(T, K)}")
        if self.detected.shape != (T,):
            raise KeypointError(f"detected has shape {self.detected.shape}, expected {(T,)}")
        if not np.isfinite(self.fps) or self.fps <= 0:
            raise KeypointError(f"fps must be positive, got {self.fps}")
        if not np.all(np.isfinite(self.positions[self.detected])):
            raise KeypointError("positions of detected frames must be finite")

    def save(self, path) -> None:
        arrays = dict(fps=np.float64(self.fps), names=np.asarray(self.names),
                      positions=self.positions.astype(np.float32),
                      confidence=self.confidence.astype(np.float32), detected=self.detected)
        if self.image_xy is not None:
            arrays["image_xy"] = self.image_xy.astype(np.float32)
        np.savez_compressed(path, **arrays)

    @classmethod
    def load(cls, path) -> KeypointTrack:
        with np.load(path, allow_pickle=False) as d:
            track = cls(fps=float(d["fps"]), names=[str(n) for n in d["names"]],
                        positions=d["positions"], confidence=d["confidence"],
                        detected=d["detected"].astype(bool),
                        image_xy=d["image_xy"] if "image_xy" in d.files else None)
        track.validate()
        return track
