"""Foot contacts from human keypoints: which foot is planted on which frame.

Retargeting needs to know when a foot carries weight, so that it holds the robot's foot still
on the floor, and the plausibility check needs the support polygon. Per foot (left, right):

* the floor is fitted robustly: each foot keypoint (heel, toe = ``foot_index``, ankle) rests
  at its own low percentile of height over the clip (the ankle sits above the sole; MediaPipe's
  heights have a few cm of jitter, so the minimum would be an outlier);
* the foot's height above the floor is the lowest of its keypoints' heights above their rest
  heights, its speed that of the keypoints' mean, from a Savitzky-Golay derivative (a few
  frames wide: differencing noisy positions would read jitter as motion);
* contact enters when the foot is low *and* slow, and leaves only when it is clearly high *or*
  fast (hysteresis: noise near one threshold does not flicker), then gaps and runs shorter than
  a minimum duration are removed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_filter

from skills.keypoints import KeypointError, KeypointTrack

SIDES = ("left", "right")
FOOT_PARTS = ("heel", "foot_index", "ankle")


@dataclass
class ContactConfig:
    """Thresholds for 20-60 fps human tracks (metres, m/s, seconds)."""

    floor_percentile: float = 5.0  # rest height of each foot keypoint: this low percentile
    enter_height_m: float = 0.05  # above the rest height: low enough to plant
    leave_height_m: float = 0.09  # above the rest height: clearly lifted
    enter_speed_mps: float = 0.6
    leave_speed_mps: float = 0.8
    min_duration_s: float = 0.1  # shorter contact runs or gaps are dropped
    speed_window_s: float = 0.15  # Savitzky-Golay window of the speed estimate
    min_confidence: float = 0.3  # keypoints below this are not used on that frame


@dataclass
class FootContacts:
    """Per-frame contact of each foot and what it was decided from."""

    contact: np.ndarray  # [T, 2] bool: left, right foot planted
    floor_z: np.ndarray  # [2] per foot: the rest height of its lowest keypoint (the floor)
    rest_z: dict[str, float]  # rest height of each foot keypoint used
    height: np.ndarray  # [T, 2] foot height above its rest heights (m)
    speed: np.ndarray  # [T, 2] foot speed (m/s)

    @property
    def num_frames(self) -> int:
        return int(self.contact.shape[0])

    def airborne(self) -> np.ndarray:
        """[T] neither foot planted: the person is in the air (a jump) or the feet are unseen."""
        return ~self.contact.any(axis=1)


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Inclusive (first, last) frame ranges where ``mask`` is true."""
    m = np.asarray(mask, dtype=bool)
    edges = np.flatnonzero(np.diff(np.r_[0, m.astype(np.int8), 0]))
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _drop_short(mask: np.ndarray, value: bool, min_len: int, edges: bool) -> np.ndarray:
    """Flip runs of ``value`` shorter than ``min_len``; one touching the clip's start or end
    (which may have cut it) only if ``edges``."""
    out = mask.copy()
    for a, b in runs(mask == value):
        inner = a > 0 and b < len(mask) - 1
        if b - a + 1 < min_len and (inner or edges) and b - a + 1 < len(mask):
            out[a:b + 1] = not value
    return out


def _speed(p: np.ndarray, fps: float, window_s: float) -> np.ndarray:
    """|d/dt| of positions [T, 3] by a Savitzky-Golay derivative (finite differences if short)."""
    T = len(p)
    win = max(3, int(round(window_s * fps)) | 1)
    if T >= win:
        v = savgol_filter(p, win, 2, deriv=1, delta=1.0 / fps, axis=0, mode="interp")
    else:
        v = np.gradient(p, 1.0 / fps, axis=0)
    return np.linalg.norm(v, axis=1)


def detect_contacts(track: KeypointTrack, config: ContactConfig | None = None) -> FootContacts:
    """Foot contacts of ``track`` (see the module doc). Frames without a detected person hold
    the previous decision."""
    cfg = config or ContactConfig()
    track.validate()
    T = track.num_frames
    good = np.asarray(track.detected, dtype=bool)
    contact = np.zeros((T, 2), dtype=bool)
    height = np.full((T, 2), np.inf)
    speed = np.full((T, 2), np.inf)
    floor_z = np.zeros(2)
    rest: dict[str, float] = {}
    for i, side in enumerate(SIDES):
        names = [f"{side}_{p}" for p in FOOT_PARTS if f"{side}_{p}" in track.names]
        if not names:
            raise KeypointError(f"contact detection needs the {side} ankle, heel or "
                                f"foot_index keypoint (track has {len(track.names)} keypoints)")
        pts = np.stack([track.get(n).astype(np.float64) for n in names], 1)  # [T, P, 3]
        ok = np.stack([track.confidence[:, track.index(n)] >= cfg.min_confidence
                       for n in names], 1) & good[:, None] & np.all(np.isfinite(pts), axis=2)
        if not ok.any():
            continue
        rel = np.full((T, len(names)), np.inf)
        for j, n in enumerate(names):
            if ok[:, j].any():
                rest[n] = float(np.percentile(pts[ok[:, j], j, 2], cfg.floor_percentile))
                rel[ok[:, j], j] = pts[ok[:, j], j, 2] - rest[n]
        floor_z[i] = min(rest[n] for n in names if n in rest)
        height[:, i] = rel.min(axis=1)
        # speed of the mean of the keypoints, gaps filled by holding the last good position
        mean = _hold(np.where(ok[..., None], pts, np.nan))
        speed[:, i] = _speed(_hold_rows(mean), track.fps, cfg.speed_window_s)
        seen = ok.any(axis=1)
        state = False
        for t in range(T):
            if seen[t]:
                h, v = height[t, i], speed[t, i]
                if state:
                    state = not (h > cfg.leave_height_m or v > cfg.leave_speed_mps)
                else:
                    state = h < cfg.enter_height_m and v < cfg.enter_speed_mps
            contact[t, i] = state
        min_len = max(1, int(round(cfg.min_duration_s * track.fps)))
        # a short gap is jitter; so is a short lift at either end, where the speed estimate
        # has only one side to average (a short contact there is kept: it may be cut)
        contact[:, i] = _drop_short(_drop_short(contact[:, i], False, min_len, True), True,
                                    min_len, False)
    return FootContacts(contact=contact, floor_z=floor_z, rest_z=rest, height=height,
                        speed=speed)


def _hold(points: np.ndarray) -> np.ndarray:
    """Mean over keypoints [T, P, 3] -> [T, 3], NaN where none is seen."""
    out = np.full((points.shape[0], 3), np.nan)
    seen = np.isfinite(points).all(axis=2).any(axis=1)
    out[seen] = np.nanmean(points[seen], axis=1)
    return out


def _hold_rows(x: np.ndarray) -> np.ndarray:
    """Rows with NaN take the last finite row (the first finite one before any)."""
    out = x.copy()
    finite = np.isfinite(out).all(axis=1)
    if not finite.any():
        return np.zeros_like(out)
    last = out[int(np.argmax(finite))]
    for t in range(len(out)):
        if finite[t]:
            last = out[t]
        else:
            out[t] = last
    return out


AUTO, AIRBORNE, PLANTED = -1, 0, 1  # per (frame, foot) values of a contact override mask


def apply_overrides(contact: np.ndarray, overrides: np.ndarray | None) -> np.ndarray:
    """The contact mask [T, 2] with a coach's corrections: ``overrides`` [T, 2] holds
    ``PLANTED`` or ``AIRBORNE`` where a person marked the foot by hand (the detector is
    overruled there) and ``AUTO`` elsewhere."""
    out = np.asarray(contact, dtype=bool).copy()
    if overrides is None:
        return out
    ov = np.asarray(overrides)
    if ov.shape != out.shape:
        raise ValueError(f"contact overrides of shape {ov.shape} do not match the contacts "
                         f"{out.shape}")
    if not np.isin(ov, (AUTO, AIRBORNE, PLANTED)).all():
        raise ValueError("contact overrides must be -1 (auto), 0 (airborne) or 1 (planted)")
    return np.where(ov == AUTO, out, ov == PLANTED)


def agreement(a: np.ndarray, b: np.ndarray) -> float:
    """Share of (frame, foot) samples where two contact masks agree."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    if a.shape != b.shape:
        raise ValueError(f"contact masks of shapes {a.shape} and {b.shape} do not compare")
    return float((a == b).mean()) if a.size else 1.0
