"""The live fusion: IMU samples and camera joints in as they arrive, joint rows out.

:class:`LiveFusion` runs the streaming :class:`~legtrack.fusion.HybridEKF` (with its
filter-health policy) on the events of :func:`legtrack.fusion.run_fusion`, built one at
a time from the samples received so far, and the causal hip
(:class:`~legtrack.fusion.hip.HipFilter`, ``FusionParams.hip_mode = "filtered"``). The
maths is the batch code's own: the sample screening (:func:`~legtrack.fusion.screening.screen_imu`),
the knee constraint's inputs (:func:`~legtrack.fusion.screening.knee_inputs` on a window of
samples around the one needed), the camera vectors
(:func:`~legtrack.fusion.ekf.camera_measurements`), the chain hips
(:func:`~legtrack.fusion.chain.hip_camera_frames`) and the joints
(:func:`~legtrack.fusion.chain.joint_positions`) are called on the few rows they need
(``backend="numpy"``). With ``backend="numba"`` (the default) the per-sample part of it
runs in scalar kernels instead, one call per sample or row on preallocated buffers
(:mod:`legtrack.live._kernels`; the causal hip's step:
:class:`legtrack.fusion._hip_step.HipStepFilter`), each tested row by row against the
batch function it stands for (tests/test_live_kernels.py).

Events are processed in the batch order (time, then thigh, shank, knee, camera, output)
once every source has delivered past them: a source's *watermark* is the time of its last
sample, or ``now_s - max_lag_s`` when the caller gives the stream clock (a source that
stalls then no longer holds the others back; its samples that arrive behind the filter are
dropped and counted as late). Without ``now_s`` (a replay as fast as possible) the rows are
the batch filter's rows: ``run_fusion(session, camera, params=live_params(...),
backend="numpy")`` to numerical precision (tests/test_live.py).

Latency: a thigh row is final once the next thigh sample, two shank samples after it and a
camera frame at or after it have arrived (the batch filter's gyro interpolation and knee
constraint look one sample ahead): at 100 Hz and 30 fps, about one frame interval.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from ..fusion import FusionGeometry, FusionParams, HybridEKF
from ..fusion import model as M
from ..fusion.driver import KernelFilter
from ..fusion.chain import hip_camera_frames, joint_positions, q_world_segment_from_sensor
from ..fusion.ekf import camera_measurements
from ..fusion._hip_step import HipStepFilter
from ..fusion.hip import HIP_ACC_MAX_M_S2, HipFilter, hip_acceleration_world
from ..fusion.layout import EV_CAMERA, EV_KNEE, EV_OUTPUT, EV_SHANK, EV_THIGH
from ..fusion.screening import (KNEE_DW_MAX_RAD_S2, SATURATION_RTOL, knee_inputs, knee_masked, rows_within,
                                 screen_imu)
from ..fusion.state import initial_state
from ..io.model import ImuRecording
from ..kinematics.angles import angles_from_orientations
from ..rotations import quat_mul, quat_positive
from ..types import CameraJoints
from . import _kernels as _K
from .timing import StepTimes

__all__ = ["LiveFusion", "LiveRow", "live_params", "ROW_FLAGS", "SEGMENTS"]

SEGMENTS = ("thigh", "shank")
#: Bits of :attr:`LiveRow.flags` (and of the ``flags`` column of ``joints_live.csv``).
ROW_FLAGS = {"predicted": 1, "thigh_stalled": 2, "shank_stalled": 4, "camera_stalled": 8, "camera_lost": 16,
             "no_hip": 64}
#: Kept samples behind the filter, per segment (the windows of the knee constraint and the gyro difference).
_KEEP_BEHIND = 8


def live_params(params: FusionParams | None = None, mode: str = "fusion") -> FusionParams:
    """The parameters of the live filter: ``params`` (default :meth:`FusionParams.default`)
    for ``mode``, with the causal hip (``hip_mode = "filtered"``) and without the joint
    refinement (it interpolates the camera's corrections between frames, so it looks ahead),
    and measurement 1 from the gradient-descent step in every mode (``imu_orientation =
    "gd"``: the split filter of the IMU-only mode runs over a whole recording first), and
    the camera's own depths and hip (``camera_depth_from_imu = "off"``, ``hip_reprojection =
    False``: the chain depths need the IMU-only run over the whole recording first), and
    without the batch driver's widening at the camera's return after a loss
    (``camera_return_rotation_rate_rad_s = 0``, :mod:`legtrack.fusion.reacquire`: the live
    filter does not do it), and measurement 1 fed as recorded while the camera is lost
    (``camera_lost_orientation = "gd"``, :mod:`legtrack.fusion.lost_camera`: the carried
    orientation needs the split filter over the whole recording), and no batch estimate of the
    camera pose (``camera_pose_from_image = "off"``). Without the chain depths and the
    reprojection hip there is no depth gate live (``hip_depth_gate``): a frame whose camera
    labelled two markers as another pair reaches the filter. ``run_fusion`` with these
    parameters is the offline twin of :class:`LiveFusion`."""
    p = (params if params is not None else FusionParams.default()).for_mode(mode)
    return replace(p, hip_mode="filtered", joint_refine_var_m2=None, imu_orientation="gd",
                   imu_orientation_fusion=None, camera_depth_from_imu="off", hip_reprojection=False,
                   camera_return_rotation_rate_rad_s=0.0, camera_lost_orientation="gd",
                   camera_pose_from_image="off")


@dataclass
class LiveRow:
    """One output row (a thigh sample time).

    Attributes
    ----------
    time_s : float, session clock.
    p_world_joints_m : (3, 3) hip, knee, ankle, world (NED), m; NaN without a hip.
    q_world_thigh, q_world_shank : (4,) segment -> world.
    angles_deg : (2,) hip and knee flexion, deg.
    flags : int, bits of :data:`ROW_FLAGS`.
    x : (n,) the filter state.
    """

    time_s: float
    p_world_joints_m: np.ndarray
    q_world_thigh: np.ndarray
    q_world_shank: np.ndarray
    angles_deg: np.ndarray
    flags: int
    x: np.ndarray


class _Segment:
    """One IMU's received samples: the kept (screened, cleaned) ones in a window of
    preallocated buffers (time s, gyro rad/s, accelerometer m/s^2, magnetometer uT), with
    absolute indices ``base .. base + len - 1`` at buffer rows ``lo .. hi - 1``."""

    def __init__(self, capacity: int = 64):
        self.tb = np.empty(capacity)
        self.gb, self.ab, self.mb = (np.empty((capacity, 3)) for _ in range(3))
        self.lo = self.hi = 0  # buffer rows of the kept window
        self.base = 0          # absolute index of the window's first sample
        self.nxt = 0           # absolute index of the next unprocessed kept sample
        self.t_arrived = -np.inf
        self.ended = False
        self.first = None      # (gyr, mag) of the first kept sample
        self.first_acc = None  # (acc, mag) of the first with a finite accelerometer
        self.late = 0

    def __len__(self) -> int:
        return self.hi - self.lo

    @property
    def t(self) -> np.ndarray:
        """The window's times (a view), s."""
        return self.tb[self.lo:self.hi]

    def n(self) -> int:
        return self.base + self.hi - self.lo

    def pos(self, i: int) -> int:
        """Buffer row of absolute index ``i``."""
        return i - self.base + self.lo

    def time(self, i: int) -> float:
        return float(self.tb[i - self.base + self.lo])

    def get(self, i):
        """``(t, gyr, acc, mag)`` of absolute index ``i`` (copies)."""
        p = i - self.base + self.lo
        return float(self.tb[p]), self.gb[p].copy(), self.ab[p].copy(), self.mb[p].copy()

    def append(self, t, g, a, m) -> None:
        if self.hi == self.tb.shape[0]:
            k = self.hi - self.lo
            if 2 * k > self.tb.shape[0]:          # more than half full: grow
                for name in ("tb", "gb", "ab", "mb"):
                    old = getattr(self, name)
                    new = np.empty((2 * old.shape[0],) + old.shape[1:])
                    new[:k] = old[self.lo:self.hi]
                    setattr(self, name, new)
            else:                                 # move the window to the front
                for b in (self.tb, self.gb, self.ab, self.mb):
                    b[:k] = b[self.lo:self.hi].copy()
            self.lo, self.hi = 0, k
        p = self.hi
        self.tb[p] = t
        self.gb[p] = g
        self.ab[p] = a
        self.mb[p] = m
        self.hi = p + 1

    def window(self, lo: int, hi: int) -> ImuRecording:
        """Absolute indices ``[lo, hi)`` (clipped to the window) as a recording of views."""
        a, b = self.span(lo, hi)
        return ImuRecording(self.tb[a:b], self.gb[a:b], self.ab[a:b], self.mb[a:b])

    def span(self, lo: int, hi: int):
        """Buffer rows of absolute indices ``[lo, hi)`` clipped to the window."""
        lo, hi = max(lo, self.base), min(hi, self.n())
        return lo - self.base + self.lo, max(hi, lo) - self.base + self.lo

    def trim(self, keep_from: int) -> None:
        k = keep_from - self.base
        if k > 0:
            self.lo += min(k, self.hi - self.lo)
            self.base = keep_from


class LiveFusion:
    """Streaming twin of :func:`legtrack.fusion.run_fusion` (numpy backend) with the causal hip.

    Parameters
    ----------
    params : FusionParams
        Already for the mode and live (:func:`live_params`).
    geometry : FusionGeometry
    imu_configs : dict segment -> ImuConfig or None (ranges for the saturation test).
    mode : ``"fusion"`` (IMUs and camera) or ``"imu"`` (no camera; no hip: joints NaN).
    max_lag_s : float
        With a stream clock (``now_s`` in :meth:`poll`), how late a sample may arrive behind
        the newest time before the filter goes on without it, s.
    backend : ``"numba"`` (default: the kernel of ``track``, one event per call,
        :class:`~legtrack.fusion.driver.KernelFilter`) or ``"numpy"`` (the reference
        :class:`~legtrack.fusion.HybridEKF`); the same events in the same order either way.
    """

    def __init__(self, params: FusionParams, geometry: FusionGeometry, imu_configs=None, mode: str = "fusion",
                 max_lag_s: float = 0.15, backend: str = "numba"):
        if mode not in ("fusion", "imu"):
            raise ValueError(f"mode must be 'fusion' or 'imu', got {mode!r}")
        if backend not in ("numba", "numpy"):
            raise ValueError(f"backend must be 'numba' or 'numpy', got {backend!r}")
        if mode == "fusion" and geometry.q_world_camera is None:
            raise ValueError("mode 'fusion' needs the geometry's q_world_camera")
        self.params, self.geometry, self.mode = params, geometry, mode
        self.imu_configs = dict(imu_configs or {})
        self.max_lag_s = float(max_lag_s)
        self.seg = [_Segment(), _Segment()]
        self.backend = backend
        self.ekf = KernelFilter(params, geometry, nseg=2) if backend == "numba" else \
            HybridEKF(params, geometry, nseg=2, health=True)
        self.started = False
        self.t_first = None
        self.t_max_thigh = -np.inf
        self.t_max_shank = -np.inf
        self.rows = deque()            # (t, kept index or -1): thigh rows not yet written
        self.knee_next = 0             # absolute thigh index of the next knee decision
        self.knee = None               # (f, dw, valid) of knee_next once decided
        self.cam_pending = deque()     # screened frames: (t, kind, z, R, p, cov, cov_depth)
        self.cam_hold = []             # frames before the filter starts
        self.cam_t_arrived = -np.inf
        self.cam_t_max = -np.inf
        self.cam_prev_p = None
        self.cam_ended = mode != "fusion"
        self.cam_late = 0
        self.t_last_camera = -np.inf   # last camera frame accepted by the filter
        self.now_s = None
        self.out = deque()             # LiveRow, ready
        self.n_events = 0
        #: Wall and CPU time per step (:class:`~legtrack.live.timing.StepTimes`): screening of
        #: an IMU sample, its filter update, the knee constraint's inputs and its update, a
        #: camera update, a row (orientations, the hip's input), the row's causal hip (with
        #: its joints and angles), a frame's chain hip.
        self.timing = StepTimes(("push_imu", "imu_update", "knee_inputs", "knee_update", "camera_update", "row",
                                 "hip_row", "hip_camera"))
        self._out_done = -np.inf       # the last row of a rejected thigh sample processed
        self._fast = backend == "numba"   # the per-sample work in the scalar kernels of _kernels
        self._geo = _RowGeometry(geometry)
        self._screen = [_ScreenLimits(self.imu_configs.get(name), geometry, params) for name in SEGMENTS]
        self._kf, self._kdw = np.empty((2, 3)), np.empty((2, 3))
        self._scratch3 = tuple(np.empty(3) for _ in range(8))
        self._hip = _HipStage(params, geometry, self.timing, self._geo if self._fast else None) \
            if mode == "fusion" else None

    def warm_up(self) -> "LiveFusion | None":
        """Load the compiled kernels (numba backend: the filter's and the per-sample ones of
        :mod:`legtrack.live._kernels`) before the stream starts, so that the first sample is
        on time: one second of a resting leg (and camera frames in fusion mode) through a
        throw-away engine, which is returned (None with the NumPy backend). This engine's
        state is not touched."""
        if self.backend != "numba":
            return None
        KernelFilter.warm_up(self.params, self.geometry)
        eng = LiveFusion(self.params, self.geometry, self.imu_configs, self.mode, self.max_lag_s, "numba")
        geo = self.geometry
        acc = np.array([0.0, 0.0, -geo.gravity_m_s2])
        with np.errstate(all="ignore"):
            for k in range(100):
                t = 0.01 * k
                for s in range(2):
                    eng.push_imu(s, t, np.zeros(3), acc, np.asarray(geo.field_world_uT, float))
                if k % 3 == 1 and self.mode == "fusion":     # frames after the start, each a new image
                    p = np.array([[0.0, 0.0, 2.0], [0.0, 0.4, 2.0], [0.0, 0.8, 2.0]]) + 1e-4 * k
                    eng.push_camera(t, p, np.tile(1e-4 * np.eye(3), (3, 1, 1)))
                eng.poll()
            eng.end()
            eng.poll()
            # the read-only "no hip" input, as the rows without a hip pass it
            _make_row(0.0, eng.ekf.x.copy(), np.array([1.0, 0, 0, 0]), np.array([1.0, 0, 0, 0]), _NAN3, geo, 0,
                      eng._geo)
            HipStepFilter(np.zeros(3), 0.0, 1.0, 1e-4).set_input(_NAN3)
        return eng

    # -- input ------------------------------------------------------------------------------
    def push_imu(self, segment, t_s, gyr_rad_s, acc_m_s2, mag_uT=(np.nan, np.nan, np.nan)) -> None:
        """One IMU sample (session clock, s; rad/s, m/s^2, uT; sensor frame)."""
        tic = self.timing.start()
        self._push_imu(segment, t_s, gyr_rad_s, acc_m_s2, mag_uT)
        self.timing.stop("push_imu", tic)

    def _push_imu(self, segment, t_s, gyr_rad_s, acc_m_s2, mag_uT) -> None:
        s = segment if isinstance(segment, int) else SEGMENTS.index(segment)
        sg = self.seg[s]
        t = float(t_s)
        g, a, m = (np.ascontiguousarray(v, float).reshape(3) for v in (gyr_rad_s, acc_m_s2, mag_uT))
        t_max = self.t_max_thigh if s == 0 else self.t_max_shank
        if not (np.isfinite(t) and t > t_max):
            return                      # an unusable time (screen_imu: time_ok)
        if s == 0:
            self.t_max_thigh = t
        else:
            self.t_max_shank = t
        if t > sg.t_arrived:
            sg.t_arrived = t
        if self.started and t <= self.ekf.t:
            sg.late += 1                # behind the filter (the source had stalled): dropped
            return
        if self._fast:
            bits = self._screen[s].screen(g, a, m)
            keep, acc_ok, mag_ok = bits & _K.KEEP, bits & _K.ACC_OK, bits & _K.MAG_OK
        else:
            rec = ImuRecording(np.array([t]), g[None], a[None], m[None])
            scr = screen_imu(rec, self.imu_configs.get(SEGMENTS[s]), self.geometry, self.params)
            keep, acc_ok, mag_ok = bool(scr["keep"][0]), scr["acc_ok"][0], scr["mag_ok"][0]
        if s == 0 and (not self.started or t >= self.t_first):
            self.rows.append((t, sg.n() if keep else -1))
        if not keep:
            return
        acc = a if acc_ok else _NAN3
        mag = m if mag_ok else _NAN3
        sg.append(t, g, acc, mag)
        if sg.first is None:
            sg.first = (g.copy(), mag.copy())
        if sg.first_acc is None and acc_ok:
            sg.first_acc = (acc.copy(), mag.copy())

    def push_camera(self, t_s, p_camera_joints_m, cov_camera_joints_m2, cov_depth_m2=None) -> None:
        """One camera frame's joints (session clock, s; camera frame, m; ``(3, 3)``,
        ``(3, 3, 3)``, ``(3, 3)`` or None), from :class:`~legtrack.camera.CameraTracker`."""
        if self.mode != "fusion":
            return
        t = float(t_s)
        p = np.asarray(p_camera_joints_m, float).reshape(3, 3)
        c = np.asarray(cov_camera_joints_m2, float).reshape(3, 3, 3)
        cz = None if cov_depth_m2 is None else np.asarray(cov_depth_m2, float).reshape(3, 3)
        if np.isfinite(t):
            self.cam_t_arrived = max(self.cam_t_arrived, t)
        if not self.started:
            self.cam_hold.append((t, p, c, cz))
            return
        self._screen_camera(t, p, c, cz)

    def _screen_camera(self, t, p, c, cz):
        """:func:`~legtrack.fusion.screening.screen_camera` for one frame."""
        if not (np.isfinite(t) and t >= self.t_first):
            return
        if not t > self.cam_t_max:
            self.cam_t_max = max(self.cam_t_max, t)
            return                                  # out of order
        self.cam_t_max = t
        prev, self.cam_prev_p = self.cam_prev_p, p
        if prev is not None and np.any(np.isfinite(p)) and np.all((p == prev) | (np.isnan(p) & np.isnan(prev))):
            return                                  # a repeated image
        if t <= self.ekf.t:
            self.cam_late += 1
            return
        kind, z, R = camera_measurements(p[None], c[None], self.params, None if cz is None else cz[None])
        self.cam_pending.append((t, int(kind[0]), z[0], R[0], p, c, cz))

    def end(self, source: str | None = None) -> None:
        """A source ended (``"thigh"``, ``"shank"``, ``"camera"``; None: all): the events
        waiting for it are processed now."""
        for name in (SEGMENTS + ("camera",)) if source is None else (source,):
            if name == "camera":
                self.cam_ended = True
            else:
                self.seg[SEGMENTS.index(name)].ended = True

    # -- output -----------------------------------------------------------------------------
    def poll(self, now_s: float | None = None) -> list:
        """Process every event that is safe now and return the finished rows
        (:class:`LiveRow`, in time order). ``now_s``: the stream clock (session clock, s), or
        None (wait for every source, as a replay does)."""
        self.now_s = now_s
        if not self.started:
            self._try_start()
        if self.started:
            self._pump()
        if self._hip is not None:
            self._hip.flush_ready(self._all_ended())
        out = list(self.out)
        self.out.clear()
        if self._hip is not None:
            out = self._hip.take()
        return out

    def stalled(self, now_s: float, after_s: float | None = None) -> dict:
        """Which sources have sent nothing for ``after_s`` (default ``max_lag_s``) at stream
        time ``now_s``: name -> seconds since their last sample."""
        lim = now_s - (self.max_lag_s if after_s is None else after_s)
        out = {}
        for name, t in (("thigh", self.seg[0].t_arrived), ("shank", self.seg[1].t_arrived),
                        ("camera", self.cam_t_arrived if self.mode == "fusion" else np.inf)):
            if t < lim and not (name == "camera" and self.cam_ended) and \
                    not (name != "camera" and self.seg[SEGMENTS.index(name)].ended):
                out[name] = now_s - t if np.isfinite(t) else np.inf
        return out

    def predicted_row(self, t_s: float, flags: int = 0):
        """A row at ``t_s`` predicted from the filter's state on a copy (the filter itself
        is not moved): what the console and the files show while the thigh IMU stalls."""
        if not self.started or t_s <= self.ekf.t:
            return None
        x, _ = M.predict(self.ekf.x.copy(), self.ekf.P.copy(), float(t_s) - self.ekf.t, self.params,
                         np.zeros((2, 3)), np.zeros(2), np.zeros(2))
        q_th, q_sh = _segment_orientations(x, self.geometry)
        hip = self._hip.predict_hip(t_s) if self._hip is not None else np.full(3, np.nan)
        return _make_row(t_s, x, q_th, q_sh, hip, self.geometry, flags | ROW_FLAGS["predicted"],
                         self._geo if self._fast else None)

    @property
    def late_counts(self) -> dict:
        return {"thigh": self.seg[0].late, "shank": self.seg[1].late, "camera": self.cam_late}

    # -- the event loop ---------------------------------------------------------------------
    def _watermark(self, name) -> float:
        forced = -np.inf if self.now_s is None else self.now_s - self.max_lag_s
        if name == "camera":
            if self.cam_ended:
                return np.inf
            return max(self.cam_t_arrived, forced)
        sg = self.seg[SEGMENTS.index(name)]
        return np.inf if sg.ended else max(sg.t_arrived, forced)

    def _all_ended(self) -> bool:
        return self.seg[0].ended and self.seg[1].ended and self.cam_ended

    def _try_start(self):
        th, sh = self.seg
        if th.first_acc is None or sh.first_acc is None:
            if th.ended and sh.ended:
                self.rows.clear()
            return
        # paper eq. 21 from each segment's first kept sample (its first finite accelerometer sample)
        gyr0 = np.array([th.first[0], sh.first[0]])
        acc0 = np.array([th.first_acc[0], sh.first_acc[0]])
        mag0 = np.array([th.first[1], sh.first[1]])
        x0, P0 = initial_state(self.params, gyr0, acc0, mag0, self.geometry.field_world_uT)
        self.t_first = min(th.time(th.base), sh.time(sh.base))
        self.ekf.start(self.t_first, x0, P0, acc0, np.array([th.first_acc[1], sh.first_acc[1]]))
        self.started = True
        self.rows = deque(r for r in self.rows if r[0] >= self.t_first)
        for fr in self.cam_hold:
            self._screen_camera(*fr)
        self.cam_hold = []

    def _lookahead_ok(self, t) -> bool:
        """Every segment's next sample is known (or will not come in time)."""
        for sg in self.seg:
            if sg.nxt < sg.n() or sg.ended:
                continue
            if self.now_s is not None and self.now_s - self.max_lag_s >= t:
                continue
            return False
        return True

    def _decide_knee(self) -> bool:
        """The knee constraint's inputs at thigh sample ``knee_next`` once its window is in."""
        th, sh = self.seg
        k = self.knee_next
        if k >= th.n():
            return False
        t = th.time(k)
        forced = self.now_s is not None and self.now_s - self.max_lag_s >= t
        if not (k + 1 < th.n() or th.ended or forced):
            return False
        ts = sh.t
        i_right = int(np.searchsorted(ts, t, side="right"))
        if not (ts.shape[0] - i_right >= 2 or sh.ended or forced):
            return False
        tic = self.timing.start()
        j = sh.base + (i_right - 1 if i_right > 0 and ts[i_right - 1] == t else i_right)  # searchsorted "left"
        if self._fast:
            lo, hi = th.span(k - 2, k + 3)
            lo_s, hi_s = sh.span(j - 3, j + 4)
            f, dw = np.empty((2, 3)), np.empty((2, 3))
            valid = _K.knee_row(th.tb, th.gb, th.ab, lo, hi, th.pos(k), sh.tb, sh.gb, sh.ab, lo_s, hi_s, t,
                                self.params.imu_gap_s, KNEE_DW_MAX_RAD_S2, f, dw, self._scratch3[0],
                                self._scratch3[1])
            self.knee = (f, dw, bool(valid))
        else:
            rth = knee_masked(th.window(k - 2, k + 3), self.params.imu_gap_s)
            rsh = knee_masked(sh.window(j - 3, j + 4), self.params.imu_gap_s)
            if rsh.time_s.shape[0] == 0:
                self.knee = (None, None, False)
            else:
                f, dw, valid = knee_inputs(rth, rsh, np.array([t]))
                self.knee = (f[0], dw[0], bool(valid[0]))
        self.timing.stop("knee_inputs", tic)
        return True

    def _candidate(self):
        """The next event ``(t, type)`` and whether its inputs are known; None: no event."""
        th, sh = self.seg
        best = None
        if th.nxt < th.n():
            best = (th.time(th.nxt), EV_THIGH)
        if sh.nxt < sh.n():
            c = (sh.time(sh.nxt), EV_SHANK)
            best = c if best is None or c < best else best
        if self.knee_next < th.n():
            c = (th.time(self.knee_next), EV_KNEE)
            best = c if best is None or c < best else best
        if self.cam_pending:
            c = (self.cam_pending[0][0], EV_CAMERA)
            best = c if best is None or c < best else best
        for t_r, i_r in self.rows:      # rows of rejected thigh samples are events of their own
            if i_r < 0 and t_r > self._out_done:
                c = (t_r, EV_OUTPUT)
                best = c if best is None or c < best else best
                break
            if i_r >= 0 and best is not None and t_r > best[0]:
                break
        return best

    def _pump(self):
        with np.errstate(all="ignore"):
            self._pump_events()

    def _pump_events(self):
        th, sh = self.seg
        ekf, timing = self.ekf, self.timing
        while True:
            cand = self._candidate()
            t_safe = min(self._watermark("thigh"), self._watermark("shank"), self._watermark("camera"))
            # rows whose every event is done
            while self.rows and (cand is None or self.rows[0][0] < cand[0]) and self.rows[0][0] <= t_safe:
                self._emit_row(self.rows.popleft())
            if cand is None:
                break
            t, typ = cand
            if t > t_safe or not self._lookahead_ok(t):
                break
            if typ == EV_KNEE and self.knee is None and not self._decide_knee():
                break
            tic = timing.start()
            for s, sg in enumerate(self.seg):   # announce each segment's next sample (as the batch driver)
                if sg.nxt < sg.n():
                    p = sg.pos(sg.nxt)
                    ekf.set_next_gyro(s, float(sg.tb[p]), sg.gb[p].copy())
                else:
                    ekf.set_next_gyro(s, None, None)
            if typ == EV_THIGH or typ == EV_SHANK:
                sg = self.seg[typ]
                _, g, a, m = sg.get(sg.nxt)
                ekf.update_imu(typ, t, g, a, m)
                sg.nxt += 1
                sg.trim(sg.nxt - _KEEP_BEHIND)
                timing.stop("imu_update", tic)
            elif typ == EV_KNEE:
                f, dw, valid = self.knee
                if valid:
                    ekf.update_knee(t, f, dw)
                self.knee_next += 1
                self.knee = None
                timing.stop("knee_update", tic)
            elif typ == EV_CAMERA:
                tc, kind, z, R, p, c, cz = self.cam_pending.popleft()
                ekf.update_camera_vectors(kind, z, R, tc)
                if kind != 0 and ekf.gate_open:
                    self.t_last_camera = tc
                if self._hip is not None:
                    self._hip.push_camera(tc, p, c, cz)
                timing.stop("camera_update", tic)
            else:
                ekf.advance(t)
                self._out_done = t
            self.n_events += 1
            th.trim(min(th.nxt, self.knee_next) - _KEEP_BEHIND)

    def _emit_row(self, row):
        tic = self.timing.start()
        self._row(row)
        self.timing.stop("row", tic)

    def _row(self, row):
        t, i = row
        x = self.ekf.x.copy()
        flags = 0
        if self.now_s is not None:
            for name in self.stalled(self.now_s):
                flags |= ROW_FLAGS[f"{name}_stalled"]
        if self.mode == "fusion" and t - self.t_last_camera > self.params.camera_lost_s:
            flags |= ROW_FLAGS["camera_lost"]
        if not np.isfinite(x).all():
            return
        if self._fast:
            q = np.empty((2, 4))
            sc = self._scratch3
            _K.segment_orientations(x, self._geo.mo(x), self._geo.q_segment_sensor, q, self._geo.s4a,
                                    self._geo.s4b, sc[0])
            q_th, q_sh = q[0], q[1]
        else:
            q_th, q_sh = _segment_orientations(x, self.geometry)
        if self._hip is None:
            self.out.append(_make_row(t, x, q_th, q_sh, _NAN3, self.geometry, flags,
                                      self._geo if self._fast else None))
            return
        a_hip = self._hip_input(t, i, x)
        self._hip.push_row(t, x, q_th, q_sh, a_hip, flags)

    def _hip_input(self, t, i, x):
        """The hip acceleration at thigh row ``i`` (:func:`legtrack.fusion.hip.select_hip`'s input)."""
        th = self.seg[0]
        if i < 0:
            return _NAN3
        if self._fast and th.base <= i < th.n():
            lo, hi = th.span(i - 1, i + 2)
            g = self._geo
            out = np.empty(3)
            _K.hip_input(x, g.mo(x), g.A0, g.p_knee0, g.axis0, th.tb, th.gb, th.ab, lo, hi, th.pos(i),
                         g.gravity_m_s2, HIP_ACC_MAX_M_S2, out, *self._scratch3[:6])
            return out
        w = th.window(i - 1, i + 2)
        k = i - max(i - 1, th.base)
        dgyr = np.gradient(w.gyr_rad_s, w.time_s, axis=0) if w.time_s.shape[0] > 1 else np.zeros_like(w.gyr_rad_s)
        f = w.acc_m_s2[k]
        geo = self.geometry
        mo = M.mount_offset(x.shape[0])
        if mo >= 0:
            A0 = geo.segment_frame_sensor_m()[0]
            r_hip = geo.p_sensor_knee_m[0] - M.mount_directions(x[None, mo:mo + M.NM]) @ A0.T
        else:
            r_hip = geo.p_sensor_knee_m[0] - geo.segment_axis_sensor_m()[0]
        a = hip_acceleration_world(x[None, M.IQ:M.IQ + 4], x[None, M.IW:M.IW + 3], dgyr[k][None], f[None], r_hip,
                                   geo.gravity_m_s2)
        with np.errstate(invalid="ignore"):
            a[~rows_within(a, HIP_ACC_MAX_M_S2)] = np.nan
        return a[0]


_NAN3 = np.full(3, np.nan)
_NAN3.flags.writeable = False


class _ScreenLimits:
    """One IMU's screening constants for :func:`legtrack.live._kernels.screen_sample`
    (those of :func:`~legtrack.fusion.screening.screen_imu`)."""

    def __init__(self, imu_cfg, geo: FusionGeometry, params: FusionParams):
        def lim(rng):
            if rng is None or not np.isfinite(rng) or rng <= 0:
                return np.inf
            return float(rng) * (1.0 - SATURATION_RTOL)
        F = np.asarray(geo.field_world_uT, float)
        self.args = (lim(None if imu_cfg is None else imu_cfg.gyr_range_rad_s),
                     lim(None if imu_cfg is None else imu_cfg.acc_range_m_s2), float(np.linalg.norm(F)), float(F[2]),
                     float(geo.gravity_m_s2), float(params.mag_norm_tol), float(params.mag_dip_acc_tol_m_s2),
                     float(params.mag_dip_gyr_tol_rad_s), float(params.mag_dip_tol_deg))

    def screen(self, g, a, m) -> int:
        return int(_K.screen_sample(g, a, m, *self.args))


class _RowGeometry:
    """The geometry of a row in the kernels' arrays: ``q_segment_sensor (2, 4)``, the thigh's
    ``A0 = segment_frame_sensor_m()[0]``, ``p_knee0`` (its ``p_sensor_knee_m``) and ``axis0``
    (its ``segment_axis_sensor_m()``), the lengths, gravity; scratch quaternions."""

    def __init__(self, geo: FusionGeometry):
        self.q_segment_sensor = np.ascontiguousarray(geo.q_segment_sensor, float)
        self.A0 = np.ascontiguousarray(geo.segment_frame_sensor_m()[0], float)
        self.p_knee0 = np.ascontiguousarray(geo.p_sensor_knee_m[0], float)
        self.axis0 = np.ascontiguousarray(geo.segment_axis_sensor_m()[0], float)
        self.length_m = np.ascontiguousarray(geo.length_m[:2], float)
        self.gravity_m_s2 = float(geo.gravity_m_s2)
        self.s4a, self.s4b = np.empty(4), np.empty(4)
        self.sc = np.empty((8, 3))
        self._mo = {}

    def mo(self, x) -> int:
        n = x.shape[0]
        if n not in self._mo:
            self._mo[n] = M.mount_offset(n)
        return self._mo[n]


def _segment_orientations(x, geo):
    """``q_world_thigh, q_world_shank (4,)`` from a state (as :func:`run_fusion`)."""
    mo = M.mount_offset(x.shape[0])
    out = []
    for s in range(2):
        q = q_world_segment_from_sensor(x[None, M.NS * s + M.IQ:M.NS * s + M.IQ + 4], geo.q_segment_sensor[s])
        if mo >= 0:
            q = quat_mul(q, M.q_segment0_segment(x[None, mo + M.NM * s:mo + M.NM * (s + 1)]))
        out.append(quat_positive(q)[0])
    return out[0], out[1]


def _make_row(t, x, q_th, q_sh, p_hip, geo, flags, fast: "_RowGeometry | None" = None) -> LiveRow:
    """The row at ``t``: joints from the hip and the orientations, angles; ``fast`` (the
    kernels' geometry) computes them in :func:`legtrack.live._kernels.joints_angles`."""
    if not (np.isfinite(p_hip[0]) and np.isfinite(p_hip[1]) and np.isfinite(p_hip[2])):
        flags |= ROW_FLAGS["no_hip"]
    if fast is not None:
        joints, ang = np.empty((3, 3)), np.empty(2)
        _K.joints_angles(np.asarray(p_hip, float), q_th, q_sh, fast.length_m, joints, ang, fast.sc)
        return LiveRow(float(t), joints, q_th, q_sh, ang, int(flags), x)
    joints = joint_positions(np.asarray(p_hip, float)[None], q_th[None], q_sh[None], geo.length_m[0],
                             geo.length_m[1])[0]
    ang = angles_from_orientations(q_th[None], q_sh[None])[0]
    return LiveRow(float(t), joints, q_th, q_sh, ang, int(flags), x)


class _HipStage:
    """The causal hip of the rows (:class:`~legtrack.fusion.hip.HipFilter`), in the batch
    order: rows and camera hips by time, at equal times the row first. A camera hip needs
    the orientations at its time (slerped between the rows around it); the filter starts at
    the first camera hip, so the rows before it wait for it."""

    #: Rows wait this long (s) for the first camera hip, then are written without a hip.
    MAX_HOLD_S = 1.0

    def __init__(self, params, geometry, timing, fast: "_RowGeometry | None" = None):
        self.p, self.geo, self.timing, self.fast = params, geometry, timing, fast
        self.rows = deque()        # rows not yet through the hip filter
        self.cams = deque()        # camera frames not yet through it
        self.recent = deque(maxlen=4)   # (t, q_th, q_sh) of the last rows through (for the slerp)
        self.filter = None
        self.ready = deque()

    def push_row(self, t, x, q_th, q_sh, a_hip, flags):
        self.rows.append((t, x, q_th, q_sh, a_hip, flags))

    def push_camera(self, t, p, c, cz):
        self.cams.append((t, p, c, cz, None, None))

    def _camera_hip(self, t, p, c, cz, rows_q):
        """The frame's chain hip (world) and covariance, or None when not yet computable."""
        cam = CameraJoints(np.array([t]), p[None], np.full((1, 3, 3), np.nan), c[None], np.full((1, 3, 2), np.nan),
                           None if cz is None else cz[None])
        if self.p.hip_chain_var_m2 is None:
            _, hw, cw = hip_camera_frames(cam, self.geo.q_world_camera, self.geo.p_world_camera_m)
        else:
            tq = np.array([r[0] for r in rows_q])
            qt = np.array([r[1] for r in rows_q])
            qs = np.array([r[2] for r in rows_q])
            _, hw, cw = hip_camera_frames(cam, self.geo.q_world_camera, self.geo.p_world_camera_m, qt, qs, tq,
                                          self.geo.length_m, orientation_var_m2=self.p.hip_chain_var_m2)
        return hw[0], cw[0]

    def _slerp_rows(self, tc, final):
        """The rows around ``tc`` (last one before it, first one at or after it), or None."""
        known = list(self.recent) + [(r[0], r[2], r[3]) for r in self.rows]
        if not known:
            return None
        ts = np.array([r[0] for r in known])
        j = int(np.searchsorted(ts, tc))
        if j >= ts.shape[0] and not final:
            return None
        if len(known) < 2:
            return known if final else None
        j = min(max(j, 1), len(known) - 1)
        return known[j - 1:j + 1]

    def flush_ready(self, final: bool):
        """Run the rows and frames whose inputs are known through the hip filter."""
        for k, cam in enumerate(self.cams):          # the chain hips, in order, as far as the rows allow
            if cam[4] is not None:
                continue
            rows_q = self._slerp_rows(cam[0], final)
            if rows_q is None:
                break
            tic = self.timing.start()
            self.cams[k] = cam[:4] + self._camera_hip(*cam[:4], rows_q)
            self.timing.stop("hip_camera", tic)
        if self.filter is None:
            first = next((c for c in self.cams if c[4] is not None and np.all(np.isfinite(c[4]))), None)
            if first is None:
                undecided = any(c[4] is None for c in self.cams)
                final = final and not undecided
                while self.rows and (final or self.rows[-1][0] - self.rows[0][0] > self.MAX_HOLD_S):
                    self._release(self.rows.popleft(), _NAN3)   # no camera hip (yet)
                while self.cams and self.cams[0][4] is not None:
                    self.cams.popleft()
                return
            t0 = min(first[0], self.rows[0][0]) if self.rows else first[0]
            self.filter = (HipFilter if self.fast is None else HipStepFilter)(first[4], t0, self.p.hip_acc_psd_m2_s3, self.p.hip_var_floor_m2,
                                                                              self.p.hip_nis_gate,
                                                                              self.p.camera_max_rejects)
        while self.rows or self.cams:
            t_row = self.rows[0][0] if self.rows else np.inf
            if self.cams and self.cams[0][0] < t_row:   # a frame before the next row (at equal times the row first)
                tc, _, _, _, hw, cw = self.cams[0]
                if hw is None:
                    break
                self.cams.popleft()
                if np.all(np.isfinite(hw)):
                    self.filter.predict(tc)
                    self.filter.update(hw, cw)
                continue
            if not self.rows:
                break
            self._through(self.rows.popleft())

    def _through(self, r):
        tic = self.timing.start()
        t, x, q_th, q_sh, a_hip, flags = r
        self.filter.predict(t)
        self.filter.set_input(a_hip)
        self._release(r, self.filter.x[:3].copy())
        self.timing.stop("hip_row", tic)

    def _release(self, r, hip):
        t, x, q_th, q_sh, a_hip, flags = r
        self.recent.append((t, q_th, q_sh))
        self.ready.append(_make_row(t, x, q_th, q_sh, hip, self.geo, flags, self.fast))

    def predict_hip(self, t):
        if self.filter is None:
            return np.full(3, np.nan)
        dt = t - self.filter.t
        return self.filter.x[:3] + dt * self.filter.x[3:] + 0.5 * dt * dt * self.filter.u

    def take(self) -> list:
        out = list(self.ready)
        self.ready.clear()
        return out
