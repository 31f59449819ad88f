"""RGB frames from OpenCV ``cv2.VideoCapture``: a camera device (by index) or a video file.

Consumes a source (``"0"`` = ``/dev/video0``, or a path/URL OpenCV can open) and an output size;
produces (H, W, 3) uint8 RGB frames at that size (``INTER_AREA`` when shrinking). A file starts
over at its end when ``loop`` is set, so a recording can stand in for a camera indefinitely.
Failures are :class:`VideoSourceError` with the source named, never a silent black frame.
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType

import numpy as np

from lrognav.errors import LrognavError


class VideoSourceError(LrognavError, RuntimeError):
    """The video source could not be opened or gave no frame."""


def _cv2():
    try:
        import cv2
    except ImportError as exc:
        raise VideoSourceError(
            "the opencv camera needs OpenCV: pip install 'lrognav[images]'"
        ) from exc
    return cv2


class VideoRgbSource:
    """One ``cv2.VideoCapture``; use as a context manager or call :meth:`close`."""

    def __init__(self, source: str, width: int, height: int, *, loop: bool = True) -> None:
        if width < 1 or height < 1:
            raise ValueError(f"frame size must be positive, got {width}x{height}")
        cv2 = _cv2()
        self.source = source
        self.width, self.height = int(width), int(height)
        self.is_device = source.isdigit()
        if not self.is_device and "://" not in source and not Path(source).is_file():
            raise VideoSourceError(f"video source {source!r}: no such file (or device index)")
        self.loop = loop and not self.is_device
        self._cap = cv2.VideoCapture(int(source) if self.is_device else source)
        if not self._cap.isOpened():
            self._cap.release()
            raise VideoSourceError(f"OpenCV could not open video source {source!r}")
        self.frames_read = 0

    def read(self) -> np.ndarray:
        """The next frame as RGB at the configured size."""
        cv2 = _cv2()
        if self._cap is None:
            raise VideoSourceError("read() after close()")
        ok, bgr = self._cap.read()
        if not ok and self.loop:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, bgr = self._cap.read()
        if not ok or bgr is None:
            raise VideoSourceError(f"no frame from video source {self.source!r}")
        if bgr.ndim == 2:
            bgr = cv2.cvtColor(bgr, cv2.COLOR_GRAY2BGR)
        if bgr.shape[:2] != (self.height, self.width):
            shrink = bgr.shape[0] > self.height or bgr.shape[1] > self.width
            bgr = cv2.resize(
                bgr,
                (self.width, self.height),
                interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR,
            )
        self.frames_read += 1
        return np.ascontiguousarray(bgr[..., ::-1])

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def __enter__(self) -> VideoRgbSource:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
