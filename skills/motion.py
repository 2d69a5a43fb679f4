"""The Motion: one reference trajectory for one robot.

A stable format (docs/architecture.md, "Core types").

The file is a plain ``.npz`` read with ``allow_pickle=False`` so that an uploaded file can never
execute code. Body quantities are always produced by MuJoCo's kinematics (see
``skills.kinematics``), never by hand-rolled forward kinematics.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

REQUIRED_ARRAYS: dict[str, int] = {
    # name -> number of dims (T first)
    "joint_pos": 2,
    "joint_vel": 2,
    "root_pos": 2,
    "root_quat": 2,
    "root_lin_vel": 2,
    "root_ang_vel": 2,
    "body_pos_w": 3,
    "body_quat_w": 3,
    "body_lin_vel_w": 3,
    "body_ang_vel_w": 3,
}
OPTIONAL_ARRAYS: dict[str, int] = {
    "object_pos": 2,
    "object_quat": 2,
    "object_lin_vel": 2,
    "object_ang_vel": 2,
    "contact": 2,
}
QUAT_TOL = 1e-3
MIN_FPS, MAX_FPS = 1.0, 1000.0  # a frame rate outside this is a unit mistake, not a motion


class MotionError(ValueError):
    """A motion file or array set is malformed; the message says what is wrong."""


@dataclass
class Motion:
    """A reference motion. Arrays are float32 (float64 accepted on load), time-major."""

    fps: float
    robot: str
    joint_names: list[str]
    body_names: list[str]
    joint_pos: np.ndarray  # [T, J]
    joint_vel: np.ndarray  # [T, J]
    root_pos: np.ndarray  # [T, 3]
    root_quat: np.ndarray  # [T, 4] w, x, y, z
    root_lin_vel: np.ndarray  # [T, 3] world frame
    root_ang_vel: np.ndarray  # [T, 3] world frame
    body_pos_w: np.ndarray  # [T, B, 3]
    body_quat_w: np.ndarray  # [T, B, 4]
    body_lin_vel_w: np.ndarray  # [T, B, 3]
    body_ang_vel_w: np.ndarray  # [T, B, 3]
    object_pos: np.ndarray | None = None  # [T, 3]
    object_quat: np.ndarray | None = None  # [T, 4]
    object_lin_vel: np.ndarray | None = None  # [T, 3]
    object_ang_vel: np.ndarray | None = None  # [T, 3]
    contact: np.ndarray | None = None  # [T, C]
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return int(self.joint_pos.shape[0])

    @property
    def duration_s(self) -> float:
        """Time from the first to the last frame."""
        return (self.num_frames - 1) / self.fps

    @property
    def has_object(self) -> bool:
        return self.object_pos is not None

    def body_index(self, name: str) -> int:
        try:
            return self.body_names.index(name)
        except ValueError as exc:
            raise MotionError(f"motion has no body {name!r}") from exc

    def with_meta(self, **extra: Any) -> Motion:
        return replace(self, meta={**self.meta, **extra})

    def validate(self, joint_names: list[str] | None = None) -> None:
        """Check shapes, finiteness, unit quaternions, fps and (optionally) joint names."""
        if not np.isfinite(self.fps) or not MIN_FPS <= self.fps <= MAX_FPS:
            raise MotionError(f"fps must be a positive number from {MIN_FPS:g} to {MAX_FPS:g}, "
                              f"got {self.fps}")
        T = self.num_frames
        if T < 2:
            raise MotionError(f"a motion needs at least 2 frames, got {T}")
        J, B = len(self.joint_names), len(self.body_names)
        expect = {
            "joint_pos": (T, J),
            "joint_vel": (T, J),
            "root_pos": (T, 3),
            "root_quat": (T, 4),
            "root_lin_vel": (T, 3),
            "root_ang_vel": (T, 3),
            "body_pos_w": (T, B, 3),
            "body_quat_w": (T, B, 4),
            "body_lin_vel_w": (T, B, 3),
            "body_ang_vel_w": (T, B, 3),
            "object_pos": (T, 3),
            "object_quat": (T, 4),
            "object_lin_vel": (T, 3),
            "object_ang_vel": (T, 3),
        }
        for name, shape in expect.items():
            arr = getattr(self, name)
            if arr is None:
                continue
            if arr.shape != shape:
                raise MotionError(f"{name} has shape {tuple(arr.shape)}, expected {shape}")
            if not np.issubdtype(arr.dtype, np.floating):
                raise MotionError(f"{name} must be floating point, got {arr.dtype}")
            if not np.all(np.isfinite(arr)):
                bad = int(np.argwhere(~np.isfinite(arr.reshape(T, -1)))[0, 0])
                raise MotionError(f"{name} has non-finite values (first at frame {bad})")
        if self.contact is not None:
            if self.contact.ndim != 2 or self.contact.shape[0] != T:
                shape = tuple(self.contact.shape)
                raise MotionError(f"contact has shape {shape}, expected ({T}, C)")
            if not np.all(np.isfinite(self.contact)):
                raise MotionError("contact has non-finite values")
        for name in ("root_quat", "body_quat_w", "object_quat"):
            q = getattr(self, name)
            if q is None:
                continue
            norm = np.linalg.norm(q, axis=-1)
            if np.max(np.abs(norm - 1.0)) > QUAT_TOL:
                raise MotionError(f"{name} is not made of unit quaternions (max |q|-1 = "
                                  f"{float(np.max(np.abs(norm - 1.0))):.3g})")
        if len(set(self.joint_names)) != J:
            raise MotionError("joint_names has duplicates")
        if joint_names is not None and list(joint_names) != list(self.joint_names):
            missing = [n for n in self.joint_names if n not in joint_names]
            if missing:
                raise MotionError(f"joints not in the robot: {missing[:5]}")
            raise MotionError("joint_names are not in the robot's joint order")

    # --- file format -------------------------------------------------------------------------

    def to_arrays(self) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {
            "fps": np.asarray(self.fps, dtype=np.float64),
            "robot": np.asarray(self.robot),
            "joint_names": np.asarray(self.joint_names, dtype=np.str_),
            "body_names": np.asarray(self.body_names, dtype=np.str_),
            "meta": np.asarray(json.dumps(self.meta)),
        }
        for name in (*REQUIRED_ARRAYS, *OPTIONAL_ARRAYS):
            arr = getattr(self, name)
            if arr is not None:
                out[name] = np.asarray(arr, dtype=np.float32)
        return out

    def save(self, path_or_file: str | Path | BinaryIO) -> None:
        np.savez_compressed(path_or_file, **self.to_arrays())

    def to_bytes(self) -> bytes:
        buf = io.BytesIO()
        self.save(buf)
        return buf.getvalue()

    @classmethod
    def load(cls, path_or_file: str | Path | BinaryIO,
             joint_names: list[str] | None = None) -> Motion:
        """Load and validate a motion file; raises MotionError naming the problem."""
        try:
            with np.load(path_or_file, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except MotionError:
            raise
        except Exception as exc:  # zipfile/np errors on garbage input
            raise MotionError(f"not a readable .npz motion file: {exc}") from exc
        return cls.from_arrays(arrays, joint_names=joint_names)

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray],
                    joint_names: list[str] | None = None) -> Motion:
        missing = [k for k in ("fps", "robot", "joint_names", "body_names", *REQUIRED_ARRAYS)
                   if k not in arrays]
        if missing:
            raise MotionError(f"motion file lacks {', '.join(missing)}")
        try:
            fps = float(arrays["fps"])
        except (TypeError, ValueError) as exc:
            raise MotionError("fps must be a scalar number") from exc
        meta: dict[str, Any] = {}
        if "meta" in arrays:
            try:
                meta = json.loads(str(arrays["meta"]))
            except json.JSONDecodeError as exc:
                raise MotionError("meta is not a JSON string") from exc
            if not isinstance(meta, dict):
                raise MotionError("meta must be a JSON object")
        kwargs: dict[str, Any] = {}
        for name, ndim in {**REQUIRED_ARRAYS, **OPTIONAL_ARRAYS}.items():
            if name not in arrays:
                continue
            arr = arrays[name]
            if arr.ndim != ndim:
                raise MotionError(f"{name} must have {ndim} dimensions, got {arr.ndim}")
            if not np.issubdtype(arr.dtype, np.number) and arr.dtype != np.bool_:
                raise MotionError(f"{name} must be numeric, got {arr.dtype}")
            kwargs[name] = np.asarray(arr, dtype=np.float32)
        motion = cls(
            fps=fps,
            robot=str(arrays["robot"]),
            joint_names=[str(n) for n in np.atleast_1d(arrays["joint_names"])],
            body_names=[str(n) for n in np.atleast_1d(arrays["body_names"])],
            meta=meta,
            **kwargs,
        )
        motion.validate(joint_names)
        return motion
