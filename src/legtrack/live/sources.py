"""Live sources: IMU samples and camera frames as they arrive, on one clock.

IMU sources (:meth:`read` returns the samples received since the last call, each
``(segment, t_s, gyr_rad_s (3,), acc_m_s2 (3,), mag_uT (3,))``, segment 0 = thigh, 1 = shank):

- :class:`SessionImuReplay`: a session folder's IMU files replayed at real speed (or
  ``speed`` times it; ``inf``: as fast as the consumer reads), optionally with stalls;
- :class:`LslImuSource`: Lab Streaming Layer inlets (pylsl, the ``live`` extra), one
  stream per sensor or one stream with both (the channel layouts: :data:`LSL_CHANNELS_ONE`,
  :data:`LSL_CHANNELS_BOTH`), time-stamped by LSL and put on the local LSL clock.

Camera sources (:meth:`read` returns ``(t_s, frame_bgr)`` pairs, the newest frames):

- :class:`VideoFileSource`: a video file replayed at its frame rate (the session's
  ``frames.csv`` times when it is the session's video);
- :class:`DeviceSource`: an OpenCV capture device (index or URL/path), stamped on the
  source clock at grab time.

A :class:`Clock` is the time every source is stamped with: the session clock of a replay
(``t_start + speed (now - wall_start)``) or the LSL local clock.
"""
from __future__ import annotations

import threading
import time
from collections import deque
from pathlib import Path

import numpy as np

from ..errors import InputError, UsageError
from ..io import read_session
from ..io.video import VideoReader

__all__ = ["Clock", "SessionImuReplay", "LslImuSource", "VideoFileSource", "DeviceSource", "open_camera_source",
           "open_imu_source", "LSL_CHANNELS_ONE", "LSL_CHANNELS_BOTH", "lsl_available"]

#: Channels of an LSL stream carrying one IMU (SI units, sensor frame).
LSL_CHANNELS_ONE = ("gyr_x", "gyr_y", "gyr_z", "acc_x", "acc_y", "acc_z", "mag_x", "mag_y", "mag_z")
#: Channels of an LSL stream carrying both IMUs: the thigh's nine, then the shank's.
LSL_CHANNELS_BOTH = tuple(f"thigh_{c}" for c in LSL_CHANNELS_ONE) + tuple(f"shank_{c}" for c in LSL_CHANNELS_ONE)
SEGMENTS = ("thigh", "shank")


def lsl_available() -> tuple[bool, str]:
    """Whether pylsl imports and loads liblsl here, and why not."""
    try:
        import pylsl
        pylsl.local_clock()
    except Exception as e:  # noqa: BLE001 - any failure to load the library is the reason reported
        return False, f"pylsl/liblsl cannot be loaded: {type(e).__name__}: {e}"
    return True, ""


class Clock:
    """The stream clock, s: ``t0_s + speed * (monotonic() - wall0)``, or the LSL local clock.

    Parameters
    ----------
    t0_s : float, the stream time at :meth:`start`.
    speed : float, stream seconds per wall second (``inf``: no clock, as fast as possible).
    lsl : bool, use ``pylsl.local_clock()`` (the clock LSL time stamps are corrected to).
    """

    def __init__(self, t0_s: float = 0.0, speed: float = 1.0, lsl: bool = False):
        self.t0_s, self.speed, self.lsl = float(t0_s), float(speed), bool(lsl)
        self.wall0 = None

    @property
    def realtime(self) -> bool:
        return self.lsl or np.isfinite(self.speed)

    def start(self) -> None:
        """Start the clock (once: later calls keep the first start)."""
        if self.wall0 is None:
            self.wall0 = time.monotonic()

    def now(self) -> float | None:
        """The stream time now (None for an as-fast-as-possible replay)."""
        if self.lsl:
            import pylsl
            return pylsl.local_clock()
        if not np.isfinite(self.speed):
            return None
        if self.wall0 is None:
            self.start()
        return self.t0_s + self.speed * (time.monotonic() - self.wall0)

    def wall_of(self, t_s: float) -> float:
        """The ``time.monotonic()`` at which stream time ``t_s`` is due (replay clocks)."""
        self.start()
        return self.wall0 + (t_s - self.t0_s) / self.speed


class SessionImuReplay:
    """A session folder's thigh and shank IMU files, replayed on ``clock``.

    Parameters
    ----------
    session : legtrack.io.Session (its ``imu`` recordings).
    clock : Clock; an as-fast-as-possible clock hands ``batch`` samples per :meth:`read`.
    stalls : sequence of ``(segment, t_from_s, t_to_s, kind)``
        Simulated stalls: ``"hold"`` delivers the samples of the interval only when the
        stream clock reaches ``t_to_s`` (a buffering radio link), ``"drop"`` never (a
        disconnected sensor).
    batch : int, samples per :meth:`read` without a clock.
    """

    def __init__(self, session, clock: Clock, stalls=(), batch: int = 4):
        recs = [session.imu[s] for s in SEGMENTS]
        t = np.concatenate([r.time_s for r in recs])
        seg = np.concatenate([np.full(r.time_s.shape[0], k) for k, r in enumerate(recs)])
        idx = np.concatenate([np.arange(r.time_s.shape[0]) for r in recs])
        due = t.copy()
        keep = np.ones(t.shape[0], bool)
        for name, t_from, t_to, kind in stalls:
            if kind not in ("hold", "drop"):
                raise UsageError(f"stall kind must be 'hold' or 'drop', got {kind!r}")
            sel = (seg == SEGMENTS.index(name)) & (t >= t_from) & (t < t_to)
            if kind == "hold":
                due[sel] = t_to
            else:
                keep[sel] = False
        order = np.lexsort((seg, t, due))        # by delivery time, then time, thigh first
        order = order[keep[order]]
        self._recs, self._seg, self._idx, self._due = recs, seg[order], idx[order], due[order]
        self._next = 0
        self.clock, self.batch = clock, int(batch)
        self.t_first_s = float(t[np.isfinite(t)].min()) if np.any(np.isfinite(t)) else 0.0

    @property
    def ended(self) -> bool:
        return self._next >= self._seg.shape[0]

    def next_due_s(self) -> float:
        """Stream time of the next sample (inf when ended)."""
        return float(self._due[self._next]) if not self.ended else np.inf

    def read(self) -> list:
        now = self.clock.now()
        if now is None:
            stop = min(self._next + self.batch, self._seg.shape[0])
        else:
            stop = int(np.searchsorted(self._due, now, side="right"))
            stop = max(stop, self._next)
        out = []
        for k in range(self._next, stop):
            s, i = int(self._seg[k]), int(self._idx[k])
            r = self._recs[s]
            out.append((s, float(r.time_s[i]), r.gyr_rad_s[i], r.acc_m_s2[i], r.mag_uT[i]))
        self._next = stop
        return out

    def close(self) -> None:
        pass


class LslImuSource:
    """IMU samples from Lab Streaming Layer inlets.

    Parameters
    ----------
    names : sequence of str
        One name: a stream with both IMUs (18 channels, :data:`LSL_CHANNELS_BOTH`); two
        names: the thigh's stream and the shank's (9 channels each, :data:`LSL_CHANNELS_ONE`).
        Units: rad/s, m/s^2, uT (a stream without a magnetometer sends NaN there).
    timeout_s : float, how long to look for each stream.
    processing_flags : int or None
        pylsl post-processing of the time stamps; None: ``proc_clocksync | proc_monotonize``
        (the sender's stamps put on this machine's LSL clock, never decreasing). Add
        ``proc_dejitter`` for a sender that stamps at arrival instead of at the sample.
    idle_end_s : float or None
        The source counts as ended after this long without a sample (None: never; a live
        stream ends with Ctrl-C).
    """

    def __init__(self, names, timeout_s: float = 5.0, processing_flags: int | None = None,
                 idle_end_s: float | None = None):
        ok, why = lsl_available()
        if not ok:
            raise UsageError(f"--imu lsl:...: {why} (install the live extra: pip install 'legtrack[live]')")
        import pylsl
        names = list(names)
        if len(names) not in (1, 2):
            raise UsageError("--imu lsl:NAME (both IMUs in one stream) or lsl:THIGH,SHANK (one stream each)")
        self.inlets = []
        want = len(LSL_CHANNELS_BOTH) if len(names) == 1 else len(LSL_CHANNELS_ONE)
        for name in names:
            found = pylsl.resolve_byprop("name", name, 1, timeout_s)
            if not found:
                raise InputError(f"lsl:{name}", "", f"no LSL stream named {name!r} found within {timeout_s:g} s")
            info = found[0]
            if info.channel_count() != want:
                raise InputError(f"lsl:{name}", "channel count", f"expected {want} channels "
                                 f"({', '.join(LSL_CHANNELS_BOTH if want == 18 else LSL_CHANNELS_ONE)}), "
                                 f"got {info.channel_count()}")
            flags = pylsl.proc_clocksync | pylsl.proc_monotonize if processing_flags is None else processing_flags
            inlet = pylsl.StreamInlet(info, max_buflen=10, processing_flags=flags)
            inlet.open_stream(timeout=timeout_s)
            self.inlets.append(inlet)
        self.both = len(names) == 1
        self.idle_end_s = idle_end_s
        self._last_data = time.monotonic()
        self.ended = False

    def read(self) -> list:
        out = []
        if self.idle_end_s is not None and time.monotonic() - self._last_data > self.idle_end_s:
            self.ended = True
        for k, inlet in enumerate(self.inlets):
            chunk, stamps = inlet.pull_chunk(timeout=0.0)
            for row, t in zip(chunk, stamps):
                v = np.asarray(row, float)
                if self.both:
                    out.append((0, float(t), v[0:3], v[3:6], v[6:9]))
                    out.append((1, float(t), v[9:12], v[12:15], v[15:18]))
                else:
                    out.append((k, float(t), v[0:3], v[3:6], v[6:9]))
        if out:
            self._last_data = time.monotonic()
        out.sort(key=lambda r: (r[1], r[0]))
        return out

    def close(self) -> None:
        for inlet in self.inlets:
            inlet.close_stream()


class _ThreadedCamera:
    """A reader thread filling a short queue of ``(t_s, frame)``; the oldest frames are
    dropped (and counted) when the consumer falls behind."""

    def __init__(self, queue_len: int = 2):
        self._q = deque()
        self._qlen = queue_len
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.dropped = 0
        self.ended = False
        self.error = None
        self._thread = None

    def start(self) -> None:
        """Start reading (the first :meth:`read` does it too)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, daemon=True)
            self._thread.start()

    def _put(self, item):
        with self._lock:
            self._q.append(item)
            while len(self._q) > self._qlen:
                self._q.popleft()
                self.dropped += 1

    def read(self) -> list:
        self.start()
        with self._lock:
            out = list(self._q)
            self._q.clear()
        if self.error is not None:
            err, self.error = self.error, None
            raise err
        return out

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)


class VideoFileSource(_ThreadedCamera):
    """A video file replayed at its frame rate on ``clock`` (as fast as the consumer takes
    them without a clock: then no frame is dropped).

    ``times_s``: each frame's stream time (the session's ``frames.csv``); default
    ``t0_s + i / fps`` with the file's own frame rate.
    """

    def __init__(self, path, clock: Clock, times_s=None, t0_s: float = 0.0, size_wh=None):
        super().__init__(queue_len=2 if clock.realtime else 10 ** 9)
        self.times_s = None if times_s is None else np.asarray(times_s, float)
        self.video = VideoReader(path, size_wh, None if self.times_s is None else self.times_s.shape[0],
                                 what="video file (--camera)")
        self.fps = self.video.info.fps or 30.0
        self.clock, self.t0_s = clock, float(t0_s)
        self._sync = threading.Semaphore(4) if not clock.realtime else None

    def read(self) -> list:
        out = super().read()
        if self._sync is not None:
            for _ in out:
                self._sync.release()
        return out

    def _loop(self):
        try:
            with self.video as video:
                for i, frame in video.frames():
                    if self._stop.is_set():
                        return
                    t = float(self.times_s[i]) if self.times_s is not None else self.t0_s + i / self.fps
                    if self._sync is not None:          # as fast as possible: a few frames ahead at most
                        while not self._sync.acquire(timeout=0.1):
                            if self._stop.is_set():
                                return
                    else:
                        wait = self.clock.wall_of(t) - time.monotonic()
                        if wait > 0:
                            time.sleep(wait)
                    self._put((t, frame))
        except Exception as e:  # noqa: BLE001 - handed to the consumer's thread, raised there
            self.error = e
        finally:
            self.ended = True


class DeviceSource(_ThreadedCamera):
    """An OpenCV capture device (``index``: int, or a URL/path OpenCV opens as a stream).

    Frames are stamped on ``clock`` at grab time minus ``latency_s`` (the exposure's
    middle before the grab; measure it for the camera, docs/live.md). ``size_wh`` and
    ``fps`` are requested from the device (it may refuse: the first frame's size is
    checked against ``size_wh``).
    """

    def __init__(self, index, clock: Clock, size_wh=(640, 480), fps: float = 30.0, latency_s: float = 0.0):
        super().__init__(queue_len=1)
        import cv2
        self.cap = cv2.VideoCapture(index)
        if not self.cap.isOpened():
            raise InputError(f"camera {index}", "", "OpenCV cannot open the capture device")
        self.cap.set(cv2.CAP_PROP_FRAME_WIDTH, size_wh[0])
        self.cap.set(cv2.CAP_PROP_FRAME_HEIGHT, size_wh[1])
        self.cap.set(cv2.CAP_PROP_FPS, fps)
        self.name, self.clock, self.size_wh, self.latency_s = str(index), clock, tuple(size_wh), float(latency_s)

    def _loop(self):
        try:
            while not self._stop.is_set():
                ok = self.cap.grab()
                t = self.clock.now()
                if not ok:
                    break
                ok, frame = self.cap.retrieve()
                if not ok:
                    break
                if (frame.shape[1], frame.shape[0]) != self.size_wh:
                    raise InputError(f"camera {self.name}", "first frame",
                                     f"expected {self.size_wh[0]}x{self.size_wh[1]} pixels (session.toml [camera]), "
                                     f"the device gives {frame.shape[1]}x{frame.shape[0]}")
                self._put((t - self.latency_s, frame))
        except Exception as e:  # noqa: BLE001 - handed to the consumer's thread, raised there
            self.error = e
        finally:
            self.ended = True
            self.cap.release()


def open_imu_source(spec: str, clock: Clock, stalls=()):
    """``--imu``: ``lsl:NAME`` / ``lsl:THIGH,SHANK``, or a session folder to replay."""
    if spec.startswith("lsl:"):
        return LslImuSource([n for n in spec[4:].split(",") if n])
    return SessionImuReplay(read_session(spec, load_reference=False), clock, stalls)


def open_camera_source(spec: str, clock: Clock, camera_cfg, session_root=None, frame_times_s=None):
    """``--camera``: a device index (``0``), a video file (replayed at its frame rate; the
    session's own video with its ``frames.csv`` times), or a URL OpenCV opens."""
    size = (camera_cfg.width_px, camera_cfg.height_px)
    if spec.isdigit():
        return DeviceSource(int(spec), clock, size, camera_cfg.fps)
    p = Path(spec)
    if p.is_file():
        own = session_root is not None and p.resolve() == (Path(session_root) / camera_cfg.file).resolve()
        return VideoFileSource(p, clock, frame_times_s if own else None, camera_cfg.t0_s, size)
    if "://" in spec:
        return DeviceSource(spec, clock, size, camera_cfg.fps)
    raise InputError(spec, "", "--camera: expected a device index, a video file or a stream URL")
