"""Video probing and the frame store behind frame scrubbing.

An upload is judged by decoding it with OpenCV's FFmpeg backend, never by its file name: the
container's own frame count is often missing (webm, mkv) or wrong, so frames are counted by
decoding them. The frame store decodes the video once and keeps every frame as a JPEG in one
file with an offset index, so that any frame is served in a few milliseconds without seeking
in the compressed stream (seeking H.264 lands on keyframes and is slow and, in some
containers, inexact). Frame ``i`` of the store is, byte for byte, ``encode_jpeg`` of frame ``i``
of a sequential decode.
"""

from __future__ import annotations

import json
import math
import os
import threading
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

MAX_LONG_SIDE = 3840  # 4K UHD: 3840 x 2160, either orientation
MAX_SHORT_SIDE = 2160
JPEG_QUALITY = 92
SCALED_CACHE_BYTES = 64 * 1024 * 1024  # per open store
STORE_VERSION = 1
_STORE_META = "store.json"
_STORE_DATA = "frames.bin"
_STORE_INDEX = "frames.idx.npy"


def _private_open(path: Path, mode: str = "wb"):  # type: ignore[no-untyped-def]
    """Open for writing, created owner-only (0600): frames are the coach's video."""
    return open(path, mode, opener=lambda p, flags: os.open(p, flags, 0o600))


def _private_dirs(path: Path) -> None:
    """Create ``path`` and its missing parents owner-only (0700)."""
    missing = []
    while not path.exists():
        missing.append(path)
        path = path.parent
    for folder in reversed(missing):
        folder.mkdir(mode=0o700, exist_ok=True)

# Magic numbers of still-image formats that FFmpeg would happily open as a one-frame "video".
_IMAGE_MAGIC: list[tuple[bytes, int, str]] = [
    (b"\x89PNG\r\n\x1a\n", 0, "PNG"),
    (b"\xff\xd8\xff", 0, "JPEG"),
    (b"GIF87a", 0, "GIF"),
    (b"GIF89a", 0, "GIF"),
    (b"BM", 0, "BMP"),
    (b"WEBP", 8, "WebP"),
    (b"II*\x00", 0, "TIFF"),
    (b"MM\x00*", 0, "TIFF"),
]


class VideoError(ValueError):
    """The file is not a usable video; the message says why."""


@dataclass(frozen=True)
class VideoInfo:
    """What probing found, from decoding the whole stream."""

    fps: float
    frame_count: int
    width: int
    height: int
    duration_s: float  # frame_count / fps: the span the frames cover
    codec: str

    def to_dict(self) -> dict:
        return asdict(self)


def _sniff_image(path: Path) -> str | None:
    with open(path, "rb") as fh:
        head = fh.read(16)
    for magic, offset, name in _IMAGE_MAGIC:
        if head[offset:offset + len(magic)] == magic:
            if name == "WebP" and head[:4] != b"RIFF":
                continue
            return name
    return None


def _fourcc(cap: cv2.VideoCapture) -> str:
    code = int(cap.get(cv2.CAP_PROP_FOURCC))
    text = code.to_bytes(4, "little", signed=False).decode("latin-1") if code > 0 else ""
    return text.strip("\x00 ").lower() or "unknown"


def _open(path: Path, name: str | None = None) -> cv2.VideoCapture:
    path = Path(path)
    name = name or path.name
    if not path.is_file():
        raise VideoError(f"{name}: no such file")
    size = path.stat().st_size
    if size == 0:
        raise VideoError(f"{name}: the file is empty (0 bytes)")
    image = _sniff_image(path)
    if image is not None:
        raise VideoError(f"{name}: this is a still image ({image}), not a video")
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    if not cap.isOpened():
        cap.release()
        raise VideoError(
            f"{name}: not a video OpenCV can decode, or the file is corrupt or truncated "
            "(accepted: mp4/H.264, mov, avi, webm)"
        )
    return cap


def _check_size(name: str, width: int, height: int) -> None:
    if width <= 0 or height <= 0:
        raise VideoError(f"{name}: the video has no picture size")
    if max(width, height) > MAX_LONG_SIDE or min(width, height) > MAX_SHORT_SIDE:
        raise VideoError(
            f"{name}: {width}x{height} is above 4K ({MAX_LONG_SIDE}x{MAX_SHORT_SIDE}); "
            "re-encode it at a lower resolution"
        )


def _container_fps(cap: cv2.VideoCapture) -> float | None:
    fps = float(cap.get(cv2.CAP_PROP_FPS))
    return fps if math.isfinite(fps) and 0.5 <= fps <= 1000.0 else None


def _declared_count(cap: cv2.VideoCapture) -> int | None:
    n = float(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    return int(round(n)) if math.isfinite(n) and n > 0 else None


def probe_video(path: Path, max_duration_s: float, display_name: str | None = None
                ) -> VideoInfo:
    """Decode the whole video and report what it holds, or raise VideoError saying why not.

    Refuses files that are not video, corrupt or truncated files, zero (or one) frames, videos
    longer than ``max_duration_s`` and pictures above 4K. Decoding stops as soon as the video
    is known to be too long, so an over-long upload costs little. Messages name the file as
    ``display_name`` (e.g. the uploaded file's name) when given.
    """
    path = Path(path)
    name = display_name or path.name
    cap = _open(path, name)
    try:
        codec = _fourcc(cap)
        fps = _container_fps(cap)
        declared = _declared_count(cap)
        _check_size(name, int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
                    int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        if fps is not None and declared is not None and declared / fps > max_duration_s + 1.0:
            raise VideoError(
                f"{name}: the video is {declared / fps:.1f} s long, longer than the "
                f"{max_duration_s:g} s allowed"
            )
        ok, first = cap.read()
        if not ok or first is None:
            raise VideoError(f"{name}: the video has zero decodable frames")
        height, width = first.shape[:2]  # after FFmpeg's rotation by the display matrix
        _check_size(name, width, height)
        count = 1
        last_ms = 0.0
        limit = None if fps is None else int(math.floor(max_duration_s * fps + 1e-6))
        while cap.grab():
            count += 1
            last_ms = float(cap.get(cv2.CAP_PROP_POS_MSEC))
            if limit is not None and count > limit:
                raise VideoError(
                    f"{name}: the video is longer than the {max_duration_s:g} s allowed "
                    f"(more than {limit} frames at {fps:g} fps)"
                )
    finally:
        cap.release()
    if count < 2:
        raise VideoError(f"{name}: the video has only one frame; a demonstration needs motion")
    if fps is None:
        if last_ms <= 0:
            raise VideoError(f"{name}: the video has no usable frame rate")
        fps = (count - 1) / (last_ms / 1000.0)
    if declared is not None and count < declared - max(2, int(0.02 * declared)):
        raise VideoError(
            f"{name}: the file is truncated or corrupt: the container announces {declared} "
            f"frames but only {count} decode"
        )
    duration = count / fps
    if duration > max_duration_s + 1e-6:
        raise VideoError(
            f"{name}: the video is {duration:.1f} s long, longer than the "
            f"{max_duration_s:g} s allowed"
        )
    return VideoInfo(fps=float(fps), frame_count=count, width=int(width), height=int(height),
                     duration_s=float(duration), codec=codec)


def stream_info(path: Path) -> tuple[float | None, int | None]:
    """The container's frame rate and frame count without decoding (None where unusable)."""
    cap = _open(Path(path))
    try:
        return _container_fps(cap), _declared_count(cap)
    finally:
        cap.release()


def iter_frames(path: Path) -> Iterator[np.ndarray]:
    """Every frame of a sequential decode, BGR uint8 — the reference the frame store matches."""
    cap = _open(Path(path))
    try:
        while True:
            ok, frame = cap.read()
            if not ok or frame is None:
                return
            yield frame
    finally:
        cap.release()


def encode_jpeg(frame: np.ndarray, quality: int = JPEG_QUALITY) -> bytes:
    """The one JPEG encoding used for stored and served frames."""
    ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise VideoError("could not encode a frame as JPEG")
    return buf.tobytes()


class FrameStore:
    """Every frame of one video as a JPEG, in one file with an offset index: O(1) random access.

    ``FrameStore.build`` writes the store (the metadata file last, so a half-written store never
    opens); ``FrameStore(out_dir)`` opens it; ``jpeg(i, width)`` serves frame ``i``, scaled
    frames from JPEG's reduced-size decoding and kept in a bounded in-memory cache.
    """

    def __init__(self, out_dir: Path):
        self.dir = Path(out_dir)
        meta_path = self.dir / _STORE_META
        if not meta_path.is_file():
            raise FileNotFoundError(f"no frame store in {self.dir}")
        meta = json.loads(meta_path.read_text())
        if meta.get("version") != STORE_VERSION:
            raise VideoError(f"frame store in {self.dir} has version {meta.get('version')}")
        self.meta: dict = meta
        self.offsets: np.ndarray = np.load(self.dir / _STORE_INDEX, allow_pickle=False)
        self.frame_count: int = int(meta["frame_count"])
        self.width: int = int(meta["width"])
        self.height: int = int(meta["height"])
        self.fps: float = float(meta["fps"])
        if self.offsets.shape != (self.frame_count + 1,):
            raise VideoError(f"frame store in {self.dir} has a damaged index")
        # Scaled frames are remembered: scrubbing asks for the same width again and again.
        self._scaled: OrderedDict[tuple[int, int], bytes] = OrderedDict()
        self._scaled_bytes = 0
        self._lock = threading.Lock()

    @classmethod
    def build(cls, video_path: Path, out_dir: Path,
              progress: Callable[[int], None] | None = None,
              quality: int = JPEG_QUALITY) -> FrameStore:
        """Decode ``video_path`` once and write its frames; ``progress(frames_done)``."""
        video_path, out_dir = Path(video_path), Path(out_dir)
        _private_dirs(out_dir)
        os.chmod(out_dir, 0o700)
        for stale in (_STORE_META, _STORE_INDEX, _STORE_DATA):
            (out_dir / stale).unlink(missing_ok=True)
        cap = _open(video_path)
        fps = _container_fps(cap)
        cap.release()
        data_tmp = out_dir / (_STORE_DATA + ".part")
        offsets = [0]
        width = height = 0
        last_ms = 0.0
        try:
            with _private_open(data_tmp) as fh:
                cap = _open(video_path)
                try:
                    while True:
                        ok, frame = cap.read()
                        if not ok or frame is None:
                            break
                        last_ms = float(cap.get(cv2.CAP_PROP_POS_MSEC))
                        if len(offsets) == 1:
                            height, width = frame.shape[:2]
                        elif frame.shape[:2] != (height, width):
                            raise VideoError(f"{video_path.name}: the picture size changes at "
                                             f"frame {len(offsets) - 1}")
                        fh.write(encode_jpeg(frame, quality))
                        offsets.append(fh.tell())
                        if progress is not None:
                            progress(len(offsets) - 1)
                finally:
                    cap.release()
            count = len(offsets) - 1
            if count == 0:
                raise VideoError(f"{video_path.name}: the video has zero decodable frames")
            if fps is None:
                fps = (count - 1) / (last_ms / 1000.0) if count > 1 and last_ms > 0 else 0.0
            os.replace(data_tmp, out_dir / _STORE_DATA)
            idx_tmp = out_dir / ("part." + _STORE_INDEX)
            with _private_open(idx_tmp) as fh:
                np.save(fh, np.asarray(offsets, dtype=np.int64))
            os.replace(idx_tmp, out_dir / _STORE_INDEX)
            meta = dict(version=STORE_VERSION, frame_count=count, width=width, height=height,
                        fps=fps, jpeg_quality=int(quality), source=video_path.name)
            meta_tmp = out_dir / (_STORE_META + ".part")
            with _private_open(meta_tmp, "w") as fh:
                fh.write(json.dumps(meta))
            os.replace(meta_tmp, out_dir / _STORE_META)
        except BaseException:
            data_tmp.unlink(missing_ok=True)
            for done in (_STORE_DATA, _STORE_INDEX):
                (out_dir / done).unlink(missing_ok=True)
            raise
        return cls(out_dir)

    def jpeg(self, index: int, width: int | None = None) -> bytes:
        """Frame ``index`` as JPEG; ``width`` scales it down (aspect kept, never up).

        Raises IndexError when ``index`` is out of range and ValueError for a bad width.
        """
        index = int(index)
        if index < 0 or index >= self.frame_count:
            raise IndexError(f"frame {index} is out of range (0..{self.frame_count - 1})")
        start, end = int(self.offsets[index]), int(self.offsets[index + 1])
        fd = os.open(self.dir / _STORE_DATA, os.O_RDONLY)
        try:
            data = os.pread(fd, end - start, start)
        finally:
            os.close(fd)
        if width is None or int(width) >= self.width:
            return data
        width = int(width)
        if width < 1:
            raise ValueError(f"width must be a positive number of pixels, got {width}")
        key = (index, width)
        with self._lock:
            hit = self._scaled.get(key)
            if hit is not None:
                self._scaled.move_to_end(key)
                return hit
        # JPEG can decode straight at 1/2, 1/4 or 1/8 size (DCT scaling): much less work.
        flag = cv2.IMREAD_COLOR
        for factor, reduced in ((8, cv2.IMREAD_REDUCED_COLOR_8), (4, cv2.IMREAD_REDUCED_COLOR_4),
                                (2, cv2.IMREAD_REDUCED_COLOR_2)):
            if self.width // factor >= width:
                flag = reduced
                break
        frame = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
        height = max(1, int(round(self.height * width / self.width)))
        if frame.shape[:2] != (height, width):
            frame = cv2.resize(frame, (width, height), interpolation=cv2.INTER_AREA)
        out = encode_jpeg(frame, int(self.meta.get("jpeg_quality", JPEG_QUALITY)))
        with self._lock:
            self._scaled[key] = out
            self._scaled_bytes += len(out)
            while self._scaled_bytes > SCALED_CACHE_BYTES and self._scaled:
                _, old = self._scaled.popitem(last=False)
                self._scaled_bytes -= len(old)
        return out

    def frame(self, index: int) -> np.ndarray:
        """Frame ``index`` decoded to BGR uint8 (what the JPEG holds)."""
        return cv2.imdecode(np.frombuffer(self.jpeg(index), np.uint8), cv2.IMREAD_COLOR)
