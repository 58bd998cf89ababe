"""Image decoding that never talks on the terminal and never passes damaged pixels off as a frame.

libpng and libjpeg print their complaints ("libpng error: IDAT: CRC error", "Corrupt JPEG data: …",
"Premature end of JPEG file") straight to the process's stderr, and libjpeg still returns an image for a
truncated file, its missing part filled with grey. Here every OpenCV decode runs with file descriptor 2
captured (OpenCV's own logging is silenced through its API); what the codec said is returned to the
caller, and an image the codec called corrupt or truncated counts as undecodable, so that it goes through
the loaders' skip counter with the codec's words as the reason.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile
import threading
from collections.abc import Iterator

import numpy as np

_LOCK = threading.Lock()  # file descriptor 2 is process-wide: one capture at a time
_SINK: dict[int, object] = {}  # pid -> temporary file receiving the codec's stderr
_DAMAGE = re.compile(r"error|corrupt|premature|truncat|crc|invalid|bad ", re.IGNORECASE)


def _silence_opencv_logging() -> None:
    import cv2

    with contextlib.suppress(AttributeError):
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)


@contextlib.contextmanager
def _captured_fd2() -> Iterator[list[str]]:
    """Everything written to file descriptor 2 inside the block is appended (decoded) to the list."""
    said: list[str] = []
    with _LOCK:
        sink = _SINK.get(os.getpid())
        if sink is None:
            sink = _SINK[os.getpid()] = tempfile.TemporaryFile()
        sink.seek(0)
        sink.truncate()
        with contextlib.suppress(Exception):
            sys.stderr.flush()
        saved = os.dup(2)
        os.dup2(sink.fileno(), 2)
        try:
            yield said
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            said.append(sink.read().decode("utf-8", "replace"))


def _judge(img: np.ndarray | None, said: str) -> tuple[np.ndarray | None, str]:
    text = " ".join(line.strip() for line in said.splitlines() if line.strip())
    if img is not None and text and _DAMAGE.search(text):
        return None, text
    return img, text


def imread(path: str | os.PathLike, flags: int) -> tuple[np.ndarray | None, str]:
    """`cv2.imread` without terminal output: (image, or None when undecodable or damaged; what the codec said)."""
    import cv2

    _silence_opencv_logging()
    with _captured_fd2() as said:
        try:
            img = cv2.imread(str(path), flags)
        except cv2.error as err:  # an impossible header (e.g. 100000×100000 pixels) fails an assertion
            return None, _opencv_said(err)
    return _judge(img, said[0] if said else "")


def imdecode(data: bytes | np.ndarray, flags: int) -> tuple[np.ndarray | None, str]:
    """`cv2.imdecode` without terminal output, judged like `imread`."""
    import cv2

    _silence_opencv_logging()
    buf = np.frombuffer(data, np.uint8) if isinstance(data, (bytes, bytearray, memoryview)) else data
    if buf.size == 0:
        return None, "no image data"
    with _captured_fd2() as said:
        try:
            img = cv2.imdecode(buf, flags)
        except cv2.error as err:
            return None, _opencv_said(err)
    return _judge(img, said[0] if said else "")


def _opencv_said(err: Exception) -> str:
    """The useful part of an OpenCV exception ("pixels <= CV_IO_MAX_IMAGE_PIXELS in function ...")."""
    text = " ".join(str(err).split())
    match = re.search(r"\(-\d+:[^)]*\)\s*(.*)", text)
    return "the header claims an impossible size or format" + (f" ({match.group(1)})" if match else "")


def reason(path_name: str, what: str, said: str) -> str:
    """A skip reason: which file, what was expected, and the codec's own words (shortened)."""
    said = said[:120] + ("…" if len(said) > 120 else "")
    return f"cannot decode {what} {path_name}" + (f" ({said})" if said else "")
