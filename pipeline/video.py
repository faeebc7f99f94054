"""Decoding every camera of a session in step, frame by frame.

One :class:`CameraReader` per camera decodes its video (``cv2.VideoCapture``) or image sequence
(``cv2.imread``) sequentially over a frame range. :func:`read_in_step` runs one reader per camera
in a thread (OpenCV releases the GIL while decoding), each a few frames ahead of the consumer
through a bounded queue, so decoding overlaps processing and memory stays constant in the
video's length (``prefetch`` frames per camera at most).
"""
from __future__ import annotations

import os

# FFmpeg's own messages ("moov atom not found", ...) would be printed on stderr for every probe of
# a damaged file; the session check reports those problems itself, in one line.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")

import queue
import threading
from pathlib import Path
from typing import Iterator, Sequence

import cv2
import numpy as np

from solver.errors import InputError, SilmocapError

from .session import CameraSource, Session


def open_capture(path: "str | Path") -> cv2.VideoCapture:
    """A ``cv2.VideoCapture`` of a video file (FFmpeg backend when available)."""
    return cv2.VideoCapture(str(path))


class CameraReader:
    """Sequential frames ``frames`` of one camera, as BGR images (H, W, 3) uint8.

    Parameters
    ----------
    source : CameraSource
        The camera's video or image sequence.
    frames : range
        Frame indices to read, step 1.
    """

    def __init__(self, source: CameraSource, frames: range) -> None:
        if frames.step != 1:
            raise ValueError("frames must be a contiguous range")
        self.source = source
        self.frames = frames
        self._cap: cv2.VideoCapture | None = None

    def __iter__(self) -> Iterator[tuple[int, np.ndarray]]:
        src = self.source
        if src.kind == "frames":
            for f in self.frames:
                yield f, _imread(src.files[f])
            return
        cap = open_capture(src.path)
        self._cap = cap
        try:
            start = self.frames.start
            if start > 0:
                cap.set(cv2.CAP_PROP_POS_FRAMES, start)
                if int(round(cap.get(cv2.CAP_PROP_POS_FRAMES))) != start:
                    # The container cannot seek exactly: decode forward from the beginning.
                    cap.release()
                    cap = open_capture(src.path)
                    self._cap = cap
                    for _ in range(start):
                        cap.grab()
            for f in self.frames:
                ok, image = cap.read()
                if not ok or image is None:
                    raise InputError(str(src.path), f"frame {f} cannot be decoded (the video ends early or is damaged)",
                                     "re-export the video, or process fewer frames with --frames")
                yield f, _bgr(image)
        finally:
            cap.release()


def _bgr(image: np.ndarray) -> np.ndarray:
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return image


def _imread(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise InputError(str(path), "cannot read the image", "replace it with a readable PNG or JPEG")
    return image


def read_frames(source: CameraSource, indices: Sequence[int]) -> list[np.ndarray]:
    """Images of a few frames ``indices`` (any order) of one camera, e.g. to build a median background."""
    if source.kind == "frames":
        return [_imread(source.files[i]) for i in indices]
    out = []
    cap = open_capture(source.path)
    try:
        for i in indices:
            cap.set(cv2.CAP_PROP_POS_FRAMES, int(i))
            ok, image = cap.read()
            if not ok or image is None:
                raise InputError(str(source.path), f"frame {i} cannot be decoded", "re-export the video")
            out.append(_bgr(image))
    finally:
        cap.release()
    return out


_END = object()


class _Prefetch(threading.Thread):
    """Runs one reader in a thread, a bounded number of frames ahead."""

    def __init__(self, reader: CameraReader, depth: int) -> None:
        super().__init__(daemon=True, name=f"decode-{reader.source.camera}")
        self.reader = reader
        self.queue: "queue.Queue[object]" = queue.Queue(maxsize=max(1, depth))
        self.stop = threading.Event()

    def _put(self, item: object) -> bool:
        while not self.stop.is_set():
            try:
                self.queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def run(self) -> None:
        try:
            for item in self.reader:
                if not self._put(item):
                    return
            self._put(_END)
        except BaseException as exc:  # handed to the consumer, which re-raises it
            self._put(exc)


def read_in_step(session: Session, frames: range, cameras: "Sequence[str] | None" = None, *,
                 threads: bool = True, prefetch: int = 4) -> Iterator[tuple[int, list[np.ndarray]]]:
    """Frames of every camera in step: yields ``(frame, [image per camera])`` in frame order.

    Parameters
    ----------
    session : Session
    frames : range
        Contiguous frame indices within ``range(session.n_frames)``.
    cameras : sequence of str, optional
        Cameras to decode, in this order (default: all of the session's).
    threads : bool
        Decode each camera in its own thread, ``prefetch`` frames ahead.

    Yields
    ------
    frame : int
    images : list of (H, W, 3) uint8 BGR arrays, one per camera
    """
    names = list(cameras) if cameras is not None else list(session.cameras)
    readers = [CameraReader(session.source(c), frames) for c in names]
    if not threads:
        iters = [iter(r) for r in readers]
        for f in frames:
            images = []
            for it in iters:
                _, image = next(it)
                images.append(image)
            yield f, images
        return
    from .stages import stall_timeout_s

    stall_s = stall_timeout_s()
    workers = [_Prefetch(r, prefetch) for r in readers]
    for w in workers:
        w.start()
    try:
        for f in frames:
            images = []
            for w in workers:
                try:
                    item = w.queue.get(timeout=stall_s)
                except queue.Empty:
                    # A decoder stuck for good must fail the run in one line, not hang it.
                    raise SilmocapError(f"decoding camera {w.reader.source.camera!r} produced nothing for {stall_s:.0f} s "
                                        "(stuck?); retry, or convert the video (e.g. ffmpeg -i IN -c:v libx264 OUT.mp4)") from None
                if isinstance(item, BaseException):
                    raise item
                if item is _END:  # pragma: no cover - the range is within every source
                    return
                _, image = item  # type: ignore[misc]
                images.append(image)
            yield f, images
    finally:
        for w in workers:
            w.stop.set()
        for w in workers:
            # A thread waits at most 0.1 s to see `stop`, or finishes decoding its frame.
            w.join(timeout=10.0)


__all__ = ["CameraReader", "read_in_step", "read_frames", "open_capture"]
