"""The ``reconstruct`` job kind: a video demo -> keypoint track -> a Motion for one robot.

The worker side is worker/handlers/reconstruct.py. Extra synchronised views (other video
demos of the same take, with known camera poses) are fused per joint (skills/multiview.py).
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field, model_validator
from sqlalchemy.orm import Session

from app.errors import Unprocessable
from storage.models import Demo

KIND = "reconstruct"

_num = dict(allow_inf_nan=False)


class CameraView(BaseModel):
    """One view of a multi-view take: its demo and its camera pose in the world (z up)."""

    model_config = ConfigDict(extra="forbid")

    demo_id: int = Field(ge=1)
    rotation: list[list[float]] = Field(
        description="3x3 world-from-camera rotation (OpenCV camera axes: x right, y down, "
                    "z along the view)", min_length=3, max_length=3)
    position: list[float] = Field(description="camera centre in the world, metres",
                                  min_length=3, max_length=3)

    @model_validator(mode="after")
    def _shape(self) -> CameraView:
        import math

        if any(len(row) != 3 for row in self.rotation):
            raise ValueError("rotation must be 3 rows of 3 numbers")
        values = [v for row in self.rotation for v in row] + list(self.position)
        if not all(math.isfinite(v) and abs(v) <= 1e4 for v in values):
            raise ValueError("camera numbers must be finite and at most 1e4")
        return self


class Config(BaseModel):
    """What the coach chooses when reconstructing a demo."""

    model_config = ConfigDict(extra="forbid")

    demo_id: int = Field(ge=1, description="the video demo to reconstruct")
    robot: str = Field(min_length=1, max_length=100, description="robot to retarget onto")
    camera_follows: bool = Field(False, description="the camera tracked the person: keep "
                                 "the root in place instead of estimating its travel")
    cutoff_hz: float = Field(6.0, ge=0.5, le=60.0, description="low-pass cut-off", **_num)
    balance: bool = Field(True, description="retargeting moves the centre of mass so that "
                          "its zero-moment point stays over the planted feet (a second IK "
                          "pass: a few cm more keypoint error, a motion a floating base "
                          "tracks better); false: the keypoints alone")
    fov_deg: float = Field(60.0, ge=20.0, le=150.0,
                           description="camera field of view across the longer side", **_num)
    min_detected_fraction: float = Field(0.5, ge=0.05, le=1.0, **_num)
    name: str | None = Field(None, max_length=200, description="name of the new motion")
    views: list[CameraView] = Field(
        default_factory=list, max_length=8,
        description="multi-view: every view (demo_id among them) with its camera pose")

    @model_validator(mode="after")
    def _views(self) -> Config:
        if self.views:
            ids = [v.demo_id for v in self.views]
            if len(ids) < 2:
                raise ValueError("multi-view needs at least two views")
            if len(set(ids)) != len(ids):
                raise ValueError("each view must be a different demo")
            if self.demo_id not in ids:
                raise ValueError("demo_id must be one of the views")
        return self


def check(session: Session, skill_ids: list[int], config: dict[str, Any]) -> None:
    """The demos exist and are videos; the robot is known and available."""
    if skill_ids:
        raise Unprocessable("a reconstruct job takes no skills (skill_ids must be empty)")
    ids = [config["demo_id"], *[v["demo_id"] for v in config.get("views") or []]]
    for demo_id in dict.fromkeys(ids):
        demo = session.get(Demo, demo_id)
        if demo is None:
            raise Unprocessable(f"demo {demo_id} does not exist")
        if demo.kind != "video":
            raise Unprocessable(f"demo {demo_id} is a {demo.kind} demo, not a video: "
                                "only videos are reconstructed")
    from skills.robots import list_robots

    robots = {r["name"]: r for r in list_robots()}
    robot = robots.get(config["robot"])
    if robot is None:
        raise Unprocessable(f"unknown robot {config['robot']!r} (known: {', '.join(robots)})")
    if not robot["available"]:
        raise Unprocessable(f"robot {config['robot']!r} is not available: {robot['reason']}")
