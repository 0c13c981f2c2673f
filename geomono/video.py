"""Video writing with PyAV (H.264 in mp4, ``yuv420p``; even frame sizes are padded).

Frames are (H, W, 3) uint8 BGR as everywhere in geomono.
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np

from geomono.errors import VideoError


class VideoWriter:
    """Write BGR frames to a video file; use as a context manager.

    Parameters
    ----------
    path : output file (``.mp4``, ``.mkv``, ``.avi``).
    fps : frames per second.
    codec : PyAV codec name (default ``libx264``; ``mpeg4`` when unavailable).
    """

    def __init__(self, path: str | Path, fps: float, codec: str = "libx264", crf: int = 23) -> None:
        import av

        self.path = Path(path)
        self.fps = fps
        self._av = av
        try:
            self._container = av.open(str(self.path), mode="w")
        except (OSError, av.FFmpegError) as exc:
            raise VideoError(f"{self.path}: cannot open for writing ({exc})") from None
        rate = Fraction(fps).limit_denominator(1001)
        try:
            self._stream = self._container.add_stream(codec, rate=rate)
            if codec == "libx264":
                self._stream.options = {"crf": str(crf), "preset": "veryfast"}
        except (ValueError, av.FFmpegError):
            self._stream = self._container.add_stream("mpeg4", rate=rate)
        self._stream.pix_fmt = "yuv420p"
        self._size: tuple[int, int] | None = None
        self.frames_written = 0

    def write(self, frame_bgr: np.ndarray) -> None:
        """Append one (H, W, 3) uint8 BGR frame; all frames must share the first one's size."""
        h, w = frame_bgr.shape[:2]
        if self._size is None:
            self._size = (w + w % 2, h + h % 2)
            self._stream.width, self._stream.height = self._size
        if (w + w % 2, h + h % 2) != self._size:
            raise VideoError(f"{self.path}: frame size {w}x{h} differs from the first frame's")
        if w % 2 or h % 2:
            frame_bgr = np.pad(frame_bgr, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
        frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(frame_bgr), format="bgr24")
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames_written += 1

    def close(self) -> None:
        """Flush the encoder and close the file."""
        if self._container is None:
            return
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()
        self._container = None

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
