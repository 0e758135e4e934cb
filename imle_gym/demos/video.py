"""MP4 files of observation frames, read and written through imageio-ffmpeg's ffmpeg.

The ffmpeg that imageio-ffmpeg ships decodes AV1 (libdav1d), which LeRobot writes by
default, as well as H.264 and HEVC, and encodes AV1 with SVT-AV1. A file it cannot decode
is refused with its codec named.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np

from imle_gym.errors import InvalidInput


class VideoError(InvalidInput):
    """A video that is missing, undecodable, or whose frames do not match its index."""


def _ffmpeg() -> str:
    import imageio_ffmpeg

    return imageio_ffmpeg.get_ffmpeg_exe()


def probe_codec(path: str | os.PathLike) -> str | None:
    """The codec of the first video stream, read from ffmpeg's header dump (None if none)."""
    result = subprocess.run([_ffmpeg(), "-hide_banner", "-i", str(path)], capture_output=True,
                            text=True)
    for line in result.stderr.splitlines():
        if "Video:" in line:
            return line.split("Video:", 1)[1].strip().split()[0].rstrip(",")
    return None


def read_frames(path: str | os.PathLike) -> np.ndarray:
    """Every frame of ``path`` as ``(N, H, W, 3)`` uint8 RGB."""
    import imageio_ffmpeg

    path = Path(path)
    if not path.exists():
        raise VideoError(f"video not found: {path}")
    try:
        reader = imageio_ffmpeg.read_frames(str(path), pix_fmt="rgb24")
        meta = next(reader)
        width, height = meta["size"]
        frames = [np.frombuffer(raw, np.uint8).reshape(height, width, 3) for raw in reader]
    except (RuntimeError, OSError, StopIteration, KeyError) as err:
        codec = probe_codec(path)
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise VideoError(f"{path}: this ffmpeg ({_ffmpeg()}) could not decode its "
                         f"{codec or 'unknown'} video ({reason}). Re-encode it to AV1 or H.264 "
                         "(ffmpeg -i IN -c:v libx264 -pix_fmt yuv420p OUT)") from err
    if not frames:
        raise VideoError(f"{path}: the video holds no frames")
    return np.stack(frames)


def write_frames(path: str | os.PathLike, frames: np.ndarray, fps: float,
                 codec: str = "libsvtav1", crf: int = 30, gop: int = 2) -> dict:
    """Encode ``(N, H, W, 3)`` uint8 frames to ``path`` (yuv420p). The defaults are
    LeRobot's (AV1, CRF 30, a keyframe every 2 frames, so any frame decodes quickly).
    Returns LeRobot's ``video.*`` info for the file."""
    import imageio_ffmpeg

    frames = np.asarray(frames, np.uint8)
    if frames.ndim != 4 or frames.shape[-1] != 3:
        raise VideoError(f"frames must be (N, H, W, 3) uint8, got {frames.shape}")
    height, width = frames.shape[1:3]
    params = ["-g", str(gop), "-crf", str(crf)]
    if codec == "libsvtav1":
        os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its banner otherwise
        params += ["-preset", "8", "-svtav1-params", "fast-decode=1"]
    writer = imageio_ffmpeg.write_frames(str(path), (width, height), fps=fps, codec=codec,
                                         pix_fmt_out="yuv420p", macro_block_size=1,
                                         output_params=params, ffmpeg_log_level="error")
    writer.send(None)
    for frame in frames:
        writer.send(np.ascontiguousarray(frame))
    writer.close()
    return {"video.height": int(height), "video.width": int(width),
            "video.codec": probe_codec(path) or codec, "video.pix_fmt": "yuv420p",
            "video.is_depth_map": False, "video.fps": int(round(fps)), "video.channels": 3,
            "has_audio": False}
