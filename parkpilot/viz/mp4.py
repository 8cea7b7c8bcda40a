"""H.264 MP4 files that play in a browser, through PyAV (its wheels carry FFmpeg with libx264).

Browsers play H.264 in MP4 only as 8-bit 4:2:0 (yuv420p) with even frame sizes, and start playing before
the whole file has arrived only if the index (moov atom) comes first (`+faststart`). `Mp4Writer` does all
three; `read_back()` opens a written file again and counts its frames, so a caller can tell a complete file
from one a full disk cut short.
"""
from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np

from parkpilot.errors import ConfigError

CODEC = "libx264"
PIXEL_FORMAT = "yuv420p"


def _rate(fps: float) -> Fraction:
    return Fraction(fps).limit_denominator(1001)


class Mp4Writer:
    """Write BGR uint8 frames of one size to an H.264 MP4. `crf`: x264 quality (lower is better, 23 is
    x264's default); `preset`: its speed/size trade-off."""

    def __init__(self, path: str | Path, fps: float, size: tuple[int, int], *, crf: int = 26,
                 preset: str = "veryfast"):
        import av

        self.path = Path(path)
        if not fps > 0:
            raise ConfigError(f"frames per second must be positive, got {fps}", source=str(self.path),
                              field="fps")
        w, h = int(size[0]), int(size[1])
        self.size = (w + w % 2, h + h % 2)             # yuv420p: even width and height
        self.frames = 0
        try:
            self._container = av.open(str(self.path), mode="w", format="mp4",
                                      options={"movflags": "+faststart"})
        except (OSError, av.error.FFmpegError) as exc:
            raise ConfigError(f"cannot open a video file: {exc}", source=str(self.path)) from None
        self._stream = self._container.add_stream(CODEC, rate=_rate(fps))
        self._stream.width, self._stream.height = self.size
        self._stream.pix_fmt = PIXEL_FORMAT
        self._stream.options = {"crf": str(crf), "preset": preset}
        self._closed = False

    def write(self, bgr: np.ndarray) -> None:
        import av

        img = np.ascontiguousarray(bgr, dtype=np.uint8)
        h, w = img.shape[:2]
        if (w, h) != self.size:
            pad = np.zeros((self.size[1], self.size[0], 3), np.uint8)
            pad[:min(h, self.size[1]), :min(w, self.size[0])] = img[:self.size[1], :self.size[0]]
            img = pad
        frame = av.VideoFrame.from_ndarray(img, format="bgr24")
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        """Flush the encoder and write the index. Raises OSError (as FFmpeg reports it) on a write error."""
        if self._closed:
            return
        self._closed = True
        try:
            for packet in self._stream.encode():
                self._container.mux(packet)
        finally:
            self._container.close()

    def abort(self) -> None:
        """Close without caring about errors and remove the file."""
        try:
            self.close()
        except Exception:            # noqa: BLE001 - the file goes anyway
            pass
        self.path.unlink(missing_ok=True)


def read_back(path: str | Path) -> dict:
    """What a player finds in `path`: codec, pixel format, size and the number of frames (decoded, so a
    truncated file shows fewer). Raises ConfigError when it does not open as a video at all."""
    import av

    try:
        with av.open(str(path)) as c:
            stream = c.streams.video[0]
            n = sum(1 for _ in c.decode(stream))
            return {"codec": stream.codec_context.name, "pix_fmt": stream.codec_context.pix_fmt,
                    "width": stream.codec_context.width, "height": stream.codec_context.height,
                    "frames": n, "format": c.format.name}
    except (OSError, IndexError, av.error.FFmpegError) as exc:
        raise ConfigError(f"does not read back as a video: {exc}", source=str(path)) from None
