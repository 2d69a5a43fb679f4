"""Foot contacts from keypoints (skills/contacts.py) on motions whose contacts are known: a
keyframed walk and a squat built as noisy KeypointTracks, and the BallPlay-M mocap clips (their
clean feet give the truth, the detector sees them with MediaPipe-like noise)."""

from __future__ import annotations

import numpy as np
import pytest

from skills.contacts import ContactConfig, agreement, detect_contacts, runs
from skills.importers.ballplay import keypoints_from_clip, load_tensor
from skills.keypoints import KeypointError, KeypointTrack
from tests.helpers import shared_file

NAMES = ["nose", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist",
         "right_wrist", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle",
         "right_ankle", "left_heel", "right_heel", "left_foot_index", "right_foot_index"]
ANKLE_Z = 0.08  # ankle above the sole
HALF_WIDTH = 0.1  # hip and foot lateral offset


def _body(feet: np.ndarray, pelvis: np.ndarray) -> np.ndarray:
    """Keypoints [T, K, 3] of a simple person: ``feet`` [T, 2, 3] ankle positions (left,
    right), ``pelvis`` [T, 3]; knees between hips and ankles, pushed forwards."""
    T = len(pelvis)
    out = np.zeros((T, len(NAMES), 3))
    idx = {n: i for i, n in enumerate(NAMES)}
    for s, side in enumerate(("left", "right")):
        y = HALF_WIDTH if side == "left" else -HALF_WIDTH
        hip = pelvis + [0, y, 0]
        ankle = feet[:, s]
        knee = (hip + ankle) / 2
        knee[:, 0] += np.sqrt(np.clip(0.45 ** 2 - np.sum((hip - ankle) ** 2, 1) / 4, 0, None))
        sh = pelvis + [0, 1.8 * y, 0.5]
        out[:, idx[f"{side}_hip"]] = hip
        out[:, idx[f"{side}_knee"]] = knee
        out[:, idx[f"{side}_ankle"]] = ankle
        out[:, idx[f"{side}_heel"]] = ankle + [-0.05, 0, -ANKLE_Z + 0.01]
        out[:, idx[f"{side}_foot_index"]] = ankle + [0.15, 0, -ANKLE_Z + 0.01]
        out[:, idx[f"{side}_shoulder"]] = sh
        out[:, idx[f"{side}_elbow"]] = sh + [0.05, 0.05 * np.sign(y), -0.28]
        out[:, idx[f"{side}_wrist"]] = sh + [0.15, 0.05 * np.sign(y), -0.5]
    out[:, idx["nose"]] = pelvis + [0.08, 0, 0.72]
    return out


def mediapipe_noise(pts: np.ndarray, fps: float, seed: int, std: float = 0.01,
                    drift: float = 0.015, spikes: float = 0.03) -> np.ndarray:
    """Jitter like MediaPipe's world landmarks: white noise, a slowly wandering error per
    keypoint (a few cm) and a few frames with a keypoint off by ~4 cm."""
    rng = np.random.default_rng(seed)
    T = len(pts)
    out = pts + rng.normal(0, std, pts.shape)
    k = max(1, int(fps * 0.3))
    slow = rng.normal(0, 1, (T + k, *pts.shape[1:]))
    slow = np.stack([slow[i:i + k].mean(0) for i in range(T)]) * np.sqrt(k) * drift
    out += slow
    hit = rng.random(pts.shape[:2]) < spikes
    out[hit] += rng.normal(0, 0.04, (int(hit.sum()), 3))
    return out


def _track(pts: np.ndarray, fps: float) -> KeypointTrack:
    T = len(pts)
    return KeypointTrack(fps=fps, names=list(NAMES), positions=pts,
                         confidence=np.full((T, len(NAMES)), 0.9), detected=np.ones(T, bool))


def walk(fps: float = 30.0, seconds: float = 4.0, period: float = 1.1, step: float = 0.6,
         noise_seed: int | None = 0) -> tuple[KeypointTrack, np.ndarray]:
    """A keyframed walk: each foot on the floor 60 % of its cycle, swinging ``2 * step``
    forwards with a 12 cm lift otherwise; the pelvis moves steadily. Returns the track and the
    true contacts [T, 2]."""
    t = np.arange(int(seconds * fps)) / fps
    stance_share = 0.6
    feet = np.zeros((len(t), 2, 3))
    truth = np.zeros((len(t), 2), bool)
    for s in range(2):
        phase = (t / period + 0.5 * s) % 1.0
        cycle = np.floor(t / period + 0.5 * s)
        swing = np.clip((phase - stance_share) / (1 - stance_share), 0, 1)
        x = 2 * step * (cycle + (3 * swing ** 2 - 2 * swing ** 3)) - step * s
        feet[:, s, 0] = x
        feet[:, s, 1] = HALF_WIDTH if s == 0 else -HALF_WIDTH
        feet[:, s, 2] = ANKLE_Z + 0.12 * np.sin(np.pi * swing)
        truth[:, s] = phase < stance_share
    pelvis = np.c_[feet[:, :, 0].mean(1), np.zeros(len(t)), np.full(len(t), 0.92)]
    pts = _body(feet, pelvis)
    if noise_seed is not None:
        pts = mediapipe_noise(pts, fps, noise_seed)
    return _track(pts, fps), truth


def squat(fps: float = 20.0, seconds: float = 6.0, depth: float = 0.35,
          noise_seed: int | None = 0) -> KeypointTrack:
    """Two squats with the feet planted throughout (both feet in contact on every frame)."""
    t = np.arange(int(seconds * fps)) / fps
    feet = np.zeros((len(t), 2, 3))
    feet[:, 0] = [0, HALF_WIDTH, ANKLE_Z]
    feet[:, 1] = [0, -HALF_WIDTH, ANKLE_Z]
    z = 0.92 - depth * 0.5 * (1 - np.cos(2 * np.pi * t / (seconds / 2)))
    pelvis = np.c_[-0.25 * (0.92 - z), np.zeros(len(t)), z]
    pts = _body(feet, pelvis)
    if noise_seed is not None:
        pts = mediapipe_noise(pts, fps, noise_seed)
    return _track(pts, fps)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_walk_contacts_agree_with_the_keyframes(seed):
    for fps in (20.0, 30.0, 60.0):
        track, truth = walk(fps=fps, noise_seed=seed)
        fc = detect_contacts(track)
        assert fc.contact.shape == truth.shape
        assert agreement(fc.contact, truth) >= 0.95, (fps, agreement(fc.contact, truth))
        # every stance phase is found as one run (no flicker inside it)
        for s in range(2):
            assert abs(len(runs(fc.contact[:, s])) - len(runs(truth[:, s]))) <= 1
        assert np.all(np.abs(fc.floor_z) < 0.03)  # the floor is at the soles' height


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_squat_feet_never_leave_the_floor(seed):
    track = squat(noise_seed=seed)
    fc = detect_contacts(track)
    assert fc.contact.mean() >= 0.98
    assert not fc.airborne().any()


def test_lifted_and_jumping_feet_are_not_planted():
    track, truth = walk(noise_seed=None)
    pts = track.positions.copy()
    jump = slice(40, 55)  # the whole person 30 cm in the air
    pts[jump, :, 2] += 0.3
    truth[jump] = False
    fc = detect_contacts(_track(pts, track.fps))
    assert fc.airborne()[42:53].all()
    assert agreement(fc.contact, truth) >= 0.95
    # hysteresis: a planted foot whose height hovers between the two thresholds stays planted
    sq = squat(noise_seed=None)
    pts = sq.positions.copy()
    cfg = ContactConfig()
    mid = 0.5 * (cfg.enter_height_m + cfg.leave_height_m)
    feet = [NAMES.index(n) for n in ("left_ankle", "left_heel", "left_foot_index")]
    wobble = mid * (np.arange(len(pts)) % 2)  # every other frame
    pts[:, feet, 2] += np.where(np.arange(len(pts)) > 10, wobble, 0.0)[:, None]
    fc = detect_contacts(_track(pts, sq.fps), ContactConfig(speed_window_s=0.0))
    assert fc.contact[:, 0].all()


def test_missing_feet_are_refused_and_unseen_frames_hold():
    track, _ = walk(noise_seed=None)
    keep = [i for i, n in enumerate(NAMES) if not n.startswith("left_") or "hip" in n]
    bad = KeypointTrack(fps=track.fps, names=[NAMES[i] for i in keep],
                        positions=track.positions[:, keep], confidence=track.confidence[:, keep],
                        detected=track.detected)
    with pytest.raises(KeypointError, match="left ankle, heel or foot_index"):
        detect_contacts(bad)
    sq = squat(noise_seed=None)
    sq.detected[30:36] = False
    sq.positions[30:36] = np.nan
    fc = detect_contacts(sq)
    assert fc.contact[25:40].all()


def _ballplay_truth(arr: np.ndarray, fps: float) -> np.ndarray:
    """Contacts of the clean mocap feet: the toe or ankle body within 3 cm of its resting
    height and the foot slower than 0.4 m/s (mocap has no jitter, so plain rules hold)."""
    track = keypoints_from_clip(arr, fps)
    out = np.zeros((track.num_frames, 2), bool)
    for s, side in enumerate(("left", "right")):
        toe, ankle = track.get(f"{side}_foot_index"), track.get(f"{side}_ankle")
        low = np.minimum(toe[:, 2] - np.percentile(toe[:, 2], 5),
                         ankle[:, 2] - np.percentile(ankle[:, 2], 5))
        v = np.linalg.norm(np.gradient((toe + ankle) / 2, 1 / fps, axis=0), axis=1)
        out[:, s] = (low < 0.03) & (v < 0.4)
    return out


@pytest.mark.parametrize("clip", ["001_007pickle_pick_000.pt", "031_015pickle_layup_001_001.pt"])
def test_ballplay_contacts_agree_with_the_mocap(clip):
    arr = load_tensor(shared_file(f"ballplay/{clip}"))
    truth = _ballplay_truth(arr, 60.0)
    assert truth.any(axis=0).all()  # both feet plant somewhere in both clips
    clean = keypoints_from_clip(arr, 60.0)
    assert agreement(detect_contacts(clean).contact, truth) >= 0.94
    for seed in (0, 1):
        noisy = keypoints_from_clip(arr, 60.0)
        noisy.positions = mediapipe_noise(noisy.positions, 60.0, seed, std=0.008)
        fc = detect_contacts(noisy)
        assert agreement(fc.contact, truth) >= 0.93, agreement(fc.contact, truth)
