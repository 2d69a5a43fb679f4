"""Pose reconstruction: MediaPipe on the real dancer clip, and each cleaning step on its output.

One MediaPipe pass over the dancer (102 frames, about 4 s on 2 cores) is shared by the module;
the whole file takes about 8 s.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from skills.keypoints import BLAZEPOSE_NAMES, KeypointTrack
from skills.pose import (
    FOOT_POINTS,
    HIPS,
    PoseConfig,
    PoseError,
    clean_track,
    detect_landmarks,
    fill_gaps,
    fit_floor,
    fix_left_right,
    lowpass,
    reconstruct_track,
    root_translation,
)
from tests.media import dancer_path, write_clip_of, write_video

IDX = {n: i for i, n in enumerate(BLAZEPOSE_NAMES)}


@pytest.fixture(scope="module")
def landmarks():
    return detect_landmarks(dancer_path())


@pytest.fixture(scope="module")
def dancer(landmarks):
    return clean_track(landmarks)


def test_person_found_in_dancer(landmarks):
    assert landmarks.num_frames == 102
    assert landmarks.fps == pytest.approx(20.0)
    assert landmarks.detected.mean() >= 0.95


def test_track_is_z_up_with_feet_on_the_floor(dancer):
    track, quality = dancer
    assert isinstance(track, KeypointTrack)
    assert track.num_frames == 102 and track.fps == pytest.approx(20.0)
    assert track.names == BLAZEPOSE_NAMES
    assert quality["detected_fraction"] >= 0.95
    p = track.positions
    head, hips = p[:, IDX["nose"], 2], p[:, HIPS, 2].mean(axis=1)
    feet = p[:, FOOT_POINTS, 2].min(axis=1)
    assert np.all(head > hips + 0.3) and np.all(hips > feet + 0.5)
    assert 1.2 < np.median(head) < 2.0  # a human's head height
    # The dancer keeps a foot down almost all the time: the lowest foot is on the floor.
    assert np.mean(np.abs(feet) < 0.05) > 0.8
    assert quality["stance_foot_height_rms_mm"] < 40
    assert quality["floor_tilt_deg"] < 10
    # She steps sideways across the picture: the root travels.
    root = p[:, HIPS].mean(axis=1)
    assert np.ptp(root[:, 0]) > 0.3
    assert np.allclose(root[0, :2], 0.0, atol=1e-5)


def test_track_is_smooth(dancer, landmarks):
    """Frame-to-frame jerk of the cleaned track is well below the raw landmarks'."""
    p = dancer.track.positions
    raw = landmarks.world
    jerk_clean = np.abs(np.diff(p, n=3, axis=0)).mean()
    jerk_raw = np.abs(np.diff(raw, n=3, axis=0)).mean()
    assert jerk_clean < jerk_raw


def test_root_translation_recovers_known_travel(landmarks):
    """Project the dancer's own skeletons with known translations; solve them back."""
    W = H = 600
    fov = 60.0
    f = 0.5 * W / np.tan(np.radians(fov) / 2)
    T = landmarks.num_frames
    truth = np.stack([np.linspace(-0.8, 0.8, T), 0.1 * np.sin(np.arange(T) / 5),
                      np.linspace(4.0, 6.0, T)], axis=1)
    P = landmarks.world.astype(np.float64) + truth[:, None, :]
    uv = np.stack([(f * P[..., 0] / P[..., 2] + W / 2) / W,
                   (f * P[..., 1] / P[..., 2] + H / 2) / H], axis=-1)
    got = root_translation(landmarks.world, uv, np.ones((T, 33)), W, H, fov)
    assert np.abs(got - truth).max() < 1e-6


def test_left_right_swaps_are_undone(landmarks):
    world = landmarks.world.astype(np.float64).copy()
    left = [IDX[f"left_{p}"] for p in ("hip", "knee", "ankle", "heel", "foot_index")]
    right = [IDX[f"right_{p}"] for p in ("hip", "knee", "ankle", "heel", "foot_index")]
    bad = world.copy()
    bad[40:46, left + right] = world[40:46, right + left]
    swaps = fix_left_right(bad, landmarks.detected.copy())
    assert swaps == 6
    assert np.allclose(bad, world)
    assert fix_left_right(world.copy(), landmarks.detected.copy()) == 0


def test_gaps_are_filled_and_flagged(landmarks):
    lm = copy.deepcopy(landmarks)
    lm.detected[30:36] = False
    lm.world[30:36] = np.nan
    lm.image_xy[30:36] = np.nan
    track, quality = clean_track(lm)
    assert np.all(np.isfinite(track.positions))
    assert not track.detected[30:36].any() and track.detected[:30].all()
    assert np.all(track.confidence[30:36] <= 0.5 * 1.0 + 1e-6)
    assert track.confidence[30:36].mean() > 0.2  # a short gap: still usable, less trusted
    assert quality["longest_gap_frames"] == 6 and quality["gaps"] == 1
    step = np.linalg.norm(np.diff(track.positions[28:39], axis=0), axis=-1).max()
    assert step < 0.2  # bridged smoothly, no jump
    lm.detected[40:60] = False  # a 1 s gap is longer than max_gap_s: no confidence there
    track, quality = clean_track(lm)
    assert np.all(track.confidence[40:60] == 0) and quality["long_gap"]


def test_fails_when_no_person_in_most_frames(landmarks):
    lm = copy.deepcopy(landmarks)
    lm.detected[:82] = False
    with pytest.raises(PoseError, match=r"no person found in 80% of frames \(82 of 102\)"):
        clean_track(lm)


def test_camera_follows_keeps_root_in_place(landmarks):
    track, quality = clean_track(landmarks, PoseConfig(camera_follows=True))
    root = track.positions[:, HIPS].mean(axis=1)
    assert np.ptp(root[:, 0]) < 0.05 and np.ptp(root[:, 1]) < 0.05
    assert quality["root_travel_m"] < 0.05


def test_planted_feet_slide_less_and_travel_stays(landmarks):
    loose, q_loose = clean_track(landmarks, PoseConfig(plant_feet=False))
    planted, q = clean_track(landmarks)
    assert q["foot_skate_mm_per_frame"] < 0.7 * q_loose["foot_skate_mm_per_frame"]
    assert q["foot_skate_before_planting_mm_per_frame"] == pytest.approx(
        q_loose["foot_skate_mm_per_frame"])
    root = planted.positions[:, HIPS].mean(axis=1)
    root_loose = loose.positions[:, HIPS].mean(axis=1)
    assert np.abs(root[:, :2] - root_loose[:, :2]).max() < 0.3  # the video's path, kept
    assert np.allclose(planted.positions[..., 2], loose.positions[..., 2])  # heights as they were


def test_lowpass_is_zero_phase_and_cuts_high_frequencies():
    fps = 50.0
    t = np.arange(200) / fps
    slow = np.sin(2 * np.pi * 1.0 * t)
    fast = 0.3 * np.sin(2 * np.pi * 15.0 * t)
    out = lowpass((slow + fast)[:, None], fps, cutoff_hz=5.0)[:, 0]
    inner = slice(20, -20)
    assert np.abs(out[inner] - slow[inner]).max() < 0.02  # no lag, fast part gone
    assert np.allclose(lowpass(slow[:, None], fps, cutoff_hz=30.0)[:, 0], slow)  # >= Nyquist


def test_fit_floor_finds_tilted_plane_despite_swing_points():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-1, 1, (300, 2))
    normal = np.array([0.1, -0.05, 1.0])
    normal /= np.linalg.norm(normal)
    z = -(normal[0] * xy[:, 0] + normal[1] * xy[:, 1]) / normal[2] + 0.3
    z = z + rng.normal(0, 0.005, 300)
    z[::4] += rng.uniform(0.1, 0.5, 75)  # feet in the air
    got, height, keep = fit_floor(np.c_[xy, z], ridge=1e-4)
    assert np.degrees(np.arccos(got @ normal)) < 1.0
    assert height == pytest.approx(0.3, abs=0.01)
    assert not keep[::4].any()


def test_fill_gaps_interpolates_and_holds_ends():
    x = np.array([[0.0], [np.nan], [2.0], [np.nan]])
    out = fill_gaps(x, np.array([True, False, True, False]))
    assert out[:, 0].tolist() == [0.0, 1.0, 2.0, 2.0]


def test_video_without_a_person_fails_with_reason(tmp_path):
    path = write_video(tmp_path / "empty_room.avi", n=20, size=(160, 120))
    with pytest.raises(PoseError, match="no person found in 100% of frames"):
        reconstruct_track(path)


def test_reconstruct_reports_progress(tmp_path):
    # The first 30 frames at half size: a cheap end-to-end run through the public API.
    out = write_clip_of(dancer_path(), tmp_path / "short.avi", 30, (300, 300))
    seen: list[float] = []
    track, quality = reconstruct_track(out, PoseConfig(cutoff_hz=4.0), progress=seen.append)
    assert track.num_frames == 30
    assert seen == sorted(seen) and seen[-1] == pytest.approx(1.0) and len(seen) >= 10
    assert quality["config"]["cutoff_hz"] == 4.0
