"""Input screening of the batch filter: which IMU samples and camera frames enter it.

Both backends see the same cleaned data. IMU samples with an unusable time, a non-finite
or saturated gyro are dropped (the filter predicts through them); a non-finite or
saturated accelerometer leaves the gyro update only; a magnetometer sample off the world
field's norm or dip is dropped. Camera frames before the filter starts, out of order or
repeated are rejected. The knee constraint's inputs (measurement 2) are built here from
the screened samples. docs/model.md, "Faults and filter health".
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..imu.split import split_orientation
from ..rotations import quat_conj, quat_rotate
from .memo import ByIdentity, reuse
from .params import FusionGeometry, FusionParams

__all__ = ["measurement1_inputs", "finite_rows", "rows_within", "norm_rows", "interp_cols", "interp_finite", "saturated", "screen_imu",
           "clean_recording", "near_gap", "knee_masked", "knee_inputs", "screen_camera", "slice_camera",
           "SATURATION_RTOL", "KNEE_DW_MAX_RAD_S2"]

#: A sample component at or beyond (1 - this) x the stated range is saturated.
SATURATION_RTOL = 1e-6
#: Knee-constraint inputs with an angular acceleration beyond this (rad/s^2) are not used.
KNEE_DW_MAX_RAD_S2 = 1e5


def finite_rows(*arrays) -> np.ndarray:
    """(N,) rows finite in every array (column by column: several times faster than
    ``np.all(np.isfinite(a), axis=1)`` on the narrow arrays used here)."""
    ok = np.ones(arrays[0].shape[0], bool)
    for a in arrays:
        f = np.isfinite(a.reshape(a.shape[0], -1))
        for k in range(f.shape[1]):
            ok &= f[:, k]
    return ok


def rows_within(a, lim) -> np.ndarray:
    """(N,) rows of ``a`` whose every entry has ``|x| <= lim`` (NaN: no), column by column
    (a reduction along a short axis is several times slower)."""
    b = np.abs(a.reshape(a.shape[0], -1)) <= lim
    ok = b[:, 0].copy()
    for k in range(1, b.shape[1]):
        ok &= b[:, k]
    return ok


def norm_rows(v) -> np.ndarray:
    """(N,) Euclidean norm of each row of ``v`` (N, 3)."""
    return np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2])


def interp_cols(values, t_src, t_dst):
    """Per-column linear interpolation of ``(N, 3)`` values to ``t_dst``."""
    return np.column_stack([np.interp(t_dst, t_src, values[:, k]) for k in range(values.shape[1])])


def interp_finite(values, t_src, t_dst):
    """Per-column interpolation over the finite rows only (rejected samples bridged)."""
    ok = finite_rows(values)
    if not np.any(ok):
        return np.zeros((t_dst.shape[0], values.shape[1]))
    return interp_cols(values[ok], t_src[ok], t_dst)


def saturated(v, rng) -> np.ndarray:
    """(N,) a component at or beyond the stated range (``rng`` None: never)."""
    if rng is None or not np.isfinite(rng) or rng <= 0:
        return np.zeros(v.shape[0], bool)
    lim = rng * (1.0 - SATURATION_RTOL)
    with np.errstate(invalid="ignore"):
        a = np.abs(v)
        return (a[:, 0] >= lim) | (a[:, 1] >= lim) | (a[:, 2] >= lim)


def screen_imu(rec, imu_cfg, geo: FusionGeometry, params: FusionParams) -> dict:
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
    gyr_fin = finite_rows(g)
    acc_fin = finite_rows(a)
    gyr_sat = gyr_fin & saturated(g, None if imu_cfg is None else imu_cfg.gyr_range_rad_s)
    acc_sat = acc_fin & saturated(a, None if imu_cfg is None else imu_cfg.acc_range_m_s2)
    keep = time_ok & gyr_fin & ~gyr_sat
    acc_ok = acc_fin & ~acc_sat
    mag_fin = finite_rows(m)
    F = np.asarray(geo.field_world_uT, float)
    nF = float(np.linalg.norm(F))
    with np.errstate(invalid="ignore", divide="ignore"):
        nm = norm_rows(m)
        bad_norm = np.abs(nm - nF) > params.mag_norm_tol * nF
        na = norm_rows(a)
        dip_ok = acc_ok & (np.abs(na - geo.gravity_m_s2) <= params.mag_dip_acc_tol_m_s2) & \
            (norm_rows(g) <= params.mag_dip_gyr_tol_rad_s)
        ang = np.degrees(np.arccos(np.clip(np.sum(a * m, axis=1) / (na * nm), -1.0, 1.0)))
        ang0 = np.degrees(np.arccos(np.clip(-F[2] / nF, -1.0, 1.0)))    # up = [0, 0, -1] (NED)
        bad_dip = dip_ok & (np.abs(ang - ang0) > params.mag_dip_tol_deg)
    mag_rej = mag_fin & (bad_norm | bad_dip)
    return dict(time_ok=time_ok, keep=keep, acc_ok=acc_ok, mag_ok=mag_fin & ~mag_rej,
                nonfinite=time_ok & ~gyr_fin, gyr_saturated=time_ok & gyr_sat,
                acc_saturated=keep & acc_sat, acc_nonfinite=keep & ~acc_fin,
                mag_absent=keep & ~mag_fin, mag_rejected=keep & mag_rej)


def clean_recording(rec, scr):
    """The samples that enter the filter, with rejected accelerometer/magnetometer rows NaN."""
    k = scr["keep"]
    if k.all() and scr["acc_ok"].all() and scr["mag_ok"].all():
        return rec          # nothing to remove (the filter's inputs are never written to)
    acc = np.where(scr["acc_ok"][k, None], rec.acc_m_s2[k], np.nan)
    mag = np.where(scr["mag_ok"][k, None], rec.mag_uT[k], np.nan)
    return replace(rec, time_s=rec.time_s[k], gyr_rad_s=rec.gyr_rad_s[k], acc_m_s2=acc, mag_uT=mag)   # (boolean indexing copies)


def near_gap(t, gap_s) -> np.ndarray:
    """(N,) samples next to an inter-sample interval longer than ``gap_s``."""
    out = np.zeros(t.shape[0], bool)
    if t.shape[0] > 1:
        g = np.diff(t) > gap_s
        out[1:] |= g
        out[:-1] |= g
    return out


def knee_masked(rec, gap_s):
    """A copy of ``rec`` whose samples unusable for the knee constraint (accelerometer
    rejected, or next to a gap: the gyro's central difference and the interpolation would
    span it) are NaN, so that the interpolated knee inputs there are NaN (invalid)."""
    bad = ~finite_rows(rec.acc_m_s2) | near_gap(rec.time_s, gap_s)
    if not np.any(bad):
        return rec
    acc = rec.acc_m_s2.copy()
    acc[bad] = np.nan
    return replace(rec, acc_m_s2=acc)


def knee_inputs(thigh, shank, t):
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
    f[:, 0] = thigh.acc_m_s2 if own else interp_cols(thigh.acc_m_s2, thigh.time_s, t)   # np.interp at its nodes: the same
    dw[:, 0] = dgyr(thigh) if own else interp_cols(dgyr(thigh), thigh.time_s, t)
    f[:, 1] = interp_cols(shank.acc_m_s2, shank.time_s, t)
    dw[:, 1] = interp_cols(dgyr(shank), shank.time_s, t)
    valid = (t >= shank.time_s[0]) & (t <= shank.time_s[-1]) & finite_rows(f, dw)
    with np.errstate(invalid="ignore"):      # absurd inputs (a pathological gyro sample) are unusable
        valid &= rows_within(dw, KNEE_DW_MAX_RAD_S2)
    return f, dw, valid


def screen_camera(camera, t_first):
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


def slice_camera(camera, idx):
    """The frames ``idx`` of a :class:`~legtrack.types.CameraJoints` (every per-frame array)."""
    return replace(camera, time_s=np.asarray(camera.time_s, float)[idx],
                   p_camera_joints_m=np.asarray(camera.p_camera_joints_m, float)[idx],
                   p_camera_markers_m=np.asarray(camera.p_camera_markers_m, float)[idx],
                   cov_camera_joints_m2=np.asarray(camera.cov_camera_joints_m2, float)[idx],
                   uv_px=np.asarray(camera.uv_px, float)[idx],
                   cov_depth_m2=None if camera.cov_depth_m2 is None
                   else np.asarray(camera.cov_depth_m2, float)[idx])


def measurement1_inputs(recs, params: FusionParams, geo: FusionGeometry):
    """What the kernel's measurement 1 is given per IMU, and the parameters it runs with.

    ``params.imu_orientation == "gd"``: the screened samples and ``params`` unchanged.
    ``"split"``: each IMU's split-filter orientation (:func:`legtrack.imu.split.split_orientation`
    on its screened samples, the session's earth field as heading and disturbance reference)
    enters as measurement 1's quaternion: the accelerometer and magnetometer columns are
    replaced by the directions that orientation implies (:func:`directions_of`), which the
    kernel's TRIAD solver (``qnabla_mode="triad"``) returns exactly; the eq-14 gate and the
    quaternion NIS gate are off and the quaternion variance is ``split_quat_var``. The gyro is
    given with the split filter's bias removed. The knee constraint's inputs are built from
    the screened samples before this (:func:`knee_inputs`), so they are unchanged.

    Returns
    -------
    inputs : list of ``(gyr (N, 3), acc (N, 3), mag (N, 3))`` per IMU
    params : FusionParams
    """
    if params.imu_orientation == "gd":
        return [(r.gyr_rad_s, r.acc_m_s2, r.mag_uT) for r in recs], params
    out = []
    for r in recs:
        sp = split_of(r, geo.field_world_uT)
        # keyed by the split result itself: the key holds it, so no other object takes its place
        out.append(reuse("measurement 1 inputs", (ByIdentity(sp), np.asarray(geo.field_world_uT, float),
                                                  float(geo.gravity_m_s2)),
                         lambda r=r, sp=sp: _split_inputs(r, sp, geo)))
    qv = (float(params.split_quat_var),) * 4
    return out, params.with_(qnabla_mode="triad", acc_gate_m_s2=1e3, quat_nis_gate=float("inf"), quat_var=(qv, qv))


def _split_inputs(rec, sp, geo: FusionGeometry):
    """Measurement 1's ``(gyr, acc, mag)`` of one IMU from its split-filter result ``sp``
    (:func:`measurement1_inputs`)."""
    acc, mag = directions_of(sp.q_world_sensor, geo.field_world_uT, geo.gravity_m_s2)
    if not np.any(finite_rows(rec.mag_uT)):
        mag = np.full_like(mag, np.nan)      # no magnetometer: the heading stays the gyro's
    return np.ascontiguousarray(rec.gyr_rad_s - sp.bias_rad_s), acc, mag


def split_of(rec, field_world_uT):
    """The split filter's :class:`~legtrack.imu.split.SplitResult` of a screened recording
    (``time_s``, ``gyr_rad_s``, ``acc_m_s2``, ``mag_uT``), the earth field ``field_world_uT``
    as heading and disturbance reference; inside a :func:`legtrack.fusion.memo.scope` the
    result of an earlier pass on the same samples."""
    field = np.asarray(field_world_uT, float)
    return reuse("split filter", (rec.time_s, rec.gyr_rad_s, rec.acc_m_s2, rec.mag_uT, field),
                 lambda: split_orientation(rec.time_s, rec.gyr_rad_s, rec.acc_m_s2, rec.mag_uT, field))


def directions_of(q_world_sensor, field_world_uT, gravity_m_s2: float):
    """The specific force and field a resting sensor with orientation ``q_world_sensor`` reads:
    ``acc = R^T [0, 0, -g]`` (the accelerometer reads "up"), ``mag = R^T F`` (sensor frame,
    ``(N, 3)`` each). The TRIAD solver returns ``q_world_sensor`` exactly from the two."""
    q = np.asarray(q_world_sensor, float)
    qc = quat_conj(q)
    up = np.broadcast_to(np.array([0.0, 0.0, -float(gravity_m_s2)]), q.shape[:-1] + (3,))
    f = np.broadcast_to(np.asarray(field_world_uT, float).reshape(3), q.shape[:-1] + (3,))
    return np.ascontiguousarray(quat_rotate(qc, up)), np.ascontiguousarray(quat_rotate(qc, f))
