"""Video probing and the frame store, on the real dancer clip and on files made here.

Takes about 3 s on 2 cores.
"""

from __future__ import annotations

import struct
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from skills.video import (
    FrameStore,
    VideoError,
    encode_jpeg,
    iter_frames,
    probe_video,
)
from tests.media import dancer_path, write_video


@pytest.fixture(scope="module")
def dancer() -> Path:
    return dancer_path()


@pytest.fixture(scope="module")
def dancer_store(dancer, tmp_path_factory) -> FrameStore:
    return FrameStore.build(dancer, tmp_path_factory.mktemp("frames"))


# ---------------------------------------------------------------- probing


def test_probe_dancer_metadata(dancer):
    info = probe_video(dancer, max_duration_s=120)
    assert info.frame_count == 102
    assert info.fps == pytest.approx(20.0)
    assert (info.width, info.height) == (600, 600)
    assert info.duration_s == pytest.approx(102 / 20.0)
    assert info.codec == "h264"


@pytest.mark.parametrize("fourcc,suffix", [("MJPG", ".avi"), ("mp4v", ".mp4"), ("MJPG", ".mkv")])
def test_probe_counts_frames_of_written_containers(tmp_path, fourcc, suffix):
    path = write_video(tmp_path / f"clip{suffix}", n=23, fps=12.0, fourcc=fourcc)
    info = probe_video(path, max_duration_s=10)
    assert info.frame_count == 23
    assert info.fps == pytest.approx(12.0)
    assert (info.width, info.height) == (64, 48)


def test_wrong_container_count_is_replaced_by_counting(tmp_path):
    """An AVI whose headers claim 10 frames (avih and strh) while 40 are stored."""
    path = write_video(tmp_path / "clip.avi", n=40)
    data = bytearray(path.read_bytes())
    avih, strh = data.find(b"avih"), data.find(b"strh")
    data[avih + 24:avih + 28] = struct.pack("<I", 10)  # dwTotalFrames
    data[strh + 40:strh + 44] = struct.pack("<I", 10)  # dwLength
    lying = tmp_path / "lying.avi"
    lying.write_bytes(bytes(data))
    cap = cv2.VideoCapture(str(lying), cv2.CAP_FFMPEG)
    assert cap.get(cv2.CAP_PROP_FRAME_COUNT) == 10  # what the container says
    cap.release()
    info = probe_video(lying, max_duration_s=120)
    assert info.frame_count == 40 and info.duration_s == pytest.approx(4.0)
    assert FrameStore.build(lying, tmp_path / "store").frame_count == 40


def test_refuses_text_renamed_mp4(tmp_path):
    path = tmp_path / "notes.mp4"
    path.write_text("this is a shopping list, not a video\n" * 20)
    with pytest.raises(VideoError, match="not a video"):
        probe_video(path, max_duration_s=120)


def test_messages_use_the_display_name(tmp_path):
    path = tmp_path / "up-x81k.mp4"
    path.write_text("plain text")
    with pytest.raises(VideoError, match=r"^my dance\.mp4: not a video"):
        probe_video(path, max_duration_s=120, display_name="my dance.mp4")


def test_refuses_zero_length(tmp_path):
    path = tmp_path / "empty.mp4"
    path.write_bytes(b"")
    with pytest.raises(VideoError, match="empty"):
        probe_video(path, max_duration_s=120)


def test_refuses_truncated_mp4(dancer, tmp_path):
    data = dancer.read_bytes()
    path = tmp_path / "cut.mp4"
    path.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(VideoError, match="truncated"):
        probe_video(path, max_duration_s=120)


def test_refuses_truncated_avi_with_intact_header(tmp_path):
    """The header still announces every frame; only decoding finds the missing ones."""
    full = write_video(tmp_path / "full.avi", n=40)
    data = full.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(VideoError, match="truncated or corrupt.*40 frames"):
        probe_video(cut, max_duration_s=120)


@pytest.mark.parametrize("ext", [".png", ".jpg"])
def test_refuses_image(tmp_path, ext):
    image = (np.random.default_rng(0).random((60, 80, 3)) * 255).astype(np.uint8)
    path = tmp_path / f"photo{ext}"
    cv2.imwrite(str(path), image)
    with pytest.raises(VideoError, match="still image"):
        probe_video(path, max_duration_s=120)
    renamed = tmp_path / "photo_renamed.mp4"
    renamed.write_bytes(path.read_bytes())
    with pytest.raises(VideoError, match="still image"):
        probe_video(renamed, max_duration_s=120)


def test_refuses_over_long_video(tmp_path):
    path = write_video(tmp_path / "long.mp4", n=45, fps=10.0, fourcc="mp4v")  # 4.5 s
    assert probe_video(path, max_duration_s=5).frame_count == 45
    with pytest.raises(VideoError, match="longer than the 4 s allowed"):
        probe_video(path, max_duration_s=4)


def test_refuses_above_4k(tmp_path):
    path = write_video(tmp_path / "wide.avi", n=3, size=(3856, 16))
    with pytest.raises(VideoError, match="above 4K"):
        probe_video(path, max_duration_s=120)


def test_refuses_single_frame(tmp_path):
    path = write_video(tmp_path / "one.avi", n=1)
    with pytest.raises(VideoError, match="only one frame"):
        probe_video(path, max_duration_s=120)


# ---------------------------------------------------------------- frame store


def test_every_frame_identical_to_sequential_decode(dancer, dancer_store):
    """Frame i served is frame i: the same bytes as encoding frame i of a sequential decode."""
    assert dancer_store.frame_count == 102
    assert (dancer_store.width, dancer_store.height) == (600, 600)
    frames = list(iter_frames(dancer))
    assert len(frames) == 102
    for i, frame in enumerate(frames):
        assert dancer_store.jpeg(i) == encode_jpeg(frame), f"frame {i} differs"
    # And the picture is that frame, not a neighbour: much closer to i than to i +- 1.
    for i in (1, 50, 100):
        served = dancer_store.frame(i).astype(np.float32)
        own = np.abs(served - frames[i]).mean()
        assert own < 3.0
        for j in (i - 1, i + 1):
            assert np.abs(served - frames[j]).mean() > own


def test_store_reopens_and_scales(dancer_store):
    store = FrameStore(dancer_store.dir)
    assert store.frame_count == 102 and store.fps == pytest.approx(20.0)
    small = cv2.imdecode(np.frombuffer(store.jpeg(10, width=150), np.uint8), cv2.IMREAD_COLOR)
    assert small.shape == (150, 150, 3)
    full = store.frame(10)
    ref = cv2.resize(full, (150, 150), interpolation=cv2.INTER_AREA).astype(np.float32)
    assert np.abs(small.astype(np.float32) - ref).mean() < 3.0
    assert store.jpeg(10, width=150) == store.jpeg(10, width=150)  # cached, same bytes
    odd = cv2.imdecode(np.frombuffer(store.jpeg(3, width=333), np.uint8), cv2.IMREAD_COLOR)
    assert odd.shape == (333, 333, 3)
    assert store.jpeg(10, width=5000) == store.jpeg(10)  # never upscaled
    with pytest.raises(ValueError, match="width"):
        store.jpeg(10, width=0)


@pytest.mark.parametrize("index", [-1, 102, 10**6])
def test_out_of_range_is_index_error(dancer_store, index):
    with pytest.raises(IndexError, match="out of range"):
        dancer_store.jpeg(index)


def test_random_access_is_fast(dancer_store):
    rng = np.random.default_rng(1)
    times = []
    for i in rng.integers(0, dancer_store.frame_count, 60):
        t0 = time.perf_counter()
        dancer_store.jpeg(int(i), width=320)
        times.append(time.perf_counter() - t0)
    assert np.percentile(times, 95) < 0.05


def test_store_of_refused_file_is_not_left_behind(tmp_path):
    bad = tmp_path / "bad.mp4"
    bad.write_text("nope")
    out = tmp_path / "store"
    with pytest.raises(VideoError):
        FrameStore.build(bad, out)
    with pytest.raises(FileNotFoundError):
        FrameStore(out)
    assert not any(out.glob("frames*")) if out.exists() else True
