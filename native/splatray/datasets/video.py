"""A video as photos for structure from motion: the sharpest frame of each time window, decoded by PyAV (FFmpeg).

Capture tools pick frames this way: a phone video holds many motion-blurred frames, and SfM and training do
better on fewer sharp ones. The video is cut into windows of 1/fps seconds (widened so that at most
`max_frames` windows fit its duration); in each, the frame with the largest variance of the Laplacian (a
standard focus measure) is kept. Frames are turned as the container's display matrix says (a phone's portrait
video) and written as JPEG.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from ..io.files import write_atomically
from .sfm import Progress, SfmCancelled, _no_progress

VIDEO_SUFFIXES = (".mp4", ".mov", ".m4v", ".avi", ".mkv", ".webm")
DEFAULT_FPS = 2.0
MAX_FRAMES = 200
SHARPNESS_WIDTH = 480  # frames are scored on a copy this wide (the measure ranks frames; detail beyond is noise)


def is_video(path) -> bool:
    path = Path(path)
    return path.is_file() and path.suffix.lower() in VIDEO_SUFFIXES


def sharpness(gray: np.ndarray) -> float:
    """The variance of the 4-neighbour Laplacian of a (H,W) image."""
    gray = np.asarray(gray, np.float32)
    laplacian = (gray[:-2, 1:-1] + gray[2:, 1:-1] + gray[1:-1, :-2] + gray[1:-1, 2:] - 4 * gray[1:-1, 1:-1])
    return float(laplacian.var())


def _open(path: Path):
    import av

    try:
        container = av.open(str(path))
    except (av.FFmpegError, OSError, UnicodeDecodeError) as error:
        raise ValueError(f"{path}: not a video the decoder can read ({error})") from None
    if not container.streams.video:
        container.close()
        raise ValueError(f"{path}: the file has no video stream")
    return container


def _duration(container, stream) -> float | None:
    if stream.duration is not None and stream.time_base is not None:
        return float(stream.duration * stream.time_base)
    if container.duration is not None:
        return container.duration / 1_000_000
    return None


def pick_frames(video, images, fps: float = DEFAULT_FPS, max_frames: int = MAX_FRAMES,
                progress: Progress = _no_progress, cancel: threading.Event | None = None) -> list[str]:
    """Writes the sharpest frame of each window of `video` into the folder `images` (frame_00000.jpg, ... in
    time order); their names. ValueError naming the file when it cannot be decoded."""
    import av
    from PIL import Image

    if not fps > 0:
        raise ValueError(f"fps {fps} must be positive")
    if max_frames < 1:
        raise ValueError(f"max_frames {max_frames} must be at least 1")
    video, images = Path(video), Path(images)
    images.mkdir(parents=True, exist_ok=True)
    container = _open(video)
    names: list[str] = []
    try:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        duration = _duration(container, stream)
        window = 1 / fps if not duration else max(1 / fps, duration / max_frames)
        best = None  # (window index, sharpness, frame)

        def keep(frame) -> None:
            pixels = np.rot90(frame.to_ndarray(format="rgb24"), round((frame.rotation or 0) / 90))
            name = f"frame_{len(names):05d}.jpg"
            write_atomically(images / name, lambda stream: Image.fromarray(np.ascontiguousarray(pixels)).save(
                stream, format="JPEG", quality=95, subsampling=0))
            names.append(name)

        try:
            for index, frame in enumerate(container.decode(stream)):
                if cancel is not None and cancel.is_set():
                    raise SfmCancelled("cancelled")
                time = frame.time if frame.time is not None else index / float(stream.average_rate or 30)
                slot = int(time // window)
                scale = min(1.0, SHARPNESS_WIDTH / frame.width)
                gray = frame.reformat(width=max(3, round(frame.width * scale)),
                                      height=max(3, round(frame.height * scale)), format="gray").to_ndarray()
                score = sharpness(gray)
                if best is not None and slot != best[0]:
                    keep(best[2])
                    best = None
                if best is None or score > best[1]:
                    best = (slot, score, frame)
                if duration:
                    progress("frames", min(int(time / window) + 1, max_frames), max(1, round(duration / window)))
                if len(names) >= max_frames:
                    best = None
                    break
            if best is not None:
                keep(best[2])
        except av.FFmpegError as error:
            raise ValueError(f"{video}: the video cannot be decoded past frame {len(names)} ({error})") from None
    finally:
        container.close()
    if not names:
        raise ValueError(f"{video}: no frame could be decoded")
    progress("frames", len(names), len(names))
    return names
