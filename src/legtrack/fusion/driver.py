"""The batch driver: runs a scheduled event list through the numba kernel or the NumPy
reference :class:`~legtrack.fusion.HybridEKF`, with the filter-health policy of
:mod:`legtrack.fusion.health`, and collects the outputs and diagnostics."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..rotations import quat_to_matrix
from .ekf import HybridEKF
from .events import Events
from .health import HealthMonitor, latest_usable_sample
from .layout import (EV_CAMERA, EV_KNEE, EV_N_IMU, EV_OUTPUT, STAGE_AFTER_PREDICTION, STAGE_AFTER_UPDATE, STAGE_GAP_RESET,
                     STAGE_SKIP_GAP_TEST, KernelEvents, KernelInputs, KernelModel, KernelOutputs, LoopState,
                     pack_params)
from .params import FusionGeometry, FusionParams
from .lost_camera import camera_losses, carry_orientation, loss_offsets
from .reacquire import return_variances, widen_orientation

__all__ = ["run_events", "KernelFilter"]


def _kernel():
    """The numba kernel module, imported on first use: the default numba cache directory
    (the repository's ``.numba_cache``) is set before numba compiles it."""
    os.environ.setdefault("NUMBA_CACHE_DIR", str(Path(__file__).resolve().parents[3] / ".numba_cache"))
    from . import _kernel as K
    return K


def _outputs(n_out, n, nseg, nmax, nk, F) -> dict:
    return dict(x=np.full((n_out, n), np.nan), pdiag=np.full((n_out, n), np.nan),
                d1_y=np.full((nseg, nmax, 7), np.nan), d1_s=np.full((nseg, nmax, 7), np.nan),
                d1_nis=np.full((nseg, nmax), np.nan), d1_gate=np.zeros((nseg, nmax), bool),
                d2_y=np.full((nk, 3), np.nan), d2_s=np.full((nk, 3, 3), np.nan), d2_nis=np.full(nk, np.nan),
                d3_y=np.full((F, 6), np.nan), d3_s=np.full((F, 6, 6), np.nan), d3_nis=np.full(F, np.nan),
                d3_ok=np.zeros(F, bool), health=[])


def run_events(ev: Events, nseg, x0, P0, t0, imu_t, imu, knee_f, knee_dw, cam, params: FusionParams,
               geometry: FusionGeometry, backend, n_out=None, q_lost_reference=None, offsets_after=None) -> dict:
    """Run the events from the state ``x0, P0`` at ``t0`` (s).

    ``imu_t`` per segment sample times, ``imu`` per segment ``(gyr, acc, mag)``; ``knee_f,
    knee_dw (K, 2, 3)`` the knee constraint's inputs; ``cam = (kind, z, R)`` the camera
    vectors; ``n_out`` output rows (default the first segment's samples). Returns a dict:
    ``x``, ``pdiag`` per output row, the raw diagnostic arrays (``d1_*``, ``d2_*``,
    ``d3_*``) and the health log ``health`` (list of ``(t, segment, reasons)``).

    At the camera's return after a loss (:mod:`~legtrack.fusion.reacquire`) the segments'
    orientation covariance is widened before the returning frame's update
    (``params.camera_return_rotation_rate_rad_s``; 0: never).

    ``q_lost_reference``: per segment an orientation ``q_world_sensor (N_s, 4)`` at its sample
    times (the split filter's) that measurement 1 follows while the camera is lost, carried
    with its offset to the fused orientation before the loss (:mod:`~legtrack.fusion.lost_camera`;
    None: the samples as they are). The run stops at each loss to measure the offset. With
    ``params.camera_lost_return_offset`` a loss the camera comes back from gets a second run,
    the offset moving through the loss to the one the first run measured after the return
    (``offsets_after``: ``{t_end_s: (nseg, 3) rad}``, :func:`~legtrack.fusion.lost_camera.carry_orientation`).
    """
    n = x0.shape[0]
    n_out = imu[0][0].shape[0] if n_out is None else int(n_out)
    nmax = max(g.shape[0] for g, _, _ in imu)
    gyr = np.full((nseg, nmax, 3), np.nan)
    acc = np.full((nseg, nmax, 3), np.nan)
    mag = np.full((nseg, nmax, 3), np.nan)
    tim = np.full((nseg, nmax), np.inf)
    nsamp = np.zeros(nseg, np.int64)
    for s, (g, a, m) in enumerate(imu):
        gyr[s, :g.shape[0]], acc[s, :g.shape[0]], mag[s, :g.shape[0]] = g, a, m
        nsamp[s] = g.shape[0]
    for s in range(nseg):
        tim[s, :nsamp[s]] = imu_t[s]
    cam_kind, cam_z, cam_R = cam
    out = _outputs(n_out, n, nseg, nmax, knee_f.shape[0], cam_kind.shape[0])
    returns = return_variances(ev.t, ev.type, ev.idx, cam_kind, params)
    losses = {}
    if q_lost_reference is not None:
        row_t = np.full(n_out, np.nan)
        has_row = ev.row >= 0
        row_t[ev.row[has_row]] = ev.t[has_row]

        def carry(t_last, t_start, t_end):
            off = loss_offsets(row_t, out["x"], t_last, params.camera_lost_window_s, imu_t, q_lost_reference, nseg)
            carry_orientation(acc, mag, tim, nsamp, q_lost_reference, off, t_start, t_end,
                              params.camera_lost_offset_tau_s, geometry.field_world_uT, geometry.gravity_m_s2,
                              params.camera_lost_every, None if offsets_after is None else offsets_after.get(t_end))
        loss_list = camera_losses(ev.t, ev.type, ev.idx, cam_kind, params.camera_lost_s)
        for e, t_last, t_start, t_end in loss_list:
            losses[e] = (lambda a=t_last, b=t_start, c=t_end: carry(a, b, c))
    if backend == "numba":
        _run_numba(ev, nseg, x0, P0, t0, tim, nsamp, gyr, acc, mag, imu, knee_f, knee_dw, cam, params, geometry, out,
                   returns, losses)
    elif backend == "numpy":
        _run_numpy(ev, nseg, x0, P0, t0, tim, nsamp, gyr, acc, mag, imu, knee_f, knee_dw, cam, params, geometry, out,
                   returns, losses)
    else:
        raise ValueError(f"backend must be 'numba' or 'numpy', got {backend!r}")
    if q_lost_reference is not None and offsets_after is None and params.camera_lost_return_offset:
        after = return_offsets(loss_list, row_t, out["x"], params, imu_t, q_lost_reference, nseg)
        if after:
            return run_events(ev, nseg, x0, P0, t0, imu_t, imu, knee_f, knee_dw, cam, params, geometry, backend,
                              n_out, q_lost_reference, offsets_after=after)
    return out


def return_offsets(loss_list, row_t, x_rows, params: FusionParams, imu_t, q_split, nseg) -> dict:
    """``{t_end_s: (nseg, 3) rad}``: per loss the camera comes back from, the split -> fused
    offset (:func:`~legtrack.fusion.lost_camera.loss_offsets`) of a first run over
    ``params.camera_lost_window_s`` ending ``camera_lost_return_delay_s + camera_lost_window_s``
    after the return, when that window lies inside the recording and before the next loss
    (its last camera frame); a loss without one is left out."""
    out = {}
    w, delay = params.camera_lost_window_s, params.camera_lost_return_delay_s
    t_rows = np.asarray(row_t, float)
    t_max = np.nanmax(t_rows) if np.isfinite(t_rows).any() else -np.inf
    for k, (_, _, _, t_end) in enumerate(loss_list):
        if not np.isfinite(t_end):
            continue
        hi = t_end + delay + w
        nxt = loss_list[k + 1][1] if k + 1 < len(loss_list) else np.inf      # next loss's last camera frame
        if hi > t_max or hi > nxt:
            continue
        off = loss_offsets(t_rows, x_rows, hi, w, imu_t, q_split, nseg)
        if np.isfinite(off).any():
            out[float(t_end)] = off
    return out


def _run_numba(ev, nseg, x0, P0, t0, tim, nsamp, gyr, acc, mag, imu, knee_f, knee_dw, cam, params, geometry, out,
               returns=None, losses=None):
    """``returns``: ``{event index: orientation variance per axis (rad^2)}`` widened before those events;
    ``losses``: ``{event index: callable}`` run before those events (the camera-loss inputs)."""
    K = _kernel()
    cam_kind, cam_z, cam_R = cam
    Rcw = np.eye(3) if geometry.q_world_camera is None else \
        np.ascontiguousarray(quat_to_matrix(geometry.q_world_camera).T)
    health = HealthMonitor(params, nseg)
    health.log = out["health"]
    st = LoopState(x=np.ascontiguousarray(x0.copy()), P=np.ascontiguousarray(P0.copy()), t=np.array([float(t0)]),
                   t_last=np.full(nseg, np.nan), nxt=np.zeros(nseg, np.int64), n_rej=np.zeros(1, np.int64),
                   wcnt=health.wcnt, wpos=health.wpos, nis_buf=health.nis_buf,
                   stage=np.full(1, STAGE_AFTER_UPDATE, np.int64), lead=np.zeros(nseg), fail=np.zeros(nseg, np.int64))
    kev = KernelEvents(ev.t, ev.type, ev.idx, ev.row)
    inp = KernelInputs(tim, nsamp, gyr, acc, mag, np.ascontiguousarray(knee_f, float),
                       np.ascontiguousarray(knee_dw, float), np.ascontiguousarray(cam_kind, np.int64),
                       np.ascontiguousarray(cam_z, float), np.ascontiguousarray(cam_R, float))
    mdl = KernelModel(pack_params(params, geometry.gravity_m_s2), np.ascontiguousarray(geometry.field_world_uT, float),
                      np.ascontiguousarray(geometry.segment_frame_sensor_m()[:nseg], float),
                      np.ascontiguousarray(geometry.p_sensor_knee_m, float), Rcw)
    kout = KernelOutputs(out["x"], out["pdiag"], out["d1_y"], out["d1_s"], out["d1_nis"], out["d1_gate"],
                         out["d2_y"], out["d2_s"], out["d2_nis"], out["d3_y"], out["d3_s"], out["d3_nis"], out["d3_ok"])

    # the kernel's own inputs (views): a camera loss rewrites measurement 1's rows in them, and a
    # recovery inside the loss starts from what the filter was fed, as the NumPy path does
    fed = [(gyr[s, :nsamp[s]], acc[s, :nsamp[s]], mag[s, :nsamp[s]]) for s in range(nseg)]

    def sample_for(s, gap):
        return latest_usable_sample(fed[s], st.nxt[s], gap)

    E = ev.t.shape[0]
    returns = returns or {}
    losses = losses or {}
    e = 0
    for stop in sorted(k for k in set(returns) | set(losses) if 0 < k < E) + [E]:
        # the kernel runs to the next return (a run split into events equals one run)
        kev_s = kev if stop == E else KernelEvents(ev.t[:stop], ev.type[:stop], ev.idx[:stop], ev.row[:stop])
        while e < stop:
            r = K._run(kev_s, st, inp, mdl, kout, e)
            if r < 0:
                e = stop
                break
            e = r
            health.recover(st.x, st.P, st.fail, ev.t[e], sample_for, geometry.field_world_uT)
            if st.stage[0] == STAGE_AFTER_PREDICTION:      # redo the event's update
                st.stage[0] = STAGE_AFTER_UPDATE
                continue
            if st.stage[0] == STAGE_GAP_RESET:             # redo the event without the gap test
                st.stage[0] = STAGE_SKIP_GAP_TEST
                continue
            if ev.row[e] >= 0:
                out["x"][ev.row[e]] = st.x
                out["pdiag"][ev.row[e]] = np.diag(st.P)
            e += 1
        if stop in losses:
            losses[stop]()
        if stop in returns:
            widen_orientation(st.x, st.P, nseg, returns[stop])


def _run_numpy(ev, nseg, x0, P0, t0, tim, nsamp, gyr, acc, mag, imu, knee_f, knee_dw, cam, params, geometry, out,
               returns=None, losses=None):
    cam_kind, cam_z, cam_R = cam
    returns = returns or {}
    losses = losses or {}
    f = HybridEKF(params, geometry, nseg=nseg, health=True)
    # a recovery before any usable sample: the segment's first one (as the numba driver)
    first = [latest_usable_sample(imu[s], 0, False) for s in range(nseg)]
    f.start(t0, x0, P0, np.array([a for a, _ in first]), np.array([m for _, m in first]))
    f.health_monitor.log = out["health"]
    nxt = np.zeros(nseg, np.int64)
    with np.errstate(all="ignore"):
        for e in range(ev.t.shape[0]):
            te, typ, i = ev.t[e], ev.type[e], ev.idx[e]
            if e in losses:
                losses[e]()
            for s in range(nseg):   # announce each segment's next sample (as the kernel looks ahead)
                j = nxt[s]
                f.set_next_gyro(s, tim[s, j] if j < nsamp[s] else None, gyr[s, j] if j < nsamp[s] else None)
            if typ < EV_N_IMU:
                f.update_imu(typ, te, gyr[typ, i], acc[typ, i], mag[typ, i])
                nxt[typ] = i + 1
                m = f.y.shape[0]
                out["d1_y"][typ, i, :m] = f.y
                out["d1_s"][typ, i, :m] = np.diag(f.S)
                out["d1_nis"][typ, i] = f.nis
                out["d1_gate"][typ, i] = f.gate_open
            elif typ == EV_KNEE:
                f.update_knee(te, knee_f[i], knee_dw[i])
                out["d2_y"][i], out["d2_s"][i], out["d2_nis"][i] = f.y, f.S, f.nis
            elif typ == EV_CAMERA:
                if e in returns:
                    widen_orientation(f.x, f.P, nseg, returns[e])
                f.update_camera_vectors(int(cam_kind[i]), cam_z[i], cam_R[i], te)
                if cam_kind[i] != 0:
                    m = f.y.shape[0]
                    out["d3_y"][i, :m], out["d3_s"][i, :m, :m] = f.y, f.S
                    out["d3_nis"][i], out["d3_ok"][i] = f.nis, f.gate_open
            else:
                f.advance(te)
            if ev.row[e] >= 0:
                out["x"][ev.row[e]] = f.x
                out["pdiag"][ev.row[e]] = np.diag(f.P)


class KernelFilter:
    """The numba kernel one event at a time, with the interface of the streaming
    :class:`~legtrack.fusion.HybridEKF` (``health=True``) that the live engine uses:
    :meth:`start`, :meth:`set_next_gyro`, :meth:`update_imu`, :meth:`update_knee`,
    :meth:`update_camera_vectors`, :meth:`advance`; ``x (n,)``, ``P (n, n)``, ``t`` (s) and
    ``gate_open`` after each call.

    Each call runs one event through ``_kernel._run`` on the carried
    :data:`~legtrack.fusion.layout.LoopState` (a resumable state: a run split into events
    equals one run), with the filter-health recovery of :func:`_run_numba`; the recovery
    samples are those of :class:`HybridEKF` (the segment's latest sample with a finite
    accelerometer, after a gap the new one, before any the ones given to :meth:`start`).
    """

    def __init__(self, params: FusionParams, geometry: FusionGeometry, nseg: int = 2):
        self.params, self.geometry, self.nseg = params, geometry, int(nseg)
        self._K = _kernel()
        self._chol_every = max(1, int(params.health_chol_every))
        E = self._chol_every
        self._ev = KernelEvents(np.zeros(E), np.zeros(E, np.int64), np.zeros(E, np.int64), np.full(E, -1, np.int64))
        self._tim = np.full((nseg, 1), np.inf)
        self._nsamp = np.zeros(nseg, np.int64)
        self._gyr, self._acc, self._mag = (np.full((nseg, 1, 3), np.nan) for _ in range(3))
        self._knee_f, self._knee_dw = np.zeros((1, 2, 3)), np.zeros((1, 2, 3))
        self._cam_kind, self._cam_z, self._cam_R = np.zeros(1, np.int64), np.zeros((1, 6)), np.zeros((1, 6, 6))
        self._inp = KernelInputs(self._tim, self._nsamp, self._gyr, self._acc, self._mag, self._knee_f,
                                 self._knee_dw, self._cam_kind, self._cam_z, self._cam_R)
        Rcw = np.eye(3) if geometry.q_world_camera is None else \
            np.ascontiguousarray(quat_to_matrix(geometry.q_world_camera).T)
        self._mdl = KernelModel(pack_params(params, geometry.gravity_m_s2),
                                np.ascontiguousarray(geometry.field_world_uT, float),
                                np.ascontiguousarray(geometry.segment_frame_sensor_m()[:nseg], float),
                                np.ascontiguousarray(geometry.p_sensor_knee_m, float), Rcw)
        self.st = None
        self._out = None
        self.health_monitor = None
        self.gate_open = False
        self._n_events = 0

    def start(self, t, x, P, acc=None, mag=None):
        """Start from ``x, P`` at ``t`` (s); ``acc, mag (nseg, 3)`` the recovery's samples
        before the first usable one (NaN if None)."""
        nseg = self.nseg
        x = np.ascontiguousarray(np.array(x, float))
        n = x.shape[0]
        self.health_monitor = h = HealthMonitor(self.params, nseg)
        self.st = LoopState(x=x, P=np.ascontiguousarray(np.array(P, float)), t=np.array([float(t)]),
                            t_last=np.full(nseg, np.nan), nxt=np.zeros(nseg, np.int64), n_rej=np.zeros(1, np.int64),
                            wcnt=h.wcnt, wpos=h.wpos, nis_buf=h.nis_buf, stage=np.full(1, STAGE_AFTER_UPDATE, np.int64),
                            lead=np.zeros(nseg), fail=np.zeros(nseg, np.int64))
        o = _outputs(1, n, nseg, 1, 1, 1)
        self._out = KernelOutputs(o["x"], o["pdiag"], o["d1_y"], o["d1_s"], o["d1_nis"], o["d1_gate"], o["d2_y"],
                                  o["d2_s"], o["d2_nis"], o["d3_y"], o["d3_s"], o["d3_nis"], o["d3_ok"])
        acc0, mag0 = (np.full((nseg, 3), np.nan) if v is None else np.reshape(np.asarray(v, float), (nseg, 3))
                      for v in (acc, mag))
        self._initial = [(acc0[s].copy(), mag0[s].copy()) for s in range(nseg)]
        self._usable = [None] * nseg
        self._current = [None] * nseg
        self._n_events = 0

    @staticmethod
    def warm_up(params: FusionParams, geometry: FusionGeometry) -> None:
        """Load (or compile) the kernel: one event on a throw-away two-segment filter."""
        f = KernelFilter(params, geometry, 2)
        x = np.zeros(20)
        x[6] = x[16] = 1.0
        f.start(0.0, x, 1e-3 * np.eye(20))
        f.advance(0.01)

    @property
    def x(self) -> np.ndarray:
        return self.st.x

    @property
    def P(self) -> np.ndarray:
        return self.st.P

    @property
    def t(self) -> float:
        return float(self.st.t[0])

    def set_next_gyro(self, segment, t_next, gyr_next):
        """Announce a segment's next gyro sample (s, rad/s; None: none known)."""
        if t_next is None:
            self._nsamp[segment] = 0
            self._tim[segment, 0] = np.inf
        else:
            self._nsamp[segment] = 1
            self._tim[segment, 0] = t_next
            self._gyr[segment, 0] = gyr_next

    def _sample_for(self, s, gap):
        if gap and self._current[s] is not None and np.all(np.isfinite(self._current[s][0])):
            return self._current[s]
        return self._usable[s] if self._usable[s] is not None else self._initial[s]

    def _event(self, t, typ, usable=None):
        """One event of type ``typ`` at ``t`` (s); ``usable``: ``(segment, (acc, mag))`` the
        IMU sample that counts as the segment's latest usable one once its update has run."""
        st, K = self.st, self._K
        k = self._n_events % self._chol_every       # the event's place in the Cholesky cycle
        self._ev.t[k], self._ev.type[k] = t, typ
        kev = KernelEvents(self._ev.t[:k + 1], self._ev.type[:k + 1], self._ev.idx[:k + 1], self._ev.row[:k + 1])
        st.nxt[:] = 0
        while True:
            stop = K._run(kev, st, self._inp, self._mdl, self._out, k)
            if usable is not None and st.stage[0] == STAGE_AFTER_UPDATE:
                self._usable[usable[0]] = usable[1]
            if stop < 0:
                break
            self.health_monitor.recover(st.x, st.P, st.fail, t, self._sample_for, self.geometry.field_world_uT)
            if st.stage[0] == STAGE_AFTER_PREDICTION:     # redo the event's update
                st.stage[0] = STAGE_AFTER_UPDATE
            elif st.stage[0] == STAGE_GAP_RESET:          # redo the event without the gap test
                st.stage[0] = STAGE_SKIP_GAP_TEST
            else:
                break
        self._n_events += 1

    def update_imu(self, segment, t, gyr_rad_s, acc_m_s2, mag_uT):
        """Measurement 1 for one IMU sample of ``segment`` (0, 1) at ``t`` (s)."""
        s = int(segment)
        acc, mag = np.asarray(acc_m_s2, float), np.asarray(mag_uT, float)
        self.set_next_gyro(s, t, gyr_rad_s)
        self._acc[s, 0], self._mag[s, 0] = acc, mag
        self._current[s] = (acc, mag)
        self._event(t, s, (s, (acc, mag)) if np.all(np.isfinite(acc)) else None)
        self.gate_open = bool(self._out.d1_gate[s, 0])

    def update_knee(self, t, f_m_s2, dw_rad_s2):
        """Measurement 2 at ``t`` (s): ``f_m_s2, dw_rad_s2 (2, 3)``."""
        self._knee_f[0], self._knee_dw[0] = f_m_s2, dw_rad_s2
        self._event(t, EV_KNEE)

    def update_camera_vectors(self, kind, z, R, t=None):
        """Measurement 3 from prepared vectors (:func:`~legtrack.fusion.ekf.camera_measurements`)."""
        self._cam_kind[0], self._cam_z[0], self._cam_R[0] = kind, z, R
        self._event(self.t if t is None else t, EV_CAMERA)
        self.gate_open = bool(self._out.d3_ok[0])

    def advance(self, t):
        """An event without a measurement at ``t`` (s)."""
        self._event(t, EV_OUTPUT)
