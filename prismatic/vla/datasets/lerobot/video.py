"""Decode the frames of one episode from an MP4 (PyAV; torchcodec optional), streaming, with bounded memory.

A LeRobot frame at time ``t`` of its episode is the video frame whose presentation time is within ``tolerance_s``
(1e-4 s, lerobot's default) of ``from_timestamp + t``, where ``from_timestamp`` is where the episode starts inside a
video file that may hold many episodes (0 in v2.x, one file per episode). :func:`decode_frames` seeks to the
keyframe at or before the first wanted time, decodes forward, hands each wanted frame to a callback (which can
encode it at once, so no more than one raw frame is held) and stops after the last one: it decodes at most the
episode's frames plus the frames between that keyframe and the episode's start (under one GOP), never the whole
file. Colours come from FFmpeg's conversion to ``rgb24`` (what lerobot's PyAV and torchcodec paths return).

Errors name the file and the fix: :class:`FrameTimestampError` for a wanted time with no frame within the
tolerance, :class:`VideoCodecError` for a codec the installed decoder cannot read.
"""

from __future__ import annotations

import dataclasses
import os
import threading
from typing import Any, Callable, Optional, Sequence

import numpy as np

DEFAULT_TOLERANCE_S = 1e-4
BACKENDS = ("pyav", "torchcodec")


class FrameTimestampError(ValueError):
    """No video frame lies within the tolerance of a timestamp the episode needs."""


class VideoCodecError(RuntimeError):
    """The video's codec cannot be decoded by the installed decoder."""


@dataclasses.dataclass
class DecodeStats:
    """What one :func:`decode_frames` call did (for tests and the benchmark)."""

    decoded: int = 0  # frames the decoder produced (including those before the first wanted one)
    returned: int = 0
    seconds: float = 0.0  # wall time in decode_frames
    cpu_seconds: float = 0.0  # CPU time of the calling thread in decode_frames (decoding + the on_frame callback)


#: every decode_frames call of this process, summed (what scripts/bench_data.py reports as the decode share)
TOTALS = DecodeStats()
_TOTALS_LOCK = threading.Lock()


def _codec_fix(path: str, codec: str) -> str:
    return (
        f"{path}: the installed decoder cannot read its {codec!r} video. Fix: install a PyAV wheel whose FFmpeg "
        "has that decoder (pip install -U av; the wheels bundle dav1d for AV1 and h264), or set video_backend="
        "'torchcodec' in the dataset config with an FFmpeg that has it, or re-encode the videos, e.g. ffmpeg -i "
        "in.mp4 -c:v libx264 -g 2 -pix_fmt yuv420p out.mp4"
    )


def _decoder_available(codec_name: str) -> bool:
    """Whether PyAV's FFmpeg can decode ``codec_name`` (a codec id name such as ``h264`` / ``av1``)."""
    import av

    try:
        av.codec.Codec(codec_name, "r")
        return True
    except Exception:  # noqa: BLE001 - UnknownCodecError and friends
        return False


def check_decodable(path: str | os.PathLike) -> str:
    """Open ``path`` and check that its first video stream can be decoded; returns the codec name."""
    import av

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"video file {path} is missing (an incomplete download?)")
    try:
        with av.open(path) as container:
            if not container.streams.video:
                raise VideoCodecError(f"{path} holds no video stream; re-encode or re-download it")
            stream = container.streams.video[0]
            name = stream.codec_context.name if stream.codec_context is not None else stream.codec.name
    except av.error.FFmpegError as e:
        raise VideoCodecError(f"{path}: FFmpeg cannot open it ({e}); re-download or re-encode the video") from e
    if not _decoder_available(name):
        raise VideoCodecError(_codec_fix(path, name))
    return name


def _missing(path: str, want: float, seen: Sequence[float], end: bool) -> FrameTimestampError:
    near = min(seen, key=lambda t: abs(t - want)) if seen else None
    where = (f"the nearest decoded frame is at {near:.6f} s" if near is not None else "no frame was decoded")
    why = "the video ends before it" if end else "the video has no frame there"
    return FrameTimestampError(
        f"{path}: no video frame within the tolerance of t = {want:.6f} s ({where}; {why}). The episode metadata "
        "(videos/<camera>/from_timestamp and the frames' timestamp column) disagrees with the video: re-download or "
        "re-encode the dataset, or raise tolerance_s in the dataset config if its timestamps are only approximate"
    )


def decode_frames(
    path: str | os.PathLike,
    timestamps: Sequence[float],
    on_frame: Callable[[np.ndarray], Any] = lambda f: f,
    *,
    tolerance_s: float = DEFAULT_TOLERANCE_S,
    backend: str = "pyav",
    threads: int = 1,
    stats: Optional[DecodeStats] = None,
) -> list[Any]:
    """``on_frame(frame)`` for the frame at each of ``timestamps`` (seconds in the file, ascending), in order.

    ``frame`` is uint8 ``[H, W, 3]`` RGB. ``threads`` is the decoder's thread count (0 = FFmpeg's choice).
    """
    import time

    path = os.fspath(path)
    want = np.asarray(timestamps, dtype=np.float64)
    if want.size == 0:
        return []
    if np.any(np.diff(want) < 0):
        raise ValueError(f"{path}: timestamps must be ascending")
    if backend not in BACKENDS:
        raise ValueError(f"unknown video_backend {backend!r}; use one of {list(BACKENDS)}")
    stats = stats if stats is not None else DecodeStats()
    mine = DecodeStats()
    start, cpu = time.perf_counter(), time.thread_time()
    try:
        if backend == "torchcodec":
            return _decode_torchcodec(path, want, on_frame, tolerance_s, mine)
        return _decode_pyav(path, want, on_frame, tolerance_s, threads, mine)
    finally:
        mine.seconds, mine.cpu_seconds = time.perf_counter() - start, time.thread_time() - cpu
        with _TOTALS_LOCK:
            for target in (stats, TOTALS):
                for field in dataclasses.fields(DecodeStats):
                    setattr(target, field.name, getattr(target, field.name) + getattr(mine, field.name))


def _decode_pyav(path: str, want: np.ndarray, on_frame: Callable[[np.ndarray], Any], tol: float, threads: int,
                 stats: DecodeStats) -> list[Any]:
    import av

    if not os.path.isfile(path):
        raise FileNotFoundError(f"video file {path} is missing (an incomplete download?)")
    with av.open(path) as container:
        stream = container.streams.video[0]
        name = stream.codec_context.name
        if not _decoder_available(name):
            raise VideoCodecError(_codec_fix(path, name))
        stream.codec_context.thread_count = max(0, int(threads))
        stream.codec_context.thread_type = "AUTO" if threads != 1 else "SLICE"
        time_base = stream.time_base
        out: list[Any] = []
        for attempt in ("seek", "from_start"):
            out.clear()
            if attempt == "seek":
                # The keyframe at or before the first wanted time (a one-tick margin, as lerobot does).
                container.seek(max(0, round(want[0] / time_base) - 1), backward=True, any_frame=False, stream=stream)
            else:
                container.seek(0, backward=True, any_frame=False, stream=stream)
            j, seen, overshot = 0, [], False
            try:
                for frame in container.decode(stream):
                    if frame.pts is None:
                        continue
                    stats.decoded += 1
                    t = float(frame.pts * time_base)
                    if not out and j == 0 and t > want[0] + tol and attempt == "seek":
                        overshot = True  # the seek landed after the episode's start: read from the file's start
                        break
                    seen.append(t)
                    if len(seen) > 4:
                        del seen[0]
                    if j < len(want) and want[j] < t - tol:
                        raise _missing(path, float(want[j]), seen, end=False)
                    rgb = None
                    while j < len(want) and abs(want[j] - t) <= tol:
                        rgb = frame.to_ndarray(format="rgb24") if rgb is None else rgb
                        out.append(on_frame(rgb))
                        j += 1
                    if j == len(want):
                        break
            except av.error.FFmpegError as e:
                raise VideoCodecError(f"{path}: decoding failed ({e}); the file may be truncated or its codec "
                                      f"unsupported. {_codec_fix(path, name)}") from e
            if overshot:
                continue
            if j < len(want):
                raise _missing(path, float(want[j]), seen, end=True)
            break
    stats.returned += len(out)
    return out


def _decode_torchcodec(path: str, want: np.ndarray, on_frame: Callable[[np.ndarray], Any], tol: float,
                       stats: DecodeStats) -> list[Any]:
    try:
        from torchcodec.decoders import VideoDecoder
    except ImportError as e:
        raise VideoCodecError(f"video_backend='torchcodec' needs the torchcodec package and FFmpeg libraries "
                              f"({e}); install them or use video_backend='pyav'") from e
    if not os.path.isfile(path):
        raise FileNotFoundError(f"video file {path} is missing (an incomplete download?)")
    try:
        decoder = VideoDecoder(path, seek_mode="approximate")
        batch = decoder.get_frames_played_at(seconds=[float(t) for t in want])
    except Exception as e:  # noqa: BLE001 - torchcodec raises RuntimeError / ValueError
        raise FrameTimestampError(f"{path}: torchcodec could not return the frames at {want[0]:.4f}..{want[-1]:.4f} s "
                                  f"({e})") from e
    pts = batch.pts_seconds.numpy().astype(np.float64)
    stats.decoded += len(pts)
    bad = np.flatnonzero(np.abs(pts - want) > tol)
    if bad.size:
        raise _missing(path, float(want[bad[0]]), [float(pts[bad[0]])], end=False)
    frames = batch.data.permute(0, 2, 3, 1).numpy()
    out = [on_frame(np.ascontiguousarray(f)) for f in frames]
    stats.returned += len(out)
    return out
