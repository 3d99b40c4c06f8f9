"""Video decoding: exact frames from lossless h264, AV1 / h264 within a stated tolerance, seeking inside a shared
file (never more than the wanted frames plus one GOP decoded), and the errors for missing frames and codecs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from lerobot_test_helpers import encode_mp4, frames_for

from prismatic.vla.datasets.lerobot import video
from prismatic.vla.datasets.lerobot.video import DecodeStats, FrameTimestampError, VideoCodecError, decode_frames

FPS, GOP = 10, 5
FRAMES = np.concatenate([frames_for(e, 12) for e in range(3)])  # three 12-frame "episodes" in one file


@pytest.fixture(scope="module", params=["h264-rgb", "h264", "av1"])
def mp4(request, tmp_path_factory) -> tuple[str, Path]:
    path = tmp_path_factory.mktemp("video") / f"{request.param}.mp4"
    encode_mp4(path, FRAMES, FPS, request.param, GOP)
    return request.param, path


def test_an_episode_in_the_middle_of_a_shared_file(mp4: tuple[str, Path]) -> None:
    codec, path = mp4
    for start in (0, 12, 17):  # 17 is two frames past a keyframe: the seek must land on the one before
        want = (start + np.arange(12)) / FPS
        stats = DecodeStats()
        got = np.stack(decode_frames(path, want, stats=stats))
        diff = np.abs(got.astype(int) - FRAMES[start : start + 12].astype(int))
        if codec == "h264-rgb":
            assert diff.max() == 0  # libx264rgb at crf 0 is lossless
        else:
            assert diff.mean() < 3.0, (codec, diff.mean())  # lossy yuv420p at high quality
        assert stats.returned == 12 and stats.decoded <= 12 + GOP, stats
        assert got.dtype == np.uint8 and got.shape == (12, 64, 64, 3)


def test_the_callback_sees_one_frame_at_a_time(mp4: tuple[str, Path]) -> None:
    _, path = mp4
    shapes = decode_frames(path, np.arange(3) / FPS, lambda f: f.shape)
    assert shapes == [(64, 64, 3)] * 3
    assert decode_frames(path, []) == []


def test_missing_frames_and_codecs_name_the_file_and_the_fix(mp4: tuple[str, Path], monkeypatch) -> None:
    codec, path = mp4
    with pytest.raises(FrameTimestampError, match=rf"{path.name}: no video frame within the tolerance of "
                                                  r"t = 3\.600000 s.*ends before it.*re-encode"):
        decode_frames(path, np.arange(36, 38) / FPS)  # past the last frame (3.5 s)
    with pytest.raises(FrameTimestampError, match=r"t = 0\.250000 s.*has no frame there"):
        decode_frames(path, [0.2, 0.25])  # between two frames
    assert len(decode_frames(path, [0.2, 0.2499], tolerance_s=0.06)) == 2
    with pytest.raises(FileNotFoundError, match="missing"):
        decode_frames(path.with_name("nope.mp4"), [0.0])
    if codec != "av1":
        return
    monkeypatch.setattr(video, "_decoder_available", lambda name: name != "libdav1d" and name != "av1")
    with pytest.raises(VideoCodecError, match=r"cannot read its '(libdav1d|av1)' video.*pip install -U av.*"
                                              r"torchcodec.*ffmpeg -i"):
        video.check_decodable(path)
    with pytest.raises(VideoCodecError, match="cannot read"):
        decode_frames(path, [0.0])


def test_torchcodec_backend_matches_pyav(mp4: tuple[str, Path]) -> None:
    pytest.importorskip("torchcodec")
    _, path = mp4
    want = (17 + np.arange(6)) / FPS
    a = np.stack(decode_frames(path, want))
    b = np.stack(decode_frames(path, want, backend="torchcodec"))
    assert np.abs(a.astype(int) - b.astype(int)).max() <= 3
