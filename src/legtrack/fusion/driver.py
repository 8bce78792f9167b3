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
from .layout import (EV_CAMERA, EV_KNEE, EV_N_IMU, STAGE_AFTER_PREDICTION, STAGE_AFTER_UPDATE, STAGE_GAP_RESET,
                     STAGE_SKIP_GAP_TEST, KernelEvents, KernelInputs, KernelModel, KernelOutputs, LoopState,
                     pack_params)
from .params import FusionGeometry, FusionParams

__all__ = ["run_events"]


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
               geometry: FusionGeometry, backend, n_out=None) -> dict:
    """Run the events from the state ``x0, P0`` at ``t0`` (s).

    ``imu_t`` per segment sample times, ``imu`` per segment ``(gyr, acc, mag)``; ``knee_f,
    knee_dw (K, 2, 3)`` the knee constraint's inputs; ``cam = (kind, z, R)`` the camera
    vectors; ``n_out`` output rows (default the first segment's samples). Returns a dict:
    ``x``, ``pdiag`` per output row, the raw diagnostic arrays (``d1_*``, ``d2_*``,
    ``d3_*``) and the health log ``health`` (list of ``(t, segment, reasons)``).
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
    if backend == "numba":
        _run_numba(ev, nseg, x0, P0, t0, tim, nsamp, gyr, acc, mag, imu, knee_f, knee_dw, cam, params, geometry, out)
    elif backend == "numpy":
        _run_numpy(ev, nseg, x0, P0, t0, tim, nsamp, gyr, acc, mag, imu, knee_f, knee_dw, cam, params, geometry, out)
    else:
        raise ValueError(f"backend must be 'numba' or 'numpy', got {backend!r}")
    return out


def _run_numba(ev, nseg, x0, P0, t0, tim, nsamp, gyr, acc, mag, imu, knee_f, knee_dw, cam, params, geometry, out):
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

    def sample_for(s, gap):
        return latest_usable_sample(imu[s], st.nxt[s], gap)

    E = ev.t.shape[0]
    e = 0
    while e < E:
        e = K._run(kev, st, inp, mdl, kout, e)
        if e < 0:
            break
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


def _run_numpy(ev, nseg, x0, P0, t0, tim, nsamp, gyr, acc, mag, imu, knee_f, knee_dw, cam, params, geometry, out):
    cam_kind, cam_z, cam_R = cam
    f = HybridEKF(params, geometry, nseg=nseg, health=True)
    # a recovery before any usable sample: the segment's first one (as the numba driver)
    first = [latest_usable_sample(imu[s], 0, False) for s in range(nseg)]
    f.start(t0, x0, P0, np.array([a for a, _ in first]), np.array([m for _, m in first]))
    f.health_monitor.log = out["health"]
    nxt = np.zeros(nseg, np.int64)
    with np.errstate(all="ignore"):
        for e in range(ev.t.shape[0]):
            te, typ, i = ev.t[e], ev.type[e], ev.idx[e]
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
