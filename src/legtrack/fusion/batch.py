"""Batch entry points: :func:`run_fusion` (a whole session) and :func:`orientation_ekf`.

Both build one time-ordered list of events (each IMU sample, the knee constraint at
the thigh sample times, each camera frame), then run it through the numba kernel
(``backend="numba"``, the default) or through the NumPy :class:`HybridEKF`
(``backend="numpy"``, the reference). At equal times the order is thigh, shank, knee,
camera.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import model as M
from .ekf import HybridEKF, camera_measurements, initial_state
from .params import FusionGeometry, FusionParams

__all__ = ["FusionResult", "run_fusion", "orientation_ekf", "MODES", "FLAG_NAMES", "FLAG", "FusionWarning"]

MODES = ("imu", "fusion")
EV_THIGH, EV_SHANK, EV_KNEE, EV_CAMERA, EV_OUTPUT = 0, 1, 2, 3, 4

#: Per output row fault flags (bit i = ``FLAG_NAMES[i]``); docs/model.md, "Faults and filter health".
FLAG_NAMES = ("thigh_rejected", "thigh_acc_rejected", "thigh_mag_rejected",
              "shank_rejected", "shank_acc_rejected", "shank_mag_rejected",
              "thigh_predicted", "shank_predicted", "recording_gap",
              "camera_lost", "camera_frame_rejected", "recovered", "not_started")
FLAG = {name: 1 << i for i, name in enumerate(FLAG_NAMES)}
#: A sample component at or beyond (1 - this) x the stated range is saturated.
SATURATION_RTOL = 1e-6
#: Knee-constraint inputs with an angular acceleration beyond this (rad/s^2) are not used,
#: hip accelerations beyond HIP_ACC_MAX_M_S2 are treated as missing.
KNEE_DW_MAX_RAD_S2 = 1e5
HIP_ACC_MAX_M_S2 = 1e4


class FusionWarning(UserWarning):
    """Sensor faults or filter-health recoveries during :func:`run_fusion`."""


def _kernel():
    os.environ.setdefault("NUMBA_CACHE_DIR", str(Path(__file__).resolve().parents[3] / ".numba_cache"))
    from . import _kernel as K
    return K


@dataclass
class _Events:
    t: np.ndarray
    type: np.ndarray
    idx: np.ndarray
    row: np.ndarray


def _events(times: list, extra: list, t_rows=None) -> _Events:
    """``times``: per IMU segment sample times; ``extra``: list of (type, times).

    ``t_rows`` (sorted): the output times (default the first segment's samples); an event
    at exactly such a time writes that output row (after every event at that time).
    """
    ts, ty, ix = [], [], []
    for s, t in enumerate(times):
        ts.append(t)
        ty.append(np.full(t.shape[0], s, np.int64))
        ix.append(np.arange(t.shape[0], dtype=np.int64))
    for typ, t in extra:
        ts.append(t)
        ty.append(np.full(t.shape[0], typ, np.int64))
        ix.append(np.arange(t.shape[0], dtype=np.int64))
    t = np.concatenate(ts)
    ty = np.concatenate(ty)
    ix = np.concatenate(ix)
    order = np.lexsort((ty, t))
    t, ty, ix = t[order], ty[order], ix[order]
    t0 = times[0] if t_rows is None else np.asarray(t_rows, float)
    j = np.searchsorted(t0, t)
    jc = np.clip(j, 0, max(t0.shape[0] - 1, 0))
    row = np.where(t0[jc] == t, jc, -1).astype(np.int64) if t0.shape[0] else np.full(t.shape[0], -1, np.int64)
    return _Events(np.ascontiguousarray(t, float), ty, ix, row)


def _finite_rows(*arrays) -> np.ndarray:
    """(N,) rows finite in every array (column by column: several times faster than
    ``np.all(np.isfinite(a), axis=1)`` on the narrow arrays used here)."""
    ok = np.ones(arrays[0].shape[0], bool)
    for a in arrays:
        f = np.isfinite(a.reshape(a.shape[0], -1))
        for k in range(f.shape[1]):
            ok &= f[:, k]
    return ok


def _rows_within(a, lim) -> np.ndarray:
    """(N,) rows of ``a`` whose every entry has ``|x| <= lim`` (NaN: no), column by column
    (a reduction along a short axis is several times slower)."""
    b = np.abs(a.reshape(a.shape[0], -1)) <= lim
    ok = b[:, 0].copy()
    for k in range(1, b.shape[1]):
        ok &= b[:, k]
    return ok


def _norm_rows(v) -> np.ndarray:
    """(N,) Euclidean norm of each row of ``v`` (N, 3)."""
    return np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2])


def _recover(x, P, fail, nxt, imu, params, geometry, log, t):
    """Filter-health recovery after an event (both backends): ``fail`` reason bits per
    segment; ``nxt`` each segment's next sample index (its latest sample is ``nxt - 1``).

    A full-covariance Cholesky failure (``H_COV_NOT_PD``) is narrowed down: segments whose
    own block (with its mounting states, when the state has them) fails are
    re-initialised; if none does, the covariances between the segments' groups are zeroed.
    Every action is appended to ``log`` as ``(t, segment, reasons)`` (segment -1 = cross).
    """
    from .ekf import reinitialize_segment
    nseg = fail.shape[0]
    mo = M.mount_offset(x.shape[0])

    def group(s):        # the state indices a segment owns
        idx = np.arange(M.NS * s, M.NS * (s + 1))
        return idx if mo < 0 else np.r_[idx, mo + M.NM * s:mo + M.NM * (s + 1)]

    reset = [s for s in range(nseg) if fail[s] & ~M.H_COV_NOT_PD]
    if any(fail[s] & M.H_COV_NOT_PD for s in range(nseg)) and not reset:
        for s in range(nseg):
            g = group(s)
            try:
                np.linalg.cholesky(P[np.ix_(g, g)] + 1e-9 * np.eye(g.shape[0]))
            except np.linalg.LinAlgError:
                reset.append(s)
        if not reset:
            for s in range(nseg):
                for r in range(nseg):
                    if r != s:
                        P[np.ix_(group(s), group(r))] = 0.0
            log.append((float(t), -1, int(M.H_COV_NOT_PD)))
            return
    for s in reset:
        g, a, m = imu[s]
        # the latest processed sample; after a gap the new sample itself
        j = min(int(nxt[s]) - (0 if fail[s] & M.H_GAP else 1), a.shape[0] - 1)
        ok = np.flatnonzero(np.all(np.isfinite(a[:j + 1]), axis=1)) if j >= 0 else np.zeros(0, np.int64)
        if ok.shape[0] == 0:
            ok = np.flatnonzero(np.all(np.isfinite(a), axis=1))[:1]
        acc = a[ok[-1]] if ok.shape[0] else np.full(3, np.nan)
        mag = m[ok[-1]] if ok.shape[0] else np.full(3, np.nan)
        reinitialize_segment(x, P, s, params, acc, mag, geometry.field_world_uT)
        log.append((float(t), s, int(fail[s])))


def _run_events(ev: _Events, nseg, x0, P0, t0, imu_t, imu, knee_f, knee_dw, cam, params, geometry, backend,
                n_out=None):
    """Run the events; returns x_out, pdiag_out, the raw diagnostic arrays and the
    health log ``health`` (list of ``(t, segment, reasons)``)."""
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
    F = cam_kind.shape[0]
    nk = knee_f.shape[0]
    out = dict(x=np.full((n_out, n), np.nan), pdiag=np.full((n_out, n), np.nan),
               d1_y=np.full((nseg, nmax, 7), np.nan), d1_s=np.full((nseg, nmax, 7), np.nan),
               d1_nis=np.full((nseg, nmax), np.nan), d1_gate=np.zeros((nseg, nmax), bool),
               d2_y=np.full((nk, 3), np.nan), d2_s=np.full((nk, 3, 3), np.nan), d2_nis=np.full(nk, np.nan),
               d3_y=np.full((F, 6), np.nan), d3_s=np.full((F, 6, 6), np.nan), d3_nis=np.full(F, np.nan),
               d3_ok=np.zeros(F, bool), health=[])
    lever = np.ascontiguousarray(geometry.p_sensor_knee_m, float)
    Amat = np.ascontiguousarray(geometry.segment_frame_sensor_m()[:nseg], float)
    if geometry.q_world_camera is not None:
        from ..rotations import quat_to_matrix
        Rcw = np.ascontiguousarray(quat_to_matrix(geometry.q_world_camera).T)
    else:
        Rcw = np.eye(3)
    W = int(params.health_nis_window)
    nis_buf = np.zeros((nseg, W))
    E = ev.t.shape[0]
    if backend == "numba":
        K = _kernel()
        pv = K.pack_params(params, geometry.gravity_m_s2)
        x, P = np.ascontiguousarray(x0.copy()), np.ascontiguousarray(P0.copy())
        kst = np.zeros(3 + 5 * nseg)
        kst[0] = float(t0)
        kst[1:1 + nseg] = np.nan
        fail = np.zeros(nseg, np.int64)
        args = (tim, nsamp, gyr, acc, mag, np.ascontiguousarray(knee_f, float), np.ascontiguousarray(knee_dw, float),
                np.ascontiguousarray(cam_kind, np.int64), np.ascontiguousarray(cam_z, float),
                np.ascontiguousarray(cam_R, float), pv, np.ascontiguousarray(geometry.field_world_uT, float),
                Amat, lever, Rcw, out["x"], out["pdiag"], out["d1_y"], out["d1_s"], out["d1_nis"], out["d1_gate"],
                out["d2_y"], out["d2_s"], out["d2_nis"], out["d3_y"], out["d3_s"], out["d3_nis"], out["d3_ok"])
        e = 0
        while e < E:
            e = K._run(ev.t, ev.type, ev.idx, ev.row, nseg, x, P, e, kst, nis_buf, fail, *args)
            if e < 0:
                break
            n_log = len(out["health"])
            _recover(x, P, fail, kst[1 + nseg:1 + 2 * nseg], imu, params, geometry, out["health"], ev.t[e])
            for _, s, _ in out["health"][n_log:]:
                if s >= 0:                       # the segment's NIS window restarts
                    kst[2 + 2 * nseg + s] = 0
                    kst[2 + 3 * nseg + s] = 0
                    nis_buf[s] = 0.0
            if kst[2 + 4 * nseg] == 1.0:          # found after the prediction: redo the event's update
                kst[2 + 4 * nseg] = 0.0
                continue
            if kst[2 + 4 * nseg] == 3.0:          # gap reset done: redo the event without the gap test
                kst[2 + 4 * nseg] = 2.0
                continue
            if ev.row[e] >= 0:
                out["x"][ev.row[e]] = x
                out["pdiag"][ev.row[e]] = np.diag(P)
            e += 1
        return out
    if backend != "numpy":
        raise ValueError(f"backend must be 'numba' or 'numpy', got {backend!r}")
    f = HybridEKF(params, geometry, nseg=nseg)
    f.x, f.P, f.t = x0.copy(), P0.copy(), float(t0)
    nxt = np.zeros(nseg, np.int64)
    wcnt = np.zeros(nseg, np.int64)
    wpos = np.zeros(nseg, np.int64)
    chol_every = int(params.health_chol_every)

    def recover(fail, te):      # recovery; a re-initialised segment's NIS window restarts
        n_log = len(out["health"])
        _recover(f.x, f.P, fail, nxt, imu, params, geometry, out["health"], te)
        for _, s, _ in out["health"][n_log:]:
            if s >= 0:
                wcnt[s], wpos[s], nis_buf[s] = 0, 0, 0.0

    with np.errstate(all="ignore"):
        for e in range(E):
            te, typ, i = ev.t[e], ev.type[e], ev.idx[e]
            for s in range(nseg):   # announce each segment's next sample (as the kernel looks ahead)
                j = nxt[s]
                f.set_next_gyro(s, tim[s, j] if j < nsamp[s] else None, gyr[s, j] if j < nsamp[s] else None)
            f.predict(te)          # (the updates below then predict over dt = 0)
            fail = M.health_check(f.x, f.P, False)
            if np.any(fail):
                recover(fail, te)
            if typ < 2 and f._t_last[typ] is not None and te - f._t_last[typ] > params.imu_gap_reset_s:
                fail = np.zeros(nseg, np.int64)
                fail[typ] = M.H_GAP
                recover(fail, te)
            if typ < 2:
                nxt[typ] = i + 1
                f.update_imu(typ, te, gyr[typ, i], acc[typ, i], mag[typ, i])
                m = f.y.shape[0]
                out["d1_y"][typ, i, :m] = f.y
                out["d1_s"][typ, i, :m] = np.diag(f.S)
                out["d1_nis"][typ, i] = f.nis
                out["d1_gate"][typ, i] = f.gate_open
                if not np.isnan(f.nis):
                    nis_buf[typ, wpos[typ]] = f.nis / m
                    wpos[typ] = (wpos[typ] + 1) % W
                    wcnt[typ] = min(wcnt[typ] + 1, W)
            elif typ == EV_KNEE:
                f.update_knee(te, knee_f[i], knee_dw[i])
                out["d2_y"][i], out["d2_s"][i], out["d2_nis"][i] = f.y, f.S, f.nis
            elif typ == EV_CAMERA:
                f.predict(te)
                if cam_kind[i] != 0:
                    f.update_camera_vectors(int(cam_kind[i]), cam_z[i], cam_R[i])
                    m = f.y.shape[0]
                    out["d3_y"][i, :m], out["d3_s"][i, :m, :m] = f.y, f.S
                    out["d3_nis"][i], out["d3_ok"][i] = f.nis, f.gate_open
            else:
                f.predict(te)
            fail = M.health_check(f.x, f.P, chol_every > 0 and (e + 1) % chol_every == 0)
            if typ < 2 and wcnt[typ] >= W and not np.any(fail) and np.sum(nis_buf[typ]) / W > params.health_nis_max:
                fail[typ] |= M.H_NIS
            if np.any(fail):
                recover(fail, te)
            if ev.row[e] >= 0:
                out["x"][ev.row[e]] = f.x
                out["pdiag"][ev.row[e]] = np.diag(f.P)
    return out


def orientation_ekf(time_s, gyr_rad_s, acc_m_s2, mag_uT=None, field_world_uT=(20.0, 0.0, 44.0),
                    gravity_m_s2: float = 9.81, params: FusionParams | None = None, *, backend: str = "numba",
                    return_state: bool = False):
    """Single-IMU orientation with the paper's EKF (one ``[w, b, q]`` block, measurement 1).

    Parameters
    ----------
    time_s : (N,) strictly increasing sample times, s (any rate).
    gyr_rad_s, acc_m_s2 : (N, 3) sensor frame.
    mag_uT : (N, 3) or None; NaN rows (or None) = no magnetometer (heading then drifts).
    field_world_uT : (3,) earth field in the world (NED) frame.
    gravity_m_s2 : float
    params : FusionParams (default :meth:`FusionParams.default`); the thigh entries of
        ``gyr_var_rad2_s2`` and ``quat_var`` are used.

    Returns
    -------
    q_world_sensor : (N, 4) Hamilton ``[w, x, y, z]``, NED world, ``w >= 0``; NaN rows where
        the input sample was not finite. With ``return_state``, also ``x (N, 10)`` and the
        diagonal of ``P`` ``(N, 10)``.
    """
    from ..rotations import quat_positive
    params = params if params is not None else FusionParams.default()
    t = np.ascontiguousarray(time_s, float)
    gyr = np.ascontiguousarray(gyr_rad_s, float)
    acc = np.ascontiguousarray(acc_m_s2, float)
    mag = np.full_like(acc, np.nan) if mag_uT is None else np.ascontiguousarray(mag_uT, float)
    N = t.shape[0]
    if gyr.shape != (N, 3) or acc.shape != (N, 3) or mag.shape != (N, 3):
        raise ValueError(f"time_s (N,) and gyr, acc, mag (N, 3) expected; got {t.shape}, {gyr.shape}, "
                         f"{acc.shape}, {mag.shape}")
    if N and np.any(np.diff(t) <= 0):
        raise ValueError("time_s must be strictly increasing")
    ok = _finite_rows(t[:, None], gyr, acc)
    q = np.full((N, 4), np.nan)
    if not np.any(ok):
        return (q, np.full((N, 10), np.nan), np.full((N, 10), np.nan)) if return_state else q
    geo = FusionGeometry(gravity_m_s2=float(gravity_m_s2), field_world_uT=np.asarray(field_world_uT, float))
    idx = np.flatnonzero(ok)
    tt = t[idx]
    ev = _Events(tt.copy(), np.zeros(idx.shape[0], np.int64), np.arange(idx.shape[0], dtype=np.int64),
                 np.arange(idx.shape[0], dtype=np.int64))
    i0 = idx[0]
    x0, P0 = initial_state(params, gyr[i0][None], acc[i0][None], mag[i0][None], geo.field_world_uT)
    cam = (np.zeros(0, np.int64), np.zeros((0, 6)), np.zeros((0, 6, 6)))
    out = _run_events(ev, 1, x0, P0, tt[0], [tt], [(gyr[idx], acc[idx], mag[idx])], np.zeros((0, 2, 3)),
                      np.zeros((0, 2, 3)), cam, params, geo, backend)
    q[idx] = quat_positive(out["x"][:, M.IQ:M.IQ + 4])
    if return_state:
        xs = np.full((N, 10), np.nan)
        pd = np.full((N, 10), np.nan)
        xs[idx], pd[idx] = out["x"], out["pdiag"]
        return q, xs, pd
    return q


@dataclass
class FusionResult:
    """Output of :func:`run_fusion`.

    Attributes
    ----------
    mode : str ``"imu"`` or ``"fusion"``.
    time_s : (N,) thigh IMU sample times, s.
    q_world_thigh, q_world_shank : (N, 4) segment orientations (segment -> world, NED).
    p_world_joints_m : (N, 3, 3) hip, knee, ankle, world, m (NaN without a hip).
    hip_source : ``"camera"``, ``"reference"`` or ``"none"``.
    x : (N, n) the filter state after each thigh sample (n = 20, or 24 with the mounting states: columns 20-23 thigh (t_y, t_z), shank (t_y, t_z), rad); p_diag : (N, n) diag of P.
    diagnostics : dict ``update type -> dict of arrays``; types ``imu_thigh``,
        ``imu_shank`` (time_s, innovation (.,7), S_diag (.,7), nis, gate_open = quaternion
        part used), ``knee`` (time_s, innovation (.,3), S (.,3,3), nis, gate_open) and
        ``camera`` (time_s, kind, innovation (.,6), S (.,6,6), nis, gate_open = accepted);
        with the mounting states ``mount`` (time_s, theta_rad (N, 2, 2) per segment
        (thigh, shank) x (t_y, t_z), sd_rad the same shape; docs/model.md, section 6a).
        ``faults`` (one boolean array per :data:`FLAG_NAMES` entry, per output row) and
        ``health`` (time_s, segment, reasons: one row per filter-health recovery).
    params : FusionParams
    timings_s : dict
    flags : (N,) uint32 per output row, bit ``i`` = :data:`FLAG_NAMES` ``[i]`` (None when
        not computed).
    fault_counts : dict
        Summary counts (rejected samples by cause, gaps, camera losses, recoveries; see
        docs/model.md, "Faults and filter health").
    warnings : list of str
        The same faults in words (also issued as :class:`FusionWarning`).
    """

    mode: str
    time_s: np.ndarray
    q_world_thigh: np.ndarray
    q_world_shank: np.ndarray
    p_world_joints_m: np.ndarray
    hip_source: str
    x: np.ndarray
    p_diag: np.ndarray
    diagnostics: dict
    params: FusionParams
    timings_s: dict = field(default_factory=dict)
    flags: np.ndarray | None = None
    fault_counts: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)

    def write(self, out_dir, mode: str | None = None) -> dict:
        """Write ``joints_<mode>.csv``, ``orientations_<mode>.csv``, ``diagnostics_<mode>.npz``
        and, when flags were computed, ``fusion_flags_<mode>.csv`` (``time_s, flags`` and one
        0/1 column per :data:`FLAG_NAMES` entry, one row per output row). Every file is
        written to a hidden temporary file beside it and renamed into place.

        Returns ``{kind: path}``.
        """
        from ..io.csvio import write_numeric_csv
        from ..io.results import write_joints_csv
        mode = mode or self.mode
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        paths = {"joints": out / f"joints_{mode}.csv", "orientations": out / f"orientations_{mode}.csv",
                 "diagnostics": out / f"diagnostics_{mode}.npz"}
        write_joints_csv(paths["joints"], self.time_s, self.p_world_joints_m)
        cols = ("time_s",) + tuple(f"{s}_q{c}" for s in ("thigh", "shank") for c in "wxyz")
        write_numeric_csv(paths["orientations"], cols,
                          np.column_stack([self.time_s, self.q_world_thigh, self.q_world_shank]))
        flat = {f"{k}/{name}": v for k, d in self.diagnostics.items() for name, v in d.items()}
        flat["meta/hip_source"] = np.array(self.hip_source)
        flat["meta/params"] = np.array(json.dumps(_params_dict(self.params)))
        if self.flags is not None:
            flat["meta/flags"] = np.asarray(self.flags, np.uint32)
            flat["meta/flag_names"] = np.array(FLAG_NAMES)
        flat["meta/fault_counts"] = np.array(json.dumps(self.fault_counts))
        tmp = out / f".{paths['diagnostics'].stem}.{os.getpid()}.tmp.npz"
        try:
            np.savez_compressed(tmp, **flat)
            os.replace(tmp, paths["diagnostics"])
        finally:
            if tmp.exists():
                tmp.unlink()
        if self.flags is not None:
            paths["flags"] = out / f"fusion_flags_{mode}.csv"
            fl = np.asarray(self.flags, np.int64)
            bits = (fl[:, None] >> np.arange(len(FLAG_NAMES))[None, :]) & 1
            write_numeric_csv(paths["flags"], ("time_s", "flags") + FLAG_NAMES,
                              np.column_stack([self.time_s, fl, bits]),
                              int_columns=tuple(range(1, 2 + len(FLAG_NAMES))))
        return paths


def _params_dict(p: FusionParams) -> dict:
    from dataclasses import asdict
    d = asdict(p)
    return {k: (v if not isinstance(v, float) or np.isfinite(v) else str(v)) for k, v in d.items()}


def _knee_inputs(thigh, shank, t):
    """Specific force and angular acceleration of both IMUs at the thigh times ``t``.

    The angular acceleration is the (second-order, non-uniform) central difference of
    the gyro (``np.gradient``); the shank's signals are interpolated linearly to ``t``.
    Returns ``f (N, 2, 3)``, ``dw (N, 2, 3)``, ``valid (N,)``.
    """
    def dgyr(rec):
        if rec.time_s.shape[0] < 2:
            return np.zeros_like(rec.gyr_rad_s)
        return np.gradient(rec.gyr_rad_s, rec.time_s, axis=0)

    f = np.empty((t.shape[0], 2, 3))
    dw = np.empty((t.shape[0], 2, 3))
    own = t is thigh.time_s or (t.shape == thigh.time_s.shape and np.array_equal(t, thigh.time_s))
    f[:, 0] = thigh.acc_m_s2 if own else _interp_cols(thigh.acc_m_s2, thigh.time_s, t)   # np.interp at its nodes: the same
    dw[:, 0] = dgyr(thigh) if own else _interp_cols(dgyr(thigh), thigh.time_s, t)
    f[:, 1] = _interp_cols(shank.acc_m_s2, shank.time_s, t)
    dw[:, 1] = _interp_cols(dgyr(shank), shank.time_s, t)
    valid = (t >= shank.time_s[0]) & (t <= shank.time_s[-1]) & _finite_rows(f, dw)
    with np.errstate(invalid="ignore"):      # absurd inputs (a pathological gyro sample) are unusable
        valid &= _rows_within(dw, KNEE_DW_MAX_RAD_S2)
    return f, dw, valid


def _interp_cols(values, t_src, t_dst):
    """Per-column linear interpolation of ``(N, 3)`` values to ``t_dst``."""
    return np.column_stack([np.interp(t_dst, t_src, values[:, k]) for k in range(values.shape[1])])


def _saturated(v, rng) -> np.ndarray:
    """(N,) a component at or beyond the stated range (``rng`` None: never)."""
    if rng is None or not np.isfinite(rng) or rng <= 0:
        return np.zeros(v.shape[0], bool)
    lim = rng * (1.0 - SATURATION_RTOL)
    with np.errstate(invalid="ignore"):
        a = np.abs(v)
        return (a[:, 0] >= lim) | (a[:, 1] >= lim) | (a[:, 2] >= lim)


def _screen_imu(rec, imu_cfg, geo: FusionGeometry, params: FusionParams) -> dict:
    """Sample screening of one IMU (both backends see the same cleaned data).

    Returns masks (N,): ``time_ok``; ``keep`` (time and gyro usable: the sample enters the
    filter); ``acc_ok`` (accelerometer finite and not saturated: else gyro-only update and
    no knee constraint); ``mag_ok``; and the causes ``nonfinite``, ``gyr_saturated``,
    ``acc_saturated``, ``acc_nonfinite``, ``mag_absent``, ``mag_rejected``.
    """
    t, g, a, m = rec.time_s, rec.gyr_rad_s, rec.acc_m_s2, rec.mag_uT
    N = t.shape[0]
    time_ok = np.isfinite(t)
    if N > 1:       # a non-increasing time (the reader refuses them; arrays may not) is unusable
        run_max = np.maximum.accumulate(np.where(time_ok, t, -np.inf))
        time_ok[1:] &= t[1:] > run_max[:-1]
    gyr_fin = _finite_rows(g)
    acc_fin = _finite_rows(a)
    gyr_sat = gyr_fin & _saturated(g, None if imu_cfg is None else imu_cfg.gyr_range_rad_s)
    acc_sat = acc_fin & _saturated(a, None if imu_cfg is None else imu_cfg.acc_range_m_s2)
    keep = time_ok & gyr_fin & ~gyr_sat
    acc_ok = acc_fin & ~acc_sat
    mag_fin = _finite_rows(m)
    F = np.asarray(geo.field_world_uT, float)
    nF = float(np.linalg.norm(F))
    with np.errstate(invalid="ignore", divide="ignore"):
        nm = _norm_rows(m)
        bad_norm = np.abs(nm - nF) > params.mag_norm_tol * nF
        na = _norm_rows(a)
        dip_ok = acc_ok & (np.abs(na - geo.gravity_m_s2) <= params.mag_dip_acc_tol_m_s2) & \
            (_norm_rows(g) <= params.mag_dip_gyr_tol_rad_s)
        ang = np.degrees(np.arccos(np.clip(np.sum(a * m, axis=1) / (na * nm), -1.0, 1.0)))
        ang0 = np.degrees(np.arccos(np.clip(-F[2] / nF, -1.0, 1.0)))    # up = [0, 0, -1] (NED)
        bad_dip = dip_ok & (np.abs(ang - ang0) > params.mag_dip_tol_deg)
    mag_rej = mag_fin & (bad_norm | bad_dip)
    return dict(time_ok=time_ok, keep=keep, acc_ok=acc_ok, mag_ok=mag_fin & ~mag_rej,
                nonfinite=time_ok & ~gyr_fin, gyr_saturated=time_ok & gyr_sat,
                acc_saturated=keep & acc_sat, acc_nonfinite=keep & ~acc_fin,
                mag_absent=keep & ~mag_fin, mag_rejected=keep & mag_rej)


def _clean_recording(rec, scr):
    """The samples that enter the filter, with rejected accelerometer/magnetometer rows NaN."""
    from dataclasses import replace
    k = scr["keep"]
    if k.all() and scr["acc_ok"].all() and scr["mag_ok"].all():
        return rec          # nothing to remove (the filter's inputs are never written to)
    acc = np.where(scr["acc_ok"][k, None], rec.acc_m_s2[k], np.nan)
    mag = np.where(scr["mag_ok"][k, None], rec.mag_uT[k], np.nan)
    return replace(rec, time_s=rec.time_s[k], gyr_rad_s=rec.gyr_rad_s[k], acc_m_s2=acc, mag_uT=mag)   # (boolean indexing copies)


def _near_gap(t, gap_s) -> np.ndarray:
    """(N,) samples next to an inter-sample interval longer than ``gap_s``."""
    out = np.zeros(t.shape[0], bool)
    if t.shape[0] > 1:
        g = np.diff(t) > gap_s
        out[1:] |= g
        out[:-1] |= g
    return out


def _screen_camera(camera, t_first):
    """Camera frame screening: frames before the filter starts or with a non-finite time are
    unused; a frame whose time does not increase (``out_of_order``, including a repeated time)
    or whose joints repeat the previous kept frame's exactly (``duplicated``: a repeated
    image) is rejected. Returns the kept indices and counts (``skipped`` = frames missing
    from the median frame interval's grid, ``irregular`` = intervals off the median by > 25 %).
    """
    t = np.asarray(camera.time_s, float)
    p = np.asarray(camera.p_camera_joints_m, float)
    F = t.shape[0]
    usable = np.isfinite(t) & (np.where(np.isfinite(t), t, -np.inf) >= t_first)
    tu = np.where(usable, t, -np.inf)
    prev_max = np.concatenate([[-np.inf], np.maximum.accumulate(tu)[:-1]]) if F else tu
    in_order = usable & (tu > prev_max)
    n_ooo = int((usable & ~in_order).sum())
    # A duplicated image repeats the previous in-order frame's joints exactly (a chain of
    # repeats all equal the kept frame, so comparing with the predecessor is enough).
    io = np.flatnonzero(in_order)
    dup = np.zeros(F, bool)
    if io.shape[0] > 1:
        a_, b_ = p[io[1:]].reshape(-1, 9), p[io[:-1]].reshape(-1, 9)
        same = np.all((a_ == b_) | (np.isnan(a_) & np.isnan(b_)), axis=1) & np.any(np.isfinite(a_), axis=1)
        dup[io[1:][same]] = True
    n_dup = int(dup.sum())
    keep = in_order & ~dup
    idx = np.flatnonzero(keep)
    n_skip = n_irr = 0
    if idx.shape[0] > 2:
        dt = np.diff(t[idx])
        med = float(np.median(dt))
        if med > 0:
            n_skip = int(np.sum(np.maximum(np.round(dt / med) - 1, 0)))
            n_irr = int(np.sum(np.abs(dt - med) > 0.25 * med))
    return idx, {"camera_out_of_order": n_ooo, "camera_duplicated": n_dup, "camera_skipped": n_skip,
                 "camera_irregular_intervals": n_irr}


def _slice_camera(camera, idx):
    from dataclasses import replace
    return replace(camera, time_s=np.asarray(camera.time_s, float)[idx],
                   p_camera_joints_m=np.asarray(camera.p_camera_joints_m, float)[idx],
                   p_camera_markers_m=np.asarray(camera.p_camera_markers_m, float)[idx],
                   cov_camera_joints_m2=np.asarray(camera.cov_camera_joints_m2, float)[idx],
                   uv_px=np.asarray(camera.uv_px, float)[idx],
                   cov_depth_m2=None if getattr(camera, "cov_depth_m2", None) is None
                   else np.asarray(camera.cov_depth_m2, float)[idx])


def _gaps(t, gap_s):
    """Number and total length (s) of inter-sample intervals longer than ``gap_s``."""
    if t.shape[0] < 2:
        return 0, 0.0
    d = np.diff(t)
    g = d > gap_s
    return int(g.sum()), float(d[g].sum())


def _since_last(t_events, t_rows):
    """For each row time: time since the latest event at or before it (inf if none)."""
    if t_events.shape[0] == 0:
        return np.full(t_rows.shape[0], np.inf)
    j = np.searchsorted(t_events, t_rows, side="right") - 1
    out = np.full(t_rows.shape[0], np.inf)
    ok = j >= 0
    out[ok] = t_rows[ok] - t_events[j[ok]]
    return out


def _any_in_interval(t_events, t_rows) -> np.ndarray:
    """(N,) an event in ``(t_rows[i-1], t_rows[i]]`` (the first row: ``(-inf, t_rows[0]]``)."""
    out = np.zeros(t_rows.shape[0], bool)
    if t_events.shape[0] == 0 or t_rows.shape[0] == 0:
        return out
    j = np.searchsorted(t_rows, t_events, side="left")
    j = j[j < t_rows.shape[0]]
    out[j] = True
    return out


def run_fusion(session, camera=None, mode: str = "fusion", params: FusionParams | None = None, *,
               backend: str = "numba", hip: str = "auto", geometry: FusionGeometry | None = None) -> FusionResult:
    """Track a session with the hybrid EKF.

    Parameters
    ----------
    session : legtrack.io.Session
    camera : legtrack.types.CameraJoints or None
        Camera joints (camera frame) with covariances; required for ``mode="fusion"``.
    mode : ``"imu"`` (measurements 1 and 2) or ``"fusion"`` (1, 2 and 3).
    params : FusionParams, default :meth:`FusionParams.default`.
    backend : ``"numba"`` (fast kernel) or ``"numpy"`` (the reference :class:`HybridEKF`).
    hip : ``"auto"``: fusion takes the hip from the camera (all three markers combined
        with the fused orientations, docs/model.md); imu mode from the reference when the
        session has one (the paper's IMU-only mode does this), else from the camera, else
        none. ``"reference"`` / ``"camera"`` force a source.
    geometry : FusionGeometry, optional
        Overrides :meth:`FusionGeometry.from_session` (e.g. a camera pose known
        elsewhere for a session written without its ``[camera]`` section).

    Faults (docs/model.md, "Faults and filter health"): samples with a non-finite or
    saturated gyro are rejected (the filter predicts through them), a non-finite or
    saturated accelerometer leaves the gyro update only, a magnetometer sample off the
    world field's norm or dip is dropped, camera frames out of order or repeated are
    rejected; the filter's health is checked after every event and a failing segment is
    re-initialised. Everything is flagged per output row (``flags``), counted
    (``fault_counts``) and summarised in ``warnings`` (also issued as :class:`FusionWarning`).

    Returns
    -------
    FusionResult (joints at the thigh IMU sample times: one row per thigh sample with a
    finite time, predicted where the sample was rejected; NaN only before the filter starts
    or where the time is not finite).
    """
    import time as _time
    import warnings as _warnings
    from ..kinematics.chain import hip_camera_frames, hip_from_camera, hip_from_reference, joint_positions, q_world_segment_from_sensor
    from ..rotations import quat_positive
    from ..errors import UsageError
    if mode not in MODES:
        raise UsageError(f"fusion mode must be one of {', '.join(MODES)}, got {mode!r}")
    params = (params if params is not None else FusionParams.default()).for_mode(mode)
    geo = geometry if geometry is not None else FusionGeometry.from_session(session)
    if mode == "fusion" and camera is None:
        raise UsageError("mode 'fusion' needs camera joints (CameraJoints)")
    if mode == "fusion" and geo.q_world_camera is None:
        raise UsageError(f"session {session.root}: mode 'fusion' needs the [camera] section (q_world_camera)")
    tic = _time.perf_counter()
    th, sh = session.imu["thigh"], session.imu["shank"]
    imu_cfgs = getattr(session.config, "imus", {}) or {}
    scr = [_screen_imu(rec, imu_cfgs.get(name), geo, params) for name, rec in (("thigh", th), ("shank", sh))]
    recs = [_clean_recording(rec, sc) for rec, sc in zip((th, sh), scr)]
    th_ok, sh_ok = recs
    for name, rec in (("thigh", th_ok), ("shank", sh_ok)):
        if rec.time_s.shape[0] < 2:
            raise UsageError(f"session {session.root}: the {name} IMU has fewer than 2 usable samples")
        if not np.any(np.all(np.isfinite(rec.acc_m_s2), axis=1)):
            raise UsageError(f"session {session.root}: the {name} IMU has no usable accelerometer sample")
    t_out = th.time_s
    N = t_out.shape[0]
    t_first = min(th_ok.time_s[0], sh_ok.time_s[0])
    # Output rows: every thigh sample with a usable time from the filter's start on.
    out_rows = scr[0]["time_ok"] & (np.where(np.isfinite(t_out), t_out, -np.inf) >= t_first)
    rows_idx = np.flatnonzero(out_rows)
    t_rows = t_out[rows_idx]
    # Knee constraint: both accelerometers usable and no gap next to the samples used.
    kf, kdw, kvalid = _knee_inputs(*(_knee_masked(r, params.imu_gap_s) for r in recs), th_ok.time_s)
    extra = [(EV_KNEE, th_ok.time_s[kvalid])]
    knee_f, knee_dw = kf[kvalid], kdw[kvalid]
    cam_kind, cam_z, cam_R = np.zeros(0, np.int64), np.zeros((0, 6)), np.zeros((0, 6, 6))
    cam_counts = {}
    if mode == "fusion":
        cidx, cam_counts = _screen_camera(camera, t_first)
        camera = _slice_camera(camera, cidx)
        t_cam = np.asarray(camera.time_s, float)
        cam_kind, cam_z, cam_R = camera_measurements(camera.p_camera_joints_m, camera.cov_camera_joints_m2, params,
                                                     getattr(camera, "cov_depth_m2", None))
        extra.append((EV_CAMERA, t_cam))
    rejected_th = rows_idx[~scr[0]["keep"][rows_idx]]
    extra.append((EV_OUTPUT, t_out[rejected_th]))
    ev = _events([th_ok.time_s, sh_ok.time_s], extra, t_rows)
    acc0 = [r.acc_m_s2[np.flatnonzero(np.all(np.isfinite(r.acc_m_s2), axis=1))[0]] for r in recs]
    x0, P0 = initial_state(params, np.array([th_ok.gyr_rad_s[0], sh_ok.gyr_rad_s[0]]), np.array(acc0),
                           np.array([th_ok.mag_uT[0], sh_ok.mag_uT[0]]), geo.field_world_uT)
    imu = [(r.gyr_rad_s, r.acc_m_s2, r.mag_uT) for r in (th_ok, sh_ok)]
    out = _run_events(ev, 2, x0, P0, t_first, [th_ok.time_s, sh_ok.time_s], imu, knee_f, knee_dw,
                      (cam_kind, cam_z, cam_R), params, geo, backend, n_out=t_rows.shape[0])
    toc = _time.perf_counter()
    valid_th = np.zeros(N, bool)
    valid_th[rows_idx] = _finite_rows(out["x"])
    n_state = x0.shape[0]
    if rows_idx.shape[0] == N:        # every thigh sample is an output row (the usual case)
        x, pd = out["x"], out["pdiag"]
    else:
        x = np.full((N, n_state), np.nan)
        pd = np.full((N, n_state), np.nan)
        x[rows_idx], pd[rows_idx] = out["x"], out["pdiag"]
    xv = x if valid_th.all() else x[valid_th]
    q_th = np.full((N, 4), np.nan)
    q_sh = np.full((N, 4), np.nan)
    mo = M.mount_offset(n_state)
    q_s0s = [None, None]
    if mo >= 0:          # the mounting states' correction of the written mounting
        q_s0s = [M.q_segment0_segment(xv[:, mo + M.NM * s:mo + M.NM * (s + 1)]) for s in range(2)]
    q_th[valid_th] = quat_positive(_q_world_segment(xv[:, M.IQ:M.IQ + 4], geo.q_segment_sensor[0], q_s0s[0]))
    q_sh[valid_th] = quat_positive(_q_world_segment(xv[:, M.NS + M.IQ:M.NS + M.IQ + 4], geo.q_segment_sensor[1],
                                                    q_s0s[1]))
    # Hip.
    cfg = session.config
    source = "none"
    if hip == "auto":
        if mode == "fusion":
            hip = "camera"
        elif session.reference is not None and cfg.reference is not None:
            hip = "reference"
        elif camera is not None and geo.q_world_camera is not None:
            hip = "camera"
        else:
            hip = "none"
    if hip == "reference":
        if session.reference is None or cfg.reference is None:
            raise UsageError(f"session {session.root}: hip from the reference, but the session has no reference")
        p_hip = hip_from_reference(session.reference, cfg.reference, t_out)
        source = "reference"
    elif hip == "camera":
        if camera is None or geo.q_world_camera is None:
            raise UsageError("the hip from the camera needs camera joints and q_world_camera")
        ok = valid_th
        if params.hip_mode == "interpolated":
            p_hip = hip_from_camera(camera, geo.q_world_camera, geo.p_world_camera_m, t_out,
                                    q_world_thigh=q_th[ok], q_world_shank=q_sh[ok], time_q_s=t_out[ok],
                                    lengths_m=geo.length_m)
        else:
            from .hip import hip_acceleration_world, smooth_hip
            if params.hip_chain_var_m2 is None:
                t_f, p_f, c_f = hip_camera_frames(camera, geo.q_world_camera, geo.p_world_camera_m)
            else:
                t_f, p_f, c_f = hip_camera_frames(camera, geo.q_world_camera, geo.p_world_camera_m, q_th[ok],
                                                  q_sh[ok], t_out[ok], geo.length_m,
                                                  orientation_var_m2=params.hip_chain_var_m2)
            if mo >= 0:      # the hip in the sensor frame: knee minus the (corrected) thigh vector
                A0 = geo.segment_frame_sensor_m()[0]
                r_hip = geo.p_sensor_knee_m[0] - M.mount_directions(xv[:, mo:mo + M.NM]) @ A0.T
            else:
                r_hip = geo.p_sensor_knee_m[0] - geo.segment_axis_sensor_m()[0]
            t_ok = t_out[ok]
            dgyr_th = np.gradient(th_ok.gyr_rad_s, th_ok.time_s, axis=0)
            if t_ok.shape == th_ok.time_s.shape and np.array_equal(t_ok, th_ok.time_s) and \
                    _finite_rows(th_ok.acc_m_s2).all():
                f_th, dw_th = th_ok.acc_m_s2, dgyr_th        # already at the output times (interp is exact there)
            else:
                f_th = _interp_finite(th_ok.acc_m_s2, th_ok.time_s, t_ok)
                dw_th = _interp_cols(dgyr_th, th_ok.time_s, t_ok)
            a_hip = hip_acceleration_world(xv[:, M.IQ:M.IQ + 4], xv[:, M.IW:M.IW + 3], dw_th, f_th, r_hip,
                                           geo.gravity_m_s2)
            with np.errstate(invalid="ignore"):
                a_hip[~_rows_within(a_hip, HIP_ACC_MAX_M_S2)] = np.nan   # -> zero input
            p_hip = np.full((N, 3), np.nan)
            p_hip[ok] = smooth_hip(t_ok, a_hip, t_f, p_f, c_f, params.hip_acc_psd_m2_s3, params.hip_var_floor_m2,
                                   nis_gate=params.hip_nis_gate, max_rejects=params.camera_max_rejects)
        source = "camera"
    elif hip == "none":
        p_hip = np.full((N, 3), np.nan)
    else:
        raise UsageError(f"hip must be 'auto', 'camera', 'reference' or 'none', got {hip!r}")
    joints = joint_positions(p_hip, np.nan_to_num(q_th, nan=1.0), np.nan_to_num(q_sh, nan=1.0), geo.length_m[0],
                             geo.length_m[1])
    joints[~valid_th] = np.nan
    if mode == "fusion" and params.joint_refine_var_m2 is not None:
        from ..kinematics.chain import refine_joints_with_camera
        joints[valid_th] = refine_joints_with_camera(t_out[valid_th], joints[valid_th], camera, geo.q_world_camera,
                                                     geo.p_world_camera_m, params.joint_refine_var_m2,
                                                     0.0, joints=params.joint_refine_joints)
    diag = {}
    for s, name in enumerate(("imu_thigh", "imu_shank")):
        rec = recs[s]
        n_s = rec.time_s.shape[0]
        diag[name] = {"time_s": rec.time_s.copy(), "innovation": out["d1_y"][s, :n_s],
                      "S_diag": out["d1_s"][s, :n_s], "nis": out["d1_nis"][s, :n_s],
                      "gate_open": out["d1_gate"][s, :n_s]}
    diag["knee"] = {"time_s": th_ok.time_s[kvalid], "innovation": out["d2_y"], "S": out["d2_s"],
                    "nis": out["d2_nis"], "gate_open": np.isfinite(out["d2_nis"])}
    if mode == "fusion":
        diag["camera"] = {"time_s": t_cam, "kind": cam_kind, "innovation": out["d3_y"], "S": out["d3_s"],
                          "nis": out["d3_nis"], "gate_open": out["d3_ok"]}
    if mo >= 0:          # the mounting states: the correction learnt for each segment (rad)
        diag["mount"] = {"time_s": t_out.copy(), "theta_rad": x[:, mo:mo + 2 * M.NM].reshape(N, 2, M.NM),
                         "sd_rad": np.sqrt(np.maximum(pd[:, mo:mo + 2 * M.NM], 0.0)).reshape(N, 2, M.NM)}
    health = out["health"]
    diag["health"] = {"time_s": np.array([h[0] for h in health], float),
                      "segment": np.array([h[1] for h in health], np.int64),
                      "reasons": np.array([h[2] for h in health], np.int64)}
    # Flags and counts.
    flags, counts = _fault_summary(mode, t_out, rows_idx, valid_th, (th, sh), scr, recs, params, health,
                                   diag.get("camera"), cam_counts)
    diag["faults"] = {name: (flags & FLAG[name]) != 0 for name in FLAG_NAMES}
    msgs = _fault_messages(mode, counts)
    for msg in msgs:
        _warnings.warn(msg, FusionWarning, stacklevel=2)
    return FusionResult(mode=mode, time_s=t_out.copy(), q_world_thigh=q_th, q_world_shank=q_sh,
                        p_world_joints_m=joints, hip_source=source, x=x, p_diag=pd, diagnostics=diag,
                        params=params, timings_s={"filter_s": toc - tic}, flags=flags, fault_counts=counts,
                        warnings=msgs)


def _q_world_segment(q_world_sensor, q_segment_sensor, q_segment0_segment=None):
    """``q_world_sensor * conj(q_segment_sensor) [* q_segment0_segment]`` per row."""
    from ..kinematics.chain import q_world_segment_from_sensor
    from ..rotations import quat_mul
    q = q_world_segment_from_sensor(q_world_sensor, q_segment_sensor)
    return q if q_segment0_segment is None else quat_mul(q, q_segment0_segment)


def _knee_masked(rec, gap_s):
    """A copy of ``rec`` whose samples unusable for the knee constraint (accelerometer
    rejected, or next to a gap: the gyro's central difference and the interpolation would
    span it) are NaN, so that the interpolated knee inputs there are NaN (invalid)."""
    from dataclasses import replace
    bad = ~_finite_rows(rec.acc_m_s2) | _near_gap(rec.time_s, gap_s)
    if not np.any(bad):
        return rec
    acc = rec.acc_m_s2.copy()
    acc[bad] = np.nan
    return replace(rec, acc_m_s2=acc)


def _interp_finite(values, t_src, t_dst):
    """Per-column interpolation over the finite rows only (rejected samples bridged)."""
    ok = _finite_rows(values)
    if not np.any(ok):
        return np.zeros((t_dst.shape[0], values.shape[1]))
    return _interp_cols(values[ok], t_src[ok], t_dst)


def _fault_summary(mode, t_out, rows_idx, valid_th, raw, scr, recs, params, health, cam_diag, cam_counts):
    """Per output row flags (uint32) and the ``fault_counts`` dict."""
    N = t_out.shape[0]
    flags = np.zeros(N, np.uint32)
    t_rows = t_out[rows_idx]
    counts: dict = {"output_rows": int(N), "output_nan_rows": int(N - valid_th.sum())}
    for s, name in enumerate(("thigh", "shank")):
        sc, t_raw = scr[s], raw[s].time_s
        for k in ("nonfinite", "gyr_saturated", "acc_saturated", "acc_nonfinite", "mag_absent", "mag_rejected"):
            counts[f"{name}_{k}"] = int(sc[k].sum())
        counts[f"{name}_samples"] = int(t_raw.shape[0])
        counts[f"{name}_time_rejected"] = int((~sc["time_ok"]).sum())
        counts[f"{name}_gaps"], counts[f"{name}_gap_s"] = _gaps(recs[s].time_s, params.imu_gap_s)
        rej = sc["time_ok"] & ~sc["keep"]
        acc_rej = sc["keep"] & ~sc["acc_ok"]
        mag_rej = sc["mag_rejected"]
        for suffix, mask in (("rejected", rej), ("acc_rejected", acc_rej), ("mag_rejected", mag_rej)):
            if s == 0:
                hit = mask[rows_idx]
            else:
                hit = _any_in_interval(t_raw[mask & sc["time_ok"]], t_rows)
            flags[rows_idx[hit]] |= FLAG[f"{name}_{suffix}"]
        pred = _since_last(recs[s].time_s, t_rows) > params.imu_gap_s
        flags[rows_idx[pred]] |= FLAG[f"{name}_predicted"]
    if t_rows.shape[0] > 1:
        gap = np.zeros(t_rows.shape[0], bool)
        gap[1:] = np.diff(t_rows) > params.imu_gap_s
        flags[rows_idx[gap]] |= FLAG["recording_gap"]
        counts["recording_gaps"] = int(gap.sum())
    else:
        counts["recording_gaps"] = 0
    if mode == "fusion" and cam_diag is not None:
        tc, ok, kind = cam_diag["time_s"], cam_diag["gate_open"], cam_diag["kind"]
        lost = _since_last(np.sort(np.concatenate([t_rows[:1], tc[ok]])), t_rows) > params.camera_lost_s
        flags[rows_idx[lost]] |= FLAG["camera_lost"]
        flags[rows_idx[_any_in_interval(tc[(kind > 0) & ~ok], t_rows)]] |= FLAG["camera_frame_rejected"]
        counts.update(cam_counts)
        counts["camera_frames"] = int(tc.shape[0])
        counts["camera_empty"] = int((kind == 0).sum())
        counts["camera_gated"] = int(((kind > 0) & ~ok).sum())
        edges = np.diff(lost.astype(np.int8))
        counts["camera_lost_intervals"] = int((edges == 1).sum() + (1 if lost.shape[0] and lost[0] else 0))
        if t_rows.shape[0] > 1:
            dt = np.diff(t_rows)
            counts["camera_lost_s"] = float(np.sum(dt[lost[1:]]))
        else:
            counts["camera_lost_s"] = 0.0
    if health:
        ht = np.array([h[0] for h in health], float)
        flags[rows_idx[_any_in_interval(ht, t_rows)]] |= FLAG["recovered"]
    counts["health_recoveries"] = int(sum(1 for h in health if h[1] >= 0 and h[2] != M.H_GAP))
    counts["health_cross_repairs"] = int(sum(1 for h in health if h[1] < 0))
    for bit, name in M.HEALTH_REASONS.items():
        counts[f"health_{name}"] = int(sum(1 for h in health if h[2] & bit))
    not_started = np.ones(N, bool)
    not_started[rows_idx] = False
    flags[not_started & scr[0]["time_ok"]] |= FLAG["not_started"]
    return flags, counts


def _fault_messages(mode, c) -> list:
    """The fault counts in words (only what happened)."""
    msgs = []
    for seg in ("thigh", "shank"):
        parts = []
        for key, text in (("nonfinite", "non-finite"), ("gyr_saturated", "gyro saturated"),
                          ("time_rejected", "unusable time")):
            if c.get(f"{seg}_{key}", 0):
                parts.append(f"{c[f'{seg}_{key}']} {text}")
        if parts:
            msgs.append(f"fusion ({mode}): {seg} IMU: samples rejected ({', '.join(parts)}); predicted through")
        parts = []
        for key, text in (("acc_saturated", "saturated"), ("acc_nonfinite", "non-finite")):
            if c.get(f"{seg}_{key}", 0):
                parts.append(f"{c[f'{seg}_{key}']} {text}")
        if parts:
            msgs.append(f"fusion ({mode}): {seg} IMU: accelerometer samples rejected ({', '.join(parts)}); "
                        f"gyro-only updates there")
        if c.get(f"{seg}_mag_rejected", 0):
            msgs.append(f"fusion ({mode}): {seg} IMU: {c[f'{seg}_mag_rejected']} magnetometer samples rejected "
                        f"(norm or dip off the world field: a local disturbance)")
        if c.get(f"{seg}_gaps", 0):
            msgs.append(f"fusion ({mode}): {seg} IMU: {c[f'{seg}_gaps']} gap(s) in the samples, "
                        f"{c[f'{seg}_gap_s']:.2f} s in total, bridged by prediction")
    if c.get("health_gap_reset", 0):
        msgs.append(f"fusion ({mode}): {c['health_gap_reset']} segment re-initialisation(s) after IMU gaps "
                    f"longer than the reset threshold")
    if c.get("camera_lost_intervals", 0):
        msgs.append(f"fusion ({mode}): camera lost {c['camera_lost_intervals']} time(s), "
                    f"{c['camera_lost_s']:.2f} s in total (no accepted frame)")
    if c.get("camera_out_of_order", 0) or c.get("camera_duplicated", 0):
        msgs.append(f"fusion ({mode}): camera frames rejected: {c.get('camera_out_of_order', 0)} out of order, "
                    f"{c.get('camera_duplicated', 0)} repeated")
    if c.get("health_recoveries", 0) or c.get("health_cross_repairs", 0):
        why = ", ".join(f"{k[7:]} {v}" for k, v in c.items()
                        if k.startswith("health_") and k not in ("health_recoveries", "health_cross_repairs",
                                                                 "health_gap_reset") and v)
        msgs.append(f"fusion ({mode}): filter health: {c['health_recoveries']} segment re-initialisation(s), "
                    f"{c['health_cross_repairs']} covariance repair(s) ({why})")
    return msgs
