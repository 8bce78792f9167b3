"""The one video reader: every frame of a video file, in order, with clear errors.

Every part of legtrack that reads a video (camera tracking, calibration, the overlay, the
validator, the simulator's checks, the benchmarks) opens it through :class:`VideoReader`.
Frames are OpenCV's BGR ``uint8`` arrays, shape ``(H, W, 3)``; frame indices start at 0.

With ``read_ahead > 0`` a reader thread decodes up to that many frames ahead of the
consumer: OpenCV releases the GIL while it decodes, so decoding overlaps the caller's
processing on a second core. The frames and their order are the same either way.

Examples
--------
>>> with VideoReader("video.mp4", read_ahead=8) as video:        # doctest: +SKIP
...     for i, frame in video.frames():
...         ...
"""
from __future__ import annotations

import queue
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError

#: Default number of frames the reader thread decodes ahead (about 9 MB at 640x480).
READ_AHEAD_FRAMES = 8


@dataclass(frozen=True)
class VideoInfo:
    """What the container says about a video (before decoding it).

    Attributes
    ----------
    width_px, height_px : int
        Frame size, pixels (0 when the container does not say).
    fps : float
        Nominal frame rate, frames/s (0 when unknown).
    frame_count : int or None
        Frame count from the container (an estimate for some codecs); None when unknown.
    codec : str
        FourCC of the codec (e.g. ``"FMP4"``), ``"?"`` when unknown.
    """

    width_px: int
    height_px: int
    fps: float
    frame_count: int | None
    codec: str


class VideoReader:
    """Open a video file for reading; frames come from :meth:`frames`.

    Parameters
    ----------
    path : path
        The video file (any container and codec OpenCV's FFmpeg backend reads).
    size_wh : (int, int), optional
        Expected frame size ``(width, height)`` in pixels; a frame of another size raises
        :class:`~legtrack.errors.InputError` naming the frame.
    expected_frames : int, optional
        Expected number of frames (e.g. the rows of ``frames.csv``); more or fewer decoded
        frames raise :class:`~legtrack.errors.InputError` naming the first frame in excess
        or the first one missing.
    read_ahead : int
        Frames decoded ahead by a reader thread (0: decode in the caller's thread).
    decode_threads : int, optional
        Threads FFmpeg may use for decoding (``CAP_PROP_N_THREADS``); None: OpenCV's default.
    what : str
        How the file is named in error messages, e.g. ``"video file (camera.file in
        session.toml)"``.
    size_from, count_from : str, optional
        Where the expected size and count come from, for the messages (e.g.
        ``"session.toml"``, ``"frames.csv"``).
    prepare : callable, optional
        A function of a frame (BGR, of the expected size) called on every decoded frame in
        the reader thread (with ``read_ahead``: work that overlaps the caller's, e.g. the
        frame's detection threshold; it should release the GIL); :meth:`frames` then yields
        ``(index, frame, prepare(frame))``.

    Raises
    ------
    InputError
        The file is missing or OpenCV cannot open it.
    """

    def __init__(self, path, size_wh=None, expected_frames: int | None = None, read_ahead: int = 0,
                 decode_threads: int | None = None, what: str = "video file", size_from: str | None = None,
                 count_from: str | None = None, prepare=None):
        import cv2
        self._size_from = f"{size_from} says" if size_from else "expected"
        self._count_from = f"{count_from} lists" if count_from else "expected"
        self.path = Path(path)
        self.name = str(path)
        self.size_wh = None if size_wh is None else (int(size_wh[0]), int(size_wh[1]))
        self.expected_frames = None if expected_frames is None else int(expected_frames)
        self.read_ahead = max(int(read_ahead), 0)
        self.prepare = prepare
        if not self.path.is_file():
            raise InputError(self.name, "", f"missing {what}, file not found")
        params = [] if decode_threads is None else [cv2.CAP_PROP_N_THREADS, int(decode_threads)]
        self._cap = cv2.VideoCapture(str(self.path), cv2.CAP_ANY, params)
        if not self._cap.isOpened():
            self._cap.release()
            raise InputError(self.name, "frame 0", "could not open the video (truncated or corrupt file, not a "
                                                   "video, or a codec OpenCV cannot read)")
        cap = self._cap
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        fourcc = int(cap.get(cv2.CAP_PROP_FOURCC) or 0)
        codec = "".join(chr((fourcc >> (8 * i)) & 0xFF) for i in range(4)).strip("\x00 ") or "?"
        self.info = VideoInfo(int(cap.get(cv2.CAP_PROP_FRAME_WIDTH) or 0), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT) or 0),
                              float(cap.get(cv2.CAP_PROP_FPS) or 0.0), n if n > 0 else None, codec)
        self._used = False

    # -- context manager -------------------------------------------------------------------
    def __enter__(self) -> "VideoReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Release the file (idempotent)."""
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    # -- reading -----------------------------------------------------------------------------
    def _raw(self, wanted=None):
        """``(index, frame or None, prepared or None)`` in order; frames not in ``wanted`` are
        skipped (grabbed, not decoded)."""
        import cv2
        cap = self._cap
        prepare = self.prepare
        i = 0
        last = None if wanted is None else max(wanted, default=-1)
        while last is None or i <= last:
            if wanted is None or i in wanted:
                ok, frame = cap.read()
                if not ok or frame is None:
                    return
                if frame.ndim == 2:
                    frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
                prep = None
                if prepare is not None and (self.size_wh is None or (frame.shape[1], frame.shape[0]) == self.size_wh):
                    prep = prepare(frame)
                yield i, frame, prep
            else:
                if not cap.grab():
                    return
                yield i, None, None
            i += 1

    def _threaded(self, wanted=None):
        """Like :meth:`_raw`, decoded by a reader thread ``read_ahead`` frames ahead."""
        q: queue.Queue = queue.Queue(maxsize=self.read_ahead)
        stop = threading.Event()
        END = object()

        def work():
            try:
                for item in self._raw(wanted):
                    while not stop.is_set():
                        try:
                            q.put(item, timeout=0.1)
                            break
                        except queue.Full:
                            continue
                    if stop.is_set():
                        return
                q.put(END)
            except BaseException as e:  # noqa: BLE001 - handed to the consumer
                q.put(e)

        th = threading.Thread(target=work, name=f"legtrack-video-{self.path.name}", daemon=True)
        th.start()
        try:
            while True:
                item = q.get()
                if item is END:
                    return
                if isinstance(item, BaseException):
                    raise item
                yield item
        finally:
            stop.set()
            while th.is_alive():
                try:
                    q.get(timeout=0.05)
                except queue.Empty:
                    pass
            th.join()

    def frames(self, indices=None):
        """Yield ``(index, frame_bgr)`` for every frame (or only those in ``indices``), in order.

        Parameters
        ----------
        indices : iterable of int, optional
            Only these frames (skipped frames are grabbed, not decoded: fast). Their count is
            not checked against ``expected_frames``; reading stops after the last one.

        Yields
        ------
        (int, ndarray (H, W, 3) uint8)
            With ``prepare``: ``(int, ndarray, prepare(frame))``.

        Raises
        ------
        InputError
            No frame could be decoded, a frame has the wrong size, or (all frames read) the
            count differs from ``expected_frames``; each names the file and the frame.
        """
        if self._cap is None:
            raise ValueError(f"{self.name}: the reader is closed")
        if self._used:
            raise ValueError(f"{self.name}: frames() can be iterated once per reader")
        self._used = True
        wanted = None if indices is None else set(int(i) for i in indices)
        source = self._threaded(wanted) if self.read_ahead else self._raw(wanted)
        exp = self.expected_frames if wanted is None else None
        n = 0
        last_i = -1
        try:
            for i, frame, prep in source:
                last_i = i
                if exp is not None and i >= exp:
                    raise InputError(self.name, f"frame {i}", f"video has more frames than {self._count_from} "
                                                                 f"({exp})")
                if frame is None:
                    continue
                if self.size_wh is not None and (frame.shape[1], frame.shape[0]) != self.size_wh:
                    raise InputError(self.name, f"frame {i}", f"frame is {frame.shape[1]}x{frame.shape[0]} px, "
                                                             f"{self._size_from} {self.size_wh[0]}x{self.size_wh[1]}")
                n += 1
                yield (i, frame) if self.prepare is None else (i, frame, prep)
        finally:
            if hasattr(source, "close"):
                source.close()
        if n == 0 and (wanted is None or wanted):
            raise InputError(self.name, "frame 0", "could not decode any frame (truncated or corrupt video?)")
        if exp is not None and last_i + 1 < exp:
            raise InputError(self.name, f"frame {last_i + 1}", f"could not decode frame (video has {last_i + 1} "
                                                               f"frames, {self._count_from} {exp})")

    def first_frame(self) -> np.ndarray:
        """The first frame (BGR uint8); InputError when it cannot be decoded."""
        for _, frame in self.frames([0]):
            return frame
        raise InputError(self.name, "frame 0", "could not decode the first frame")

    def count_frames(self) -> int:
        """Count the frames by reading the whole file (packets only: no decoding)."""
        if self._cap is None:
            raise ValueError(f"{self.name}: the reader is closed")
        self._used = True
        n = 0
        while self._cap.grab():
            n += 1
        return n


def video_info(path, what: str = "video file") -> VideoInfo:
    """:class:`VideoInfo` of a video file (InputError when missing or unreadable)."""
    with VideoReader(path, what=what) as v:
        return v.info


def read_first_frame(path, what: str = "video file") -> np.ndarray:
    """The first frame of a video file, BGR uint8 (InputError when it cannot be read)."""
    with VideoReader(path, what=what) as v:
        return v.first_frame()


def iter_frames(path, size_wh=None, expected_frames: int | None = None, read_ahead: int = 0,
                indices=None, what: str = "video file"):
    """Yield ``(index, frame_bgr)`` of a video file and close it afterwards (see :class:`VideoReader`)."""
    with VideoReader(path, size_wh, expected_frames, read_ahead, what=what) as v:
        yield from v.frames(indices)
