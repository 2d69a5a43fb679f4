"""Several synchronised views of one take, fused per joint by inverse-covariance weighting.

Each view's monocular estimate of joint k, x_i (camera frame, with covariance S_i), is lifted
to the world with that camera's known pose (x_w = R_i x_i + c_i, S_w = R_i S_i R_i^T), and the
maximum-likelihood fusion of independent Gaussian estimates is

    S = (sum_i S_w,i^-1)^-1,    x = S sum_i S_w,i^-1 x_w,i

as in the seed paper's multi-view reconstruction. A monocular estimate is much less certain
along the camera's viewing ray (depth) than across it, so views from different directions
pin each other's depth down. Views where the person was not found carry no information.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from skills.keypoints import BLAZEPOSE_NAMES, KeypointTrack
from skills.pose import (
    Landmarks,
    PoseConfig,
    PoseError,
    PoseResult,
    detect_landmarks,
    fill_gaps,
    fix_left_right,
    lowpass,
    root_translation,
)


@dataclass(frozen=True)
class CameraPose:
    """A camera in the world (z up): x_world = rotation @ x_camera + position.

    Camera axes are OpenCV's: x right, y down, z along the viewing direction.
    """

    rotation: np.ndarray  # [3, 3] world-from-camera
    position: np.ndarray  # [3] camera centre in the world

    def __post_init__(self) -> None:
        R = np.asarray(self.rotation, np.float64)
        if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) \
                or np.linalg.det(R) < 0:
            raise ValueError("camera rotation must be a 3x3 rotation matrix")
        if np.asarray(self.position).shape != (3,):
            raise ValueError("camera position must be 3 numbers")

    @classmethod
    def looking_at(cls, position: Sequence[float], target: Sequence[float]) -> CameraPose:
        """A level camera at ``position`` looking at ``target`` (world z up)."""
        c, t = np.asarray(position, float), np.asarray(target, float)
        z = (t - c) / np.linalg.norm(t - c)
        x = np.cross(z, [0.0, 0.0, 1.0])
        if np.linalg.norm(x) < 1e-6:
            raise ValueError("camera looks straight up or down: give a rotation instead")
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        return cls(rotation=np.stack([x, y, z], axis=1), position=c)


@dataclass
class MultiViewConfig:
    sigma_lateral_m: float = 0.03  # across the viewing ray, at full confidence
    sigma_depth_m: float = 0.20  # along the viewing ray: monocular depth is poorly known
    min_confidence: float = 0.05


def view_covariance(positions_cam: np.ndarray, confidence: np.ndarray,
                    config: MultiViewConfig) -> np.ndarray:
    """[T, K, 3, 3] camera-frame covariance: depth along each joint's viewing ray."""
    ray = positions_cam / np.linalg.norm(positions_cam, axis=-1, keepdims=True)
    lat2, dep2 = config.sigma_lateral_m ** 2, config.sigma_depth_m ** 2
    outer = ray[..., :, None] * ray[..., None, :]
    cov = lat2 * np.eye(3) + (dep2 - lat2) * outer
    conf = np.clip(confidence, config.min_confidence, 1.0)
    return cov / conf[..., None, None]


def fuse_views(positions_cam: Sequence[np.ndarray], covariances: Sequence[np.ndarray],
               cameras: Sequence[CameraPose], valid: Sequence[np.ndarray]
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse-covariance fusion of per-view camera-frame estimates [T, K, 3].

    Returns (world positions [T, K, 3], their covariance [T, K, 3, 3], valid [T]: some view
    saw the person). Frames no view saw are NaN.
    """
    if not (len(positions_cam) == len(covariances) == len(cameras) == len(valid)) \
            or not positions_cam:
        raise ValueError("one estimate, covariance, camera and validity mask per view")
    T, K = positions_cam[0].shape[:2]
    info = np.zeros((T, K, 3, 3))
    vec = np.zeros((T, K, 3))
    seen = np.zeros(T, bool)
    for x, S, cam, ok in zip(positions_cam, covariances, cameras, valid, strict=True):
        if x.shape != (T, K, 3) or S.shape != (T, K, 3, 3) or ok.shape != (T,):
            raise ValueError("views must have the same number of frames and joints")
        R, c = np.asarray(cam.rotation, float), np.asarray(cam.position, float)
        xw = np.nan_to_num(x) @ R.T + c
        Sw = R @ np.where(ok[:, None, None, None], S, np.eye(3)) @ R.T
        Sinv = np.linalg.inv(Sw) * ok[:, None, None, None]
        info += Sinv
        vec += (Sinv @ xw[..., None])[..., 0]
        seen |= ok
    fused = np.full((T, K, 3), np.nan)
    cov = np.full((T, K, 3, 3), np.nan)
    cov[seen] = np.linalg.inv(info[seen])
    fused[seen] = (cov[seen] @ vec[seen][..., None])[..., 0]
    return fused, cov, seen


def camera_frame_positions(lm: Landmarks, config: PoseConfig) -> tuple[np.ndarray, np.ndarray]:
    """One view's joints in its camera frame (hip-centred landmarks + the projection-fit root)."""
    world = lm.world.astype(np.float64).copy()
    vis = lm.visibility.astype(np.float64).copy()
    image_xy = lm.image_xy.astype(np.float64).copy()
    fix_left_right(world, lm.detected, config.swap_ratio, arrays=(image_xy, vis))
    trans = root_translation(world, image_xy, vis, lm.width, lm.height, config.fov_deg)
    ok = lm.detected & np.all(np.isfinite(trans), axis=1)
    return world + trans[:, None, :], ok


def fuse_landmarks(views: Sequence[Landmarks], cameras: Sequence[CameraPose],
                   config: PoseConfig | None = None,
                   mv_config: MultiViewConfig | None = None) -> PoseResult:
    """Per-view BlazePose output -> one fused, gap-filled, low-passed world track."""
    config, mv_config = config or PoseConfig(), mv_config or MultiViewConfig()
    if len(views) != len(cameras) or not views:
        raise PoseError("give one camera pose per view")
    fps = views[0].fps
    if any(abs(v.fps - fps) > 0.01 * fps for v in views):
        raise PoseError("views must share one frame rate (synchronised recordings)")
    T = min(v.num_frames for v in views)
    xs, covs, oks, confs = [], [], [], []
    for lm in views:
        x, ok = camera_frame_positions(lm, config)
        conf = np.where(ok[:, None], lm.visibility, 0.0)
        xs.append(x[:T])
        oks.append(ok[:T])
        confs.append(conf[:T])
        covs.append(view_covariance(np.nan_to_num(x[:T], nan=1.0), conf[:T], mv_config))
    fused, cov, seen = fuse_views(xs, covs, cameras, oks)
    if seen.sum() < config.min_detected_fraction * T:
        missing = int(T - seen.sum())
        raise PoseError(f"no person found in {100.0 * missing / T:.0f}% of frames "
                        f"({missing} of {T}) in any view")
    pts = lowpass(fill_gaps(fused, seen), fps, config.cutoff_hz, config.filter_order)
    confidence = np.where(seen[:, None], np.max(confs, axis=0), 0.0)
    track = KeypointTrack(fps=float(fps), names=list(BLAZEPOSE_NAMES),
                          positions=pts.astype(np.float32),
                          confidence=confidence.astype(np.float32), detected=seen)
    track.validate()
    sd = np.sqrt(np.trace(cov[seen], axis1=-2, axis2=-1) / 3.0)
    quality = dict(frames=T, views=len(views), detected_frames=int(seen.sum()),
                   detected_fraction=float(seen.mean()),
                   per_view_detected_fraction=[float(o.mean()) for o in oks],
                   fused_sd_m=float(np.median(sd)), fps=float(fps),
                   config=asdict(config), multiview=asdict(mv_config))
    return PoseResult(track=track, quality=quality)


def reconstruct_multiview(video_paths: Sequence[Path], cameras: Sequence[CameraPose],
                          config: PoseConfig | None = None,
                          progress: Callable[[float], None] | None = None) -> PoseResult:
    """Synchronised videos with known camera poses -> one fused KeypointTrack."""
    config = config or PoseConfig()
    n = len(video_paths)
    views = []
    for i, path in enumerate(video_paths):
        def sub(f: float, i: int = i) -> None:
            if progress is not None:
                progress((i + f) / n)
        views.append(detect_landmarks(Path(path), config, sub))
    return fuse_landmarks(views, cameras, config)
