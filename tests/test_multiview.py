"""Multi-view fusion by inverse-covariance weighting (about 5 s: one MediaPipe pass)."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from skills.multiview import (
    CameraPose,
    MultiViewConfig,
    camera_frame_positions,
    fuse_landmarks,
    fuse_views,
    view_covariance,
)
from skills.pose import PoseConfig, PoseError, detect_landmarks
from tests.media import dancer_path


@pytest.fixture(scope="module")
def landmarks():
    return detect_landmarks(dancer_path())


FRONT = CameraPose.looking_at([0.0, -4.0, 1.2], [0.0, 0.0, 1.2])
SIDE = CameraPose.looking_at([4.0, 0.0, 1.2], [0.0, 0.0, 1.2])


def _to_cam(cam: CameraPose, xw: np.ndarray) -> np.ndarray:
    return (xw - cam.position) @ cam.rotation


def test_fusion_weights_each_view_by_its_certainty():
    rng = np.random.default_rng(0)
    truth = rng.normal([0, 0, 1], 0.3, (50, 5, 3))
    cfg = MultiViewConfig(sigma_lateral_m=0.01, sigma_depth_m=0.3)
    xs, covs = [], []
    for cam in (FRONT, SIDE):
        xc = _to_cam(cam, truth)
        ray = xc / np.linalg.norm(xc, axis=-1, keepdims=True)
        noisy = xc + ray * rng.normal(0, 0.3, (50, 5, 1))  # error along the viewing ray only
        xs.append(noisy)
        covs.append(view_covariance(noisy, np.ones((50, 5)), cfg))
    ok = [np.ones(50, bool)] * 2
    fused, cov, seen = fuse_views(xs, covs, [FRONT, SIDE], ok)
    single = xs[0] @ FRONT.rotation.T + FRONT.position
    err_single = np.linalg.norm(single - truth, axis=-1).mean()
    err_fused = np.linalg.norm(fused - truth, axis=-1).mean()
    assert seen.all()
    assert err_fused < 0.25 * err_single
    # Perpendicular views: fused variance is small in every direction.
    assert np.sqrt(np.linalg.eigvalsh(cov).max()) < 0.05


def test_fusion_matches_closed_form_and_ignores_unseen_views():
    x1 = np.array([[[1.0, 2.0, 3.0]]])
    x2 = np.array([[[3.0, 2.0, 1.0]]])
    S1 = np.diag([1.0, 1.0, 1.0])[None, None]
    S2 = np.diag([3.0, 3.0, 3.0])[None, None]
    ident = CameraPose(rotation=np.eye(3), position=np.zeros(3))
    fused, cov, _ = fuse_views([x1, x2], [S1, S2], [ident, ident], [np.ones(1, bool)] * 2)
    assert np.allclose(fused[0, 0], (3 * x1[0, 0] + x2[0, 0]) / 4)
    assert np.allclose(cov[0, 0], np.eye(3) * 0.75)
    fused, _, seen = fuse_views([x1, x2], [S1, S2], [ident, ident],
                                [np.ones(1, bool), np.zeros(1, bool)])
    assert seen.all() and np.allclose(fused, x1)


def test_two_consistent_views_of_the_dancer_fuse_to_the_same_skeleton(landmarks):
    """A second view made by moving the real first view's skeleton into a side camera."""
    cfg = PoseConfig(cutoff_hz=100.0)  # no filtering: compare exactly
    x_front, ok = camera_frame_positions(landmarks, cfg)
    xw = x_front @ FRONT.rotation.T + FRONT.position
    side = copy.deepcopy(landmarks)
    x_side = _to_cam(SIDE, xw)
    hip = x_side[:, 23:25].mean(axis=1, keepdims=True)
    side.world = (x_side - hip).astype(np.float32)
    W, H = side.width, side.height
    f = 0.5 * max(W, H) / np.tan(np.radians(cfg.fov_deg) / 2)
    side.image_xy = np.stack([(f * x_side[..., 0] / x_side[..., 2] + W / 2) / W,
                              (f * x_side[..., 1] / x_side[..., 2] + H / 2) / H],
                             axis=-1).astype(np.float32)
    track, quality = fuse_landmarks([landmarks, side], [FRONT, SIDE], cfg)
    assert quality["views"] == 2 and quality["detected_fraction"] >= 0.95
    assert np.abs(track.positions[ok] - xw[ok]).max() < 1e-3
    assert track.positions[:, :, 2].max() > 1.0  # the world is the cameras' (z up)


def test_refuses_mismatched_views(landmarks):
    other = copy.deepcopy(landmarks)
    other.fps = 30.0
    with pytest.raises(PoseError, match="frame rate"):
        fuse_landmarks([landmarks, other], [FRONT, SIDE])
    with pytest.raises(PoseError, match="one camera pose per view"):
        fuse_landmarks([landmarks], [FRONT, SIDE])
    with pytest.raises(ValueError, match="rotation"):
        CameraPose(rotation=np.ones((3, 3)), position=np.zeros(3))
