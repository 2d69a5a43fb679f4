"""Monocular 3D human pose: video -> MediaPipe BlazePose -> a clean, world-placed KeypointTrack.

MediaPipe's pose landmarker (the ``mp.solutions.pose`` API of mediapipe 0.10.21, whose *full*
model ships inside the wheel: model_complexity 1, the only one usable offline) gives per frame
33 landmarks in metres, centred between the hips, in camera-aligned axes (x right, y down,
z away from the camera), plus their normalised image positions. This module turns that into
a track a retargeter can use:

1. left/right consistency: a limb group whose left and right labels fit the previous frame
   much better swapped is swapped back (BlazePose flips legs when the body turns);
2. the root's travel: per frame, the camera-frame translation of the hip-centred skeleton that
   best projects its landmarks onto their 2D image positions (linear least squares). Depth
   follows from the person's size in the image and an assumed field of view; sideways travel
   hardly depends on that assumption. When the camera followed the person, horizontal travel
   is kept in place;
3. gaps where no person was found are filled by linear interpolation (ends held); bridged
   frames are not ``detected`` and carry half the interpolated confidence (none in gaps
   longer than ``max_gap_s``);
4. a zero-phase Butterworth low-pass (``scipy.signal.sosfiltfilt``) with a cut-off parameter;
5. the world frame: camera axes rotated to z up, then the floor plane fitted to the lowest
   foot landmark of each stance frame (iteratively dropping swing and jump frames), rotated
   level and moved to z = 0; the first frame's root sits above the origin;
6. planted feet: while a foot is on the floor the body moves over it instead of sliding it
   (the image-based travel still sets the overall path; see ``plant_feet``).
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.signal import butter, sosfiltfilt
from scipy.spatial.transform import Rotation

from skills.keypoints import BLAZEPOSE_NAMES, KeypointTrack
from skills.video import VideoError, iter_frames, probe_video, stream_info

K = len(BLAZEPOSE_NAMES)
_IDX = {n: i for i, n in enumerate(BLAZEPOSE_NAMES)}
FOOT_POINTS = [_IDX[n] for n in ("left_heel", "right_heel", "left_foot_index", "right_foot_index")]
HIPS = [_IDX["left_hip"], _IDX["right_hip"]]
# Limb groups checked for left/right label swaps, as (left indices, right indices).
_SIDE_GROUPS: dict[str, tuple[list[int], list[int]]] = {}
for _group, _parts in {
    "legs": ("hip", "knee", "ankle", "heel", "foot_index"),
    "arms": ("shoulder", "elbow", "wrist", "pinky", "index", "thumb"),
}.items():
    _SIDE_GROUPS[_group] = ([_IDX[f"left_{p}"] for p in _parts],
                            [_IDX[f"right_{p}"] for p in _parts])
# Camera axes (x right, y down, z forward) -> z-up world (x right, y forward, z up).
CAM_TO_ZUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
MAX_PROCESS_SIDE = 1280  # frames are scaled down to this before MediaPipe (it works at 256 px)


class PoseError(ValueError):
    """Reconstruction failed; the message says why (e.g. no person found in most frames)."""


@dataclass
class PoseConfig:
    """How a video becomes a keypoint track."""

    cutoff_hz: float = 6.0  # low-pass cut-off; >= fps/2 disables filtering
    filter_order: int = 4
    camera_follows: bool = False  # the camera tracked the person: keep the root in place
    fov_deg: float = 60.0  # assumed field of view across the longer image side
    min_detection_confidence: float = 0.5
    min_tracking_confidence: float = 0.5
    min_detected_fraction: float = 0.5  # fail below this share of frames with a person
    max_gap_s: float = 0.5  # longer gaps are still bridged but reported
    swap_ratio: float = 0.5  # swap a limb group when swapped labels fit this much better
    max_duration_s: float = 120.0
    plant_feet: bool = True  # move the root so that feet on the floor do not slide
    contact_height_m: float = 0.04  # a foot this close to the floor is in contact
    drift_tau_s: float = 1.0  # how fast the planted root returns to the image estimate


@dataclass
class Landmarks:
    """Raw per-frame BlazePose output (NaN where no person was found)."""

    fps: float
    width: int
    height: int
    world: np.ndarray  # [T, K, 3] metres, hip-centred, camera axes
    image_xy: np.ndarray  # [T, K, 2] normalised image coordinates
    visibility: np.ndarray  # [T, K]
    detected: np.ndarray  # [T] bool

    @property
    def num_frames(self) -> int:
        return int(self.detected.shape[0])


@dataclass
class PoseResult:
    """The track and a quality report (JSON-ready); unpacks as ``track, quality``."""

    track: KeypointTrack
    quality: dict = field(default_factory=dict)

    def __iter__(self) -> Iterator:
        return iter((self.track, self.quality))


# ---------------------------------------------------------------- detection


def _prefetch(frames: Iterator[np.ndarray], depth: int = 8) -> Iterator[np.ndarray]:
    """Decode in a thread (OpenCV releases the GIL) while MediaPipe works on the last frame."""
    q: queue.Queue = queue.Queue(maxsize=depth)
    done = object()
    error: list[BaseException] = []

    def work() -> None:
        try:
            for frame in frames:
                q.put(frame)
        except BaseException as exc:  # re-raised in the consumer
            error.append(exc)
        finally:
            q.put(done)

    thread = threading.Thread(target=work, daemon=True)
    thread.start()
    while True:
        item = q.get()
        if item is done:
            break
        yield item
    thread.join()
    if error:
        raise error[0]


def detect_landmarks(video_path: Path, config: PoseConfig | None = None,
                     progress: Callable[[float], None] | None = None) -> Landmarks:
    """Run BlazePose (full model, video mode) over every frame; ``progress(frames done/total)``."""
    import mediapipe as mp  # heavy; imported only where used

    config = config or PoseConfig()
    path = Path(video_path)
    fps, declared = stream_info(path)
    if fps is None or declared is None:  # the container does not say: count by decoding
        info = probe_video(path, config.max_duration_s)
        fps, declared = info.fps, info.frame_count
    if declared / fps > config.max_duration_s + 1.0:
        raise VideoError(f"{path.name}: the video is {declared / fps:.1f} s long, longer than "
                         f"the {config.max_duration_s:g} s allowed")
    limit = int(np.floor(config.max_duration_s * fps + 1e-6))
    world, image_xy, vis, detected = [], [], [], []
    nan_world, nan_xy, zero_vis = np.full((K, 3), np.nan), np.full((K, 2), np.nan), np.zeros(K)
    step = max(1, declared // 50)
    width = height = 0
    with mp.solutions.pose.Pose(
        static_image_mode=False, model_complexity=1, smooth_landmarks=True,
        enable_segmentation=False,
        min_detection_confidence=config.min_detection_confidence,
        min_tracking_confidence=config.min_tracking_confidence,
    ) as pose:
        for t, frame in enumerate(_prefetch(iter_frames(path))):
            if t >= limit:
                raise VideoError(f"{path.name}: the video is longer than the "
                                 f"{config.max_duration_s:g} s allowed")
            if t == 0:
                height, width = frame.shape[:2]
            scale = MAX_PROCESS_SIDE / max(width, height)
            if scale < 1.0:
                frame = cv2.resize(frame, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            result = pose.process(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
            if result.pose_world_landmarks is not None and result.pose_landmarks is not None:
                il = result.pose_landmarks.landmark
                world.append([(p.x, p.y, p.z) for p in result.pose_world_landmarks.landmark])
                image_xy.append([(p.x, p.y) for p in il])
                vis.append([p.visibility for p in il])
                detected.append(True)
            else:
                world.append(nan_world)
                image_xy.append(nan_xy)
                vis.append(zero_vis)
                detected.append(False)
            if progress is not None and t % step == 0:
                progress(min(1.0, (t + 1) / declared))
    total = len(detected)
    if total < 2:
        raise VideoError(f"{path.name}: the video has {total} decodable frame(s)")
    if total < declared - max(2, int(0.02 * declared)):
        raise VideoError(f"{path.name}: the file is truncated or corrupt: the container "
                         f"announces {declared} frames but only {total} decode")
    if progress is not None:
        progress(1.0)
    return Landmarks(fps=float(fps), width=int(width), height=int(height),
                     world=np.asarray(world, np.float32), image_xy=np.asarray(image_xy, np.float32),
                     visibility=np.asarray(vis, np.float32), detected=np.asarray(detected, bool))


# ---------------------------------------------------------------- cleaning steps


def fix_left_right(world: np.ndarray, detected: np.ndarray, ratio: float = 0.5,
                   arrays: tuple[np.ndarray, ...] = ()) -> int:
    """Undo left/right label flips in place, per limb group, against the previous frame.

    ``arrays`` ([T, K, ...]) are swapped along with ``world``. Returns the number of swaps.
    """
    swaps = 0
    prev = None
    for t in np.flatnonzero(detected):
        if prev is not None:
            for left, right in _SIDE_GROUPS.values():
                same = np.linalg.norm(world[t, left] - world[prev, left], axis=-1).sum() + \
                    np.linalg.norm(world[t, right] - world[prev, right], axis=-1).sum()
                flip = np.linalg.norm(world[t, right] - world[prev, left], axis=-1).sum() + \
                    np.linalg.norm(world[t, left] - world[prev, right], axis=-1).sum()
                if flip < ratio * same and same > 0.02 * len(left):
                    for arr in (world, *arrays):
                        arr[t, left + right] = arr[t, right + left]
                    swaps += 1
        prev = t
    return swaps


def root_translation(world: np.ndarray, image_xy: np.ndarray, weight: np.ndarray,
                     width: int, height: int, fov_deg: float) -> np.ndarray:
    """[T, 3] camera-frame translation of each hip-centred skeleton, by linear least squares.

    With normalised camera coordinates a = (u - cx) / f, b = (v - cy) / f of landmark P + t:
    a (Z + tz) = X + tx and b (Z + tz) = Y + ty, linear in t. Frames that are not finite
    come back NaN.
    """
    f = 0.5 * max(width, height) / np.tan(np.radians(fov_deg) / 2.0)
    a = (image_xy[..., 0] * width - 0.5 * width) / f  # [T, K]
    b = (image_xy[..., 1] * height - 0.5 * height) / f
    X, Y, Z = world[..., 0], world[..., 1], world[..., 2]
    w = np.where(np.isfinite(a) & np.isfinite(X), np.clip(weight, 0.05, 1.0), 0.0)
    a, b, X, Y, Z = (np.nan_to_num(v) for v in (a, b, X, Y, Z))
    T = world.shape[0]
    A = np.zeros((T, 2 * K, 3))
    A[:, :K, 0] = 1.0
    A[:, :K, 2] = -a
    A[:, K:, 1] = 1.0
    A[:, K:, 2] = -b
    rhs = np.concatenate([a * Z - X, b * Z - Y], axis=1)
    W = np.concatenate([w, w], axis=1)
    AtW = A.transpose(0, 2, 1) * W[:, None, :]
    M = AtW @ A + 1e-9 * np.eye(3)
    ok = W.sum(axis=1) > 0
    out = np.full((T, 3), np.nan)
    if ok.any():
        out[ok] = np.linalg.solve(M[ok], (AtW[ok] @ rhs[ok][..., None]))[..., 0]
    return out


def fill_gaps(x: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Linear interpolation over time (axis 0) across frames that are not ``valid``."""
    T = x.shape[0]
    if valid.all():
        return x.copy()
    idx = np.flatnonzero(valid)
    if idx.size == 0:
        raise PoseError("nothing to interpolate from: no valid frame")
    flat = x.reshape(T, -1)
    out = np.empty_like(flat, dtype=np.float64)
    t = np.arange(T)
    for j in range(flat.shape[1]):
        out[:, j] = np.interp(t, idx, flat[idx, j])
    return out.reshape(x.shape)


def gap_lengths(valid: np.ndarray) -> list[int]:
    """Lengths of the runs of invalid frames."""
    runs, n = [], 0
    for v in valid:
        if not v:
            n += 1
        elif n:
            runs.append(n)
            n = 0
    if n:
        runs.append(n)
    return runs


def _short_gap_mask(valid: np.ndarray, max_len: int) -> np.ndarray:
    """True on invalid frames that lie in a gap of at most ``max_len`` frames."""
    out = np.zeros(valid.shape[0], bool)
    t = 0
    while t < valid.shape[0]:
        if valid[t]:
            t += 1
            continue
        end = t
        while end < valid.shape[0] and not valid[end]:
            end += 1
        out[t:end] = (end - t) <= max_len
        t = end
    return out


def lowpass(x: np.ndarray, fps: float, cutoff_hz: float, order: int = 4) -> np.ndarray:
    """Zero-phase Butterworth low-pass along time; identity when the cut-off is >= Nyquist."""
    if cutoff_hz >= 0.5 * fps * 0.999 or x.shape[0] < 3:
        return np.asarray(x, np.float64).copy()
    sos = butter(order, cutoff_hz, btype="low", fs=fps, output="sos")
    padlen = min(3 * (2 * sos.shape[0] + 1), x.shape[0] - 1)
    return sosfiltfilt(sos, np.asarray(x, np.float64), axis=0, padlen=padlen)


def fit_floor(points: np.ndarray, ridge: float = 0.05, iters: int = 4,
              band_m: float = 0.04) -> tuple[np.ndarray, float, np.ndarray]:
    """Fit z = a x + b y + c to per-frame lowest foot points [N, 3] (z up), robustly.

    Points above the plane by more than ``band_m`` (a swinging foot, a jump) are dropped and
    the fit repeated; ``ridge`` keeps the plane level when the feet barely travel.
    Returns (unit normal, height c, inlier mask).
    """
    keep = np.ones(len(points), bool)
    coef = np.array([0.0, 0.0, float(np.median(points[:, 2]))])
    for _ in range(iters):
        P = points[keep]
        if len(P) < 3:
            break
        A = np.c_[P[:, 0] - P[:, 0].mean(), P[:, 1] - P[:, 1].mean(), np.ones(len(P))]
        reg = np.diag([ridge * len(P), ridge * len(P), 0.0])
        sol = np.linalg.solve(A.T @ A + reg, A.T @ P[:, 2])
        coef = np.array([sol[0], sol[1],
                         sol[2] - sol[0] * P[:, 0].mean() - sol[1] * P[:, 1].mean()])
        resid = points[:, 2] - (coef[0] * points[:, 0] + coef[1] * points[:, 1] + coef[2])
        new_keep = resid < band_m
        if new_keep.sum() < 3 or np.array_equal(new_keep, keep):
            keep = new_keep if new_keep.sum() >= 3 else keep
            break
        keep = new_keep
    normal = np.array([-coef[0], -coef[1], 1.0])
    return normal / np.linalg.norm(normal), float(coef[2]), keep


_SIDE_FEET = [[_IDX[f"{s}_heel"], _IDX[f"{s}_foot_index"]] for s in ("left", "right")]


def foot_contacts(pts: np.ndarray, contact_height_m: float) -> np.ndarray:
    """[T, 2] (left, right): that foot's lowest point is within ``contact_height_m`` of z=0."""
    return np.stack([pts[:, idx, 2].min(axis=1) < contact_height_m for idx in _SIDE_FEET], 1)


def foot_skate(pts: np.ndarray, fps: float, contact_height_m: float) -> float:
    """Mean horizontal step (m per frame) of feet in contact in two consecutive frames."""
    contact = foot_contacts(pts, contact_height_m)
    steps = []
    for side, idx in enumerate(_SIDE_FEET):
        foot = pts[:, idx, :2].mean(axis=1)
        both = contact[1:, side] & contact[:-1, side]
        steps.append(np.linalg.norm(np.diff(foot, axis=0), axis=1)[both])
    steps = np.concatenate(steps)
    return float(steps.mean()) if steps.size else 0.0


def plant_feet(pts: np.ndarray, fps: float, contact_height_m: float,
               drift_tau_s: float) -> np.ndarray:
    """Shift each frame horizontally so that feet in contact stay where they are.

    While a foot is down, the root moves by minus that foot's motion relative to the body
    (the body walks over its planted foot); in flight it follows the image-based estimate.
    A complementary filter with time constant ``drift_tau_s`` pulls it back to the estimate,
    so the overall travel stays the video's.
    """
    T = pts.shape[0]
    contact = foot_contacts(pts, contact_height_m)
    heights = np.stack([pts[:, idx, 2].min(axis=1) for idx in _SIDE_FEET], 1)
    root = pts[:, HIPS, :2].mean(axis=1)
    feet_rel = np.stack([pts[:, idx, :2].mean(axis=1) for idx in _SIDE_FEET], 1) - root[:, None]
    planted = root.copy()
    gain = min(1.0, 1.0 / (fps * max(drift_tau_s, 1e-3)))
    for t in range(1, T):
        down = contact[t] & contact[t - 1]
        if down.all():  # both feet down: the lower one carries the weight
            down = heights[t] == heights[t].min()
        if down.any():
            step = -(feet_rel[t, down] - feet_rel[t - 1, down]).mean(axis=0)
        else:
            step = root[t] - root[t - 1]
        planted[t] = planted[t - 1] + step
        planted[t] += gain * (root[t] - planted[t])
    out = pts.copy()
    out[..., :2] += (planted - root)[:, None, :]
    return out


# ---------------------------------------------------------------- the whole cleaning


def clean_track(lm: Landmarks, config: PoseConfig | None = None) -> PoseResult:
    """Raw landmarks -> world-placed, filtered KeypointTrack and its quality report."""
    config = config or PoseConfig()
    T = lm.num_frames
    detected = lm.detected.copy()
    n_det = int(detected.sum())
    if n_det == 0 or n_det < config.min_detected_fraction * T:
        missing = T - n_det
        raise PoseError(f"no person found in {100.0 * missing / max(T, 1):.0f}% of frames "
                        f"({missing} of {T}); film the whole body, well lit, one person in view")
    world = lm.world.astype(np.float64).copy()
    image_xy = lm.image_xy.astype(np.float64).copy()
    vis = lm.visibility.astype(np.float64).copy()
    swaps = fix_left_right(world, detected, config.swap_ratio, arrays=(image_xy, vis))

    trans = root_translation(world, image_xy, vis, lm.width, lm.height, config.fov_deg)
    valid = detected & np.all(np.isfinite(trans), axis=1)
    if config.camera_follows:
        med = np.nanmedian(trans[valid], axis=0)
        trans[:, 0], trans[:, 2] = med[0], med[2]  # keep sideways and depth in place
    gaps = gap_lengths(valid)
    world = fill_gaps(world, valid)
    trans = fill_gaps(trans, valid)
    image_xy = fill_gaps(image_xy, valid)
    world = lowpass(world, lm.fps, config.cutoff_hz, config.filter_order)
    trans = lowpass(trans, lm.fps, config.cutoff_hz, config.filter_order)

    pts = (world + trans[:, None, :]) @ CAM_TO_ZUP.T  # [T, K, 3] z up, camera at origin
    feet = pts[:, FOOT_POINTS]
    lowest = feet[np.arange(T), np.argmin(feet[..., 2], axis=1)]
    normal, _, inliers = fit_floor(lowest[valid])
    rot, _ = Rotation.align_vectors([[0.0, 0.0, 1.0]], [normal])
    R = rot.as_matrix()
    pts = pts @ R.T
    lowest_r = lowest @ R.T
    floor_z = float(np.median(lowest_r[valid][inliers, 2]))
    root = pts[:, HIPS].mean(axis=1)
    offset = np.array([root[0, 0], root[0, 1], floor_z])
    pts = pts - offset
    root = root - offset
    lowest_r = lowest_r - offset
    skate_before = foot_skate(pts, lm.fps, config.contact_height_m)
    if config.plant_feet and not config.camera_follows:
        pts = plant_feet(pts, lm.fps, config.contact_height_m, config.drift_tau_s)
        root = pts[:, HIPS].mean(axis=1)

    # Bridged frames keep half the interpolated confidence in short gaps, none in long ones.
    bridged = np.clip(fill_gaps(vis, valid), 0.0, 1.0) * 0.5 * _short_gap_mask(
        valid, int(round(config.max_gap_s * lm.fps)))[:, None]
    confidence = np.where(valid[:, None], np.clip(vis, 0.0, 1.0), bridged)
    track = KeypointTrack(fps=float(lm.fps), names=list(BLAZEPOSE_NAMES),
                          positions=pts.astype(np.float32),
                          confidence=confidence.astype(np.float32),
                          detected=valid.copy(), image_xy=image_xy.astype(np.float32))
    track.validate()
    head = pts[:, [_IDX["left_eye"], _IDX["right_eye"]]].mean(axis=1)[:, 2]
    stance = lowest_r[valid][inliers, 2]
    max_gap = max(gaps, default=0)
    quality = dict(
        frames=T, detected_frames=n_det, detected_fraction=n_det / T,
        gaps=len(gaps), longest_gap_frames=max_gap,
        long_gap=bool(max_gap > config.max_gap_s * lm.fps), left_right_swaps=swaps,
        mean_visibility=float(vis[valid].mean()),
        floor_tilt_deg=float(np.degrees(np.arccos(np.clip(normal[2], -1.0, 1.0)))),
        stance_frames=int(inliers.sum()),
        stance_foot_height_rms_mm=float(1000.0 * np.sqrt(np.mean(stance ** 2))),
        eye_height_m=float(np.median(head[valid])),
        foot_skate_mm_per_frame=float(1000.0 * foot_skate(pts, lm.fps,
                                                          config.contact_height_m)),
        foot_skate_before_planting_mm_per_frame=float(1000.0 * skate_before),
        root_travel_m=float(np.linalg.norm(root[-1, :2] - root[0, :2])),
        root_path_m=float(np.linalg.norm(np.diff(root[:, :2], axis=0), axis=1).sum()),
        fps=float(lm.fps), width=lm.width, height=lm.height, config=asdict(config),
    )
    return PoseResult(track=track, quality=quality)


def reconstruct_track(video_path: Path, config: PoseConfig | None = None,
                      progress: Callable[[float], None] | None = None) -> PoseResult:
    """Video -> KeypointTrack (+ quality). ``progress`` gets the fraction of frames done."""
    config = config or PoseConfig()
    lm = detect_landmarks(Path(video_path), config, progress)
    return clean_track(lm, config)
