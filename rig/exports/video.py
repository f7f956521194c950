"""MP4 video through PyAV, the way LeRobot datasets store cameras: AV1 (SVT-AV1) where the FFmpeg inside PyAV
has that encoder, else H.264; yuv420p; a keyframe every 2 frames (crf 30 for AV1, LeRobot's defaults), so a
reader seeking to any frame decodes at most one frame before it.

Frame k of a file has the presentation time k / fps exactly (time base 1/fps), which is what lets a LeRobot
reader find an episode's frames at `from_timestamp + frame_index / fps`.
"""
from __future__ import annotations

import os
from pathlib import Path

import av
import numpy as np

# (encoder name, codec name written into info.json, encoder options)
_CANDIDATES = (
    ("libsvtav1", "av1", {"crf": "30", "g": "2"}),
    ("libx264", "h264", {"crf": "23", "g": "2", "preset": "fast"}),
)
PIX_FMT = "yuv420p"


def pick_encoder() -> tuple[str, str, dict]:
    """(encoder, codec, options): the first of AV1 and H.264 that this PyAV build can encode."""
    for encoder, codec, options in _CANDIDATES:
        try:
            av.codec.Codec(encoder, "w")
        except (av.codec.codec.UnknownCodecError, ValueError):
            continue
        return encoder, codec, dict(options)
    raise RuntimeError("this PyAV build has neither an AV1 (libsvtav1) nor an H.264 (libx264) encoder")


class VideoFile:
    """One MP4 being written frame by frame; `frames` counts what went in."""

    def __init__(self, path: Path, width: int, height: int, fps: int, encoder: tuple[str, str, dict]):
        # SVT-AV1 prints its configuration banner at level info unless told otherwise.
        os.environ.setdefault("SVT_LOG", "1")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        name, _, options = encoder
        self._container = av.open(str(self.path), "w")
        self._stream = self._container.add_stream(name, rate=fps, options=options)
        self._stream.width, self._stream.height, self._stream.pix_fmt = width, height, PIX_FMT
        self.width, self.height = width, height
        self.frames = 0
        self.bytes_muxed = 0

    def _mux(self, packets) -> None:
        for packet in packets:
            self.bytes_muxed += packet.size
            self._container.mux(packet)

    def add(self, rgb: np.ndarray) -> None:
        if rgb.shape != (self.height, self.width, 3):
            raise ValueError(f"frame is {rgb.shape[1]}x{rgb.shape[0]}, the video is {self.width}x{self.height}")
        frame = av.VideoFrame.from_ndarray(rgb, format="rgb24")
        frame.pts = self.frames
        self._mux(self._stream.encode(frame))
        self.frames += 1

    def size_bytes(self) -> int:
        """What the file holds so far; the encoder still holds its last few frames (its lookahead)."""
        return self.bytes_muxed

    def close(self) -> None:
        self._mux(self._stream.encode())
        self._container.close()
