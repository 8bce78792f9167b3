"""Batch entry points: :func:`run_fusion` (a whole session) and :func:`orientation_ekf`.

Both screen their inputs (:mod:`~legtrack.fusion.screening`), build one time-ordered list of
events (:mod:`~legtrack.fusion.events`) and run it through the driver
(:mod:`~legtrack.fusion.driver`): the numba kernel (``backend="numba"``, the default) or the
NumPy :class:`~legtrack.fusion.HybridEKF` (``backend="numpy"``, the reference), with the
filter-health policy of :mod:`~legtrack.fusion.health`. :func:`run_fusion` then takes the
hip (:func:`~legtrack.fusion.hip.select_hip`), the joints
(:mod:`~legtrack.fusion.chain`) and the faults (:mod:`~legtrack.fusion.faults`) into a
:class:`~legtrack.fusion.results.FusionResult`.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import replace

import numpy as np

from ..constants import EARTH_FIELD_NED_UT, GRAVITY_M_S2
from ..errors import UsageError
from ..imu.rest import RestParams, common_rest_window
from ..rotations import quat_mul, quat_positive, quat_rotate
from . import memo
from . import model as M
from .camera_pose import corrected_pose, estimate_camera_rotation
from .chain import joint_positions, q_world_segment_from_sensor, refine_joints_with_camera
from .driver import run_events as _run_events
from .ekf import camera_measurements
from .events import Events, schedule_events
from .faults import FLAG, FLAG_NAMES, FusionWarning, fault_messages, fault_summary
from .hip import select_hip
from .layout import EV_CAMERA, EV_KNEE, EV_OUTPUT
from .lost_camera import camera_losses, split_references
from .params import FusionGeometry, FusionParams
from .reprojection import camera_with_chain_depths, chain_depth_variance, own_depths_chain_offsets
from .results import FusionResult
from .screening import (clean_recording, finite_rows, knee_inputs, knee_masked, measurement1_inputs, screen_camera,
                        screen_imu, slice_camera)
from .state import initial_state

__all__ = ["FusionResult", "run_fusion", "orientation_ekf", "MODES", "FLAG_NAMES", "FLAG", "FusionWarning"]

MODES = ("imu", "fusion")
#: The rest detector's thresholds for the standing start (those of
#: :class:`legtrack.calibration.mounting.MountingParams`).
STANDING_REST = RestParams(gyr_std_rad_s=0.03, gyr_mean_rad_s=0.05, acc_std_m_s2=0.2)
#: A still window whose segment long axis is farther than this from the vertical (deg) is not
#: a standing one (seated, lying, leaning): no tilt is taken from it.
STANDING_MAX_TILT_DEG = 20.0
_SEGMENTS = ("thigh", "shank")


def orientation_ekf(time_s, gyr_rad_s, acc_m_s2, mag_uT=None, field_world_uT=tuple(EARTH_FIELD_NED_UT),
                    gravity_m_s2: float = GRAVITY_M_S2, params: FusionParams | None = None, *, backend: str = "numba",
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
    ok = finite_rows(t[:, None], gyr, acc)
    q = np.full((N, 4), np.nan)
    if not np.any(ok):
        return (q, np.full((N, 10), np.nan), np.full((N, 10), np.nan)) if return_state else q
    geo = FusionGeometry(gravity_m_s2=float(gravity_m_s2), field_world_uT=np.asarray(field_world_uT, float))
    idx = np.flatnonzero(ok)
    tt = t[idx]
    ev = Events(tt.copy(), np.zeros(idx.shape[0], np.int64), np.arange(idx.shape[0], dtype=np.int64),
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


def run_fusion(session, camera=None, mode: str = "fusion", params: FusionParams | None = None, *,
               backend: str = "numba", hip: str = "auto", geometry: FusionGeometry | None = None,
               imu: FusionResult | None = None) -> FusionResult:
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
    imu : FusionResult, optional
        Fusion mode with chain depths: the IMU-only result of the same session, parameters
        and geometry (any ``hip``), whose orientations give the chain instead of a run of the
        IMU-only mode here (the pipeline passes its own IMU-only mode's result).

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
    with memo.scope():      # the passes inside share what they compute on the same inputs
        return _run_fusion(session, camera, mode, params, backend, hip, geometry, imu)


def _run_fusion(session, camera, mode, params, backend, hip, geometry, imu) -> FusionResult:
    """:func:`run_fusion` (arguments as there) inside its :func:`legtrack.fusion.memo.scope`."""
    params0 = params
    if imu is not None and (imu.mode != "imu" or imu.time_s.shape[0] != np.count_nonzero(
            np.isfinite(session.imu["thigh"].time_s))):
        raise UsageError(f"run_fusion(imu=...): expected this session's IMU-only result (mode 'imu', one row per "
                         f"thigh sample), got mode {imu.mode!r} with {imu.time_s.shape[0]} rows")
    params, geo = _setup(session, camera, mode, params, geometry)
    depths = None
    tilt = None
    pose_image = None
    chain_needed = mode == "fusion" and (params.camera_depth_from_imu != "off" or params.camera_pose_from_image != "off")
    if chain_needed and params.camera_depth_tilt_from_gravity:
        tilt = standing_tilt_theta(session, geo)
    if mode == "fusion" and params.camera_pose_from_image != "off":
        imu = imu if imu is not None else _imu_only(session, params0, backend, geo)
        pose_image, geo = _camera_pose_from_image(session, camera, params, geo, imu, tilt, backend)
    if mode == "fusion" and params.camera_depth_from_imu != "off":
        camera_in = camera

        def depths(c):
            return _camera_depths_from_imu(session, c, params0, params, geo, backend, imu, camera_in, tilt)
    tic = time.perf_counter()
    raw = (session.imu["thigh"], session.imu["shank"])
    scr = [screen_imu(rec, session.config.imus.get(name), geo, params) for name, rec in zip(_SEGMENTS, raw)]
    recs = [clean_recording(rec, sc) for rec, sc in zip(raw, scr)]
    _check_usable(session, recs)
    t_out = raw[0].time_s
    N = t_out.shape[0]
    t_first = min(recs[0].time_s[0], recs[1].time_s[0])
    # Output rows: every thigh sample with a usable time from the filter's start on.
    rows_idx = np.flatnonzero(scr[0]["time_ok"] & (np.where(np.isfinite(t_out), t_out, -np.inf) >= t_first))
    knee, cam, camera, camera_own, cam_counts = _measurements(mode, recs, camera, t_first, params, depths)
    extra = [(EV_KNEE, knee[0])] + ([(EV_CAMERA, camera.time_s)] if mode == "fusion" else [])
    extra.append((EV_OUTPUT, t_out[rows_idx[~scr[0]["keep"][rows_idx]]]))      # rows of rejected thigh samples
    ev = schedule_events([recs[0].time_s, recs[1].time_s], extra, t_out[rows_idx])
    x0, P0 = _initial_state(recs, params, geo)
    m1_inputs, m1_params = measurement1_inputs(recs, params, geo)
    q_lost = None
    if mode == "fusion" and params.camera_lost_orientation == "split" and camera_losses(
            ev.t, ev.type, ev.idx, cam[0], params.camera_lost_s):
        q_lost = split_references(recs, geo.field_world_uT)      # only when the camera is lost somewhere
    out = _run_events(ev, 2, x0, P0, t_first, [r.time_s for r in recs], m1_inputs, knee[1], knee[2], cam, m1_params,
                      geo, backend, n_out=rows_idx.shape[0], q_lost_reference=q_lost)
    toc = time.perf_counter()
    x, pd, valid = _output_rows(out, rows_idx, N, x0.shape[0])
    xv = x if valid.all() else x[valid]
    q_th, q_sh = _segment_orientations(xv, valid, geo)
    geo = _camera_pose_corrected(geo, xv)
    p_hip, source = select_hip(hip, mode, session, camera, geo, params, t_out, valid, q_th, q_sh, xv, recs[0],
                               backend, camera_own=camera_own)
    joints = joint_positions(p_hip, np.nan_to_num(q_th, nan=1.0), np.nan_to_num(q_sh, nan=1.0), geo.length_m[0],
                             geo.length_m[1])
    joints[~valid] = np.nan
    if mode == "fusion" and params.joint_refine_var_m2 is not None:
        joints[valid] = refine_joints_with_camera(t_out[valid], joints[valid], camera_own, geo.q_world_camera,
                                                  geo.p_world_camera_m, params.joint_refine_var_m2,
                                                  0.0, joints=params.joint_refine_joints)
    diag = _diagnostics(out, mode, recs, knee, camera, cam[0], t_out, x, pd)
    if pose_image is not None:
        diag.setdefault("camera_pose", {}).update(pose_image)
    flags, counts = fault_summary(mode, t_out, rows_idx, valid, raw, scr, recs, params, out["health"],
                                  diag.get("camera"), cam_counts)
    diag["faults"] = {name: (flags & FLAG[name]) != 0 for name in FLAG_NAMES}
    msgs = fault_messages(mode, counts)
    for msg in msgs:
        warnings.warn(msg, FusionWarning, stacklevel=3)
    return FusionResult(mode=mode, time_s=t_out.copy(), q_world_thigh=q_th, q_world_shank=q_sh,
                        p_world_joints_m=joints, hip_source=source, x=x, p_diag=pd, diagnostics=diag,
                        params=params, timings_s={"filter_s": toc - tic}, flags=flags, fault_counts=counts,
                        warnings=msgs)


def _setup(session, camera, mode, params, geometry):
    """The parameters for ``mode`` and the geometry (the session's unless given); checks
    that fusion mode has what it needs."""
    if mode not in MODES:
        raise UsageError(f"fusion mode must be one of {', '.join(MODES)}, got {mode!r}")
    params = (params if params is not None else FusionParams.default()).for_mode(mode)
    geo = geometry if geometry is not None else FusionGeometry.from_session(session)
    if mode == "fusion" and camera is None:
        raise UsageError("mode 'fusion' needs camera joints (CameraJoints)")
    if mode == "fusion" and geo.q_world_camera is None:
        raise UsageError(f"session {session.root}: mode 'fusion' needs the [camera] section (q_world_camera)")
    return params, geo


#: ``_camera_depths_from_imu(tilt=...)``'s default: look for the standing tilt (a caller that
#: looked already passes what it found, None included).
_FIND_TILT = object()


def _camera_depths_from_imu(session, camera, params0, params, geo, backend, imu=None, camera_in=None,
                            tilt=_FIND_TILT):
    """The camera joints with the depths of the reprojection through the IMU-only chain
    (``FusionParams.camera_depth_from_imu``; ``imu``: that chain's run when already made),
    turned by the standing tilt ``tilt`` (:func:`standing_tilt_theta`; by default looked for
    here, None: no tilt);
    with ``camera_depth_prepass`` the chain is first turned by the mountings, and the pose
    corrected by the camera-pose estimate, of a fusion run on ``camera_in`` with the
    camera's depth differences (docs/model.md, section 7a). The other runs' warnings are
    their own."""
    cfg = session.config
    if cfg.camera is None or cfg.markers is None:
        return camera
    if imu is None:
        imu = _imu_only(session, params0, backend, geo)
    tilted = params.camera_depth_tilt_from_gravity and params.camera_depth_prepass is None
    if tilt is _FIND_TILT:
        tilt = standing_tilt_theta(session, geo) if tilted else None
    chain = _chain(imu, tilt if tilted else None)
    if chain is None:
        return camera
    t_chain, q_th, q_sh = chain
    q_wc, depth_var = geo.q_world_camera, params.camera_chain_depth_var_m2
    if params.camera_depth_prepass is not None:
        est = _prepass_estimates(session, camera if camera_in is None else camera_in, params0, params, geo, backend,
                                 imu)
        if est is not None:
            q_s0s, q_wc, sd_mount, sd_pose = est
            q_th, q_sh = quat_mul(q_th, q_s0s[0]), quat_mul(q_sh, q_s0s[1])
            if params.camera_chain_depth_sd_scale > 0:
                var = chain_depth_variance(camera.time_s, q_wc, t_chain, q_th, q_sh, geo.length_m,
                                           sd_mount, sd_pose)
                depth_var = depth_var + params.camera_chain_depth_sd_scale ** 2 * var
    return camera_with_chain_depths(camera, cfg.camera, cfg.markers, q_wc, geo.p_world_camera_m,
                                    q_th, q_sh, t_chain, geo.length_m,
                                    params.hip_centroid_sigma_px, params.hip_reprojection_chain_var_m2,
                                    params.hip_offset_var_m2, params.hip_depth_prior_sigma_m,
                                    params.camera_depth_from_imu, depth_var,
                                    joint_offsets_from_chain=params.camera_joint_offsets_from_chain,
                                    depth_gate=params.hip_depth_gate, backend=backend)


def _imu_only(session, params0, backend, geo):
    """The IMU-only mode's run of the session (the chain of the chain depths and of the
    camera pose's batch estimate; its warnings are its own)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FusionWarning)
        return run_fusion(session, None, "imu", params0, backend=backend, hip="none", geometry=geo)


def _chain(imu, tilt):
    """The IMU-only chain ``(time_s, q_world_thigh, q_world_shank)`` on its finite rows, turned
    by the standing tilt ``tilt`` when given (docs/model.md, section 7a); None with < 2 rows."""
    ok = np.all(np.isfinite(imu.q_world_thigh), axis=1) & np.all(np.isfinite(imu.q_world_shank), axis=1)
    if ok.sum() < 2:
        return None
    q_th, q_sh = imu.q_world_thigh[ok], imu.q_world_shank[ok]
    if tilt is not None:
        q_s0s = M.q_segment0_segment(tilt)
        q_th, q_sh = quat_mul(q_th, q_s0s[0]), quat_mul(q_sh, q_s0s[1])
    return imu.time_s[ok], q_th, q_sh


def _camera_pose_from_image(session, camera, params, geo, imu, tilt, backend="numba"):
    """The batch estimate of the written camera orientation's error
    (:func:`legtrack.fusion.camera_pose.estimate_camera_rotation`, through the IMU-only chain
    turned by the standing tilt) and the geometry to track with: corrected when
    ``params.camera_pose_from_image`` is ``"target"`` or ``"camera"``, else ``geo``.

    Returns
    -------
    (dict of the ``diagnostics["camera_pose"]`` keys, or None without an estimate), FusionGeometry
    """
    cfg = session.config
    chain = _chain(imu, tilt)
    if cfg.camera is None or cfg.markers is None or chain is None or camera is None:
        return None, geo
    try:
        window = common_rest_window(session.imu["thigh"], session.imu["shank"], geo.gravity_m_s2, STANDING_REST, 1.0)
    except ValueError:
        window = None
    est = estimate_camera_rotation(camera, cfg.camera, cfg.markers, geo.q_world_camera, geo.p_world_camera_m,
                                   chain[1], chain[2], chain[0], geo.length_m, params.hip_centroid_sigma_px,
                                   params.hip_reprojection_chain_var_m2, params.hip_offset_var_m2,
                                   params.hip_depth_prior_sigma_m, standing_s=window, backend=backend)
    if est is None:
        return None, geo
    c = est.rotvec_camera_rad
    applied = np.zeros(3)
    how = params.camera_pose_from_image
    if how in ("target", "camera"):
        for a in params.camera_pose_from_image_axes:
            if abs(c[a]) <= params.camera_pose_from_image_max_rad:
                applied[a] = c[a]
    pivot = est.q_camera_hip_standing_m if how == "target" else None
    if how == "target" and not np.all(np.isfinite(pivot)):
        applied[:] = 0.0            # no standing hip to turn about: the pose as written
    info = {"image_rotvec_camera_rad": c.copy(), "image_sd_rad": est.sd_rad.copy(), "image_frames": est.frames,
            "applied_rotvec_camera_rad": applied, "applied_about": how if np.any(applied != 0) else "none",
            "q_world_camera_written": np.asarray(geo.q_world_camera, float).copy(),
            "p_world_camera_written_m": np.asarray(geo.p_world_camera_m, float).copy()}
    if not np.any(applied != 0):
        return info, geo
    q_new, p_new = corrected_pose(geo.q_world_camera, geo.p_world_camera_m, applied,
                                  pivot if how == "target" else None)
    return info, replace(geo, q_world_camera=q_new, p_world_camera_m=p_new)


def standing_tilt_theta(session, geo, window_s=None):
    """Each segment's mounting tilt about its y axis from gravity over the still standing
    start, as mounting states ``theta (2, NM)`` (``(t_y, 0)`` per segment; docs/model.md,
    section 7a); None without a still window of both IMUs.

    Standing, a segment's long axis ``x`` is "up", which the accelerometer reads as the
    specific force's direction ``a``; in the written segment frame ``u = R_segment_sensor a
    / |a|``, and the mounting states' ``t_y`` (the long axis' turn about the segment's y
    axis, :func:`legtrack.fusion.model.mount_direction`: ``u ~ [1, t_z, -t_y]``) is
    ``-u_z / u_x``. Only ``t_y`` is taken: ``t_z`` (about the knee's axis) also holds
    the standing pose's inclination (knee and hip flexion), and the camera measures it in
    the image.

    Parameters
    ----------
    session : legtrack.io.Session
    geo : FusionGeometry (the written ``q_segment_sensor``, gravity).
    window_s : (t0, t1) or None
        The still window, s; None: the longest where both IMUs rest
        (:func:`legtrack.imu.rest.common_rest_window` with :data:`STANDING_REST`, at least
        1 s, as ``legtrack calibrate-mounting``).
    """
    thigh, shank = session.imu["thigh"], session.imu["shank"]
    if window_s is None:
        try:
            window_s = common_rest_window(thigh, shank, geo.gravity_m_s2, STANDING_REST, 1.0)
        except ValueError:
            return None
    theta = np.zeros((2, M.NM))
    for s, rec in enumerate((thigh, shank)):
        sel = (rec.time_s >= window_s[0]) & (rec.time_s <= window_s[1]) & np.all(np.isfinite(rec.acc_m_s2), axis=1)
        if sel.sum() < 2:
            return None
        a = rec.acc_m_s2[sel].mean(axis=0)
        u = quat_rotate(np.asarray(geo.q_segment_sensor[s], float), a / np.linalg.norm(a))
        if not u[0] >= np.cos(np.radians(STANDING_MAX_TILT_DEG)):
            return None        # not standing upright in that window (seated, lying, leaning): no tilt
        theta[s, 0] = -u[2] / u[0]
    return theta


def _prepass_estimates(session, camera, params0, params, geo, backend, imu):
    """The first run of ``camera_depth_prepass``: ``(q_segment0_segment (2, 4), q_world_camera
    (4,), mounting sd (2, NM) rad, camera-pose sd (NC,) rad)`` at its last state, or None
    without a finite one. The mounting rotation is the identity (sd 0) without mounting
    states, the pose the written one (sd 0) without camera-pose states."""
    p1 = replace(params0 if params0 is not None else FusionParams.default(),
                 camera_depth_from_imu=params.camera_depth_prepass, camera_depth_prepass=None,
                 joint_refine_var_m2=None, camera_pose_from_image="off")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FusionWarning)
        pre = run_fusion(session, camera, "fusion", p1, backend=backend, hip="none", geometry=geo, imu=imu)
    rows = np.flatnonzero(finite_rows(pre.x))
    if rows.shape[0] == 0:
        return None
    x, pd = pre.x[rows[-1]], np.maximum(pre.p_diag[rows[-1]], 0.0)
    q_s0s = np.tile([1.0, 0.0, 0.0, 0.0], (2, 1))
    sd_mount = np.zeros((2, M.NM))
    mo = M.mount_offset(x.shape[0])
    if mo >= 0:
        theta = params.camera_depth_prepass_gain * x[mo:mo + 2 * M.NM].reshape(2, M.NM)
        q_s0s = M.q_segment0_segment(theta)
        sd_mount = np.sqrt(pd[mo:mo + 2 * M.NM]).reshape(2, M.NM)
    q_wc = _camera_pose_corrected(geo, x[None]).q_world_camera
    co = M.camera_pose_offset(x.shape[0])
    sd_pose = np.sqrt(pd[co:co + M.NC]) if co >= 0 else np.zeros(M.NC)
    return q_s0s, q_wc, sd_mount, sd_pose


def _check_usable(session, recs):
    for name, rec in zip(_SEGMENTS, recs):
        if rec.time_s.shape[0] < 2:
            raise UsageError(f"session {session.root}: the {name} IMU has fewer than 2 usable samples")
        if not np.any(np.all(np.isfinite(rec.acc_m_s2), axis=1)):
            raise UsageError(f"session {session.root}: the {name} IMU has no usable accelerometer sample")


def _measurements(mode, recs, camera, t_first, params, depths=None):
    """The knee constraint's inputs ``(times, f, dw)`` (both accelerometers usable, no gap
    next to the samples used), the camera vectors ``(kind, z, R)``, the screened camera
    frames (with the depths of ``depths(camera)`` when given, else as they are), the same
    frames with the camera's own depths (with ``camera_joint_offsets_from_chain``, their
    joints from the markers with the chain's offsets), and their counts."""
    th = recs[0]
    kf, kdw, kvalid = memo.reuse("knee inputs", tuple(a for r in recs for a in (r.time_s, r.gyr_rad_s, r.acc_m_s2))
                                 + (float(params.imu_gap_s),),
                                 lambda: knee_inputs(*(knee_masked(r, params.imu_gap_s) for r in recs), th.time_s))
    knee = (th.time_s[kvalid], kf[kvalid], kdw[kvalid])
    if mode != "fusion":
        return knee, (np.zeros(0, np.int64), np.zeros((0, 6)), np.zeros((0, 6, 6))), camera, camera, {}
    cidx, cam_counts = screen_camera(camera, t_first)
    own = slice_camera(camera, cidx)
    camera = own if depths is None else depths(own)
    if depths is not None and params.camera_joint_offsets_from_chain:
        own = own_depths_chain_offsets(own, camera)
    cam = camera_measurements(camera.p_camera_joints_m, camera.cov_camera_joints_m2, params, camera.cov_depth_m2)
    return knee, cam, camera, own, cam_counts


def _initial_state(recs, params, geo):
    """Paper eq. 21 from each segment's first sample (its first finite accelerometer sample)."""
    acc0 = [r.acc_m_s2[np.flatnonzero(np.all(np.isfinite(r.acc_m_s2), axis=1))[0]] for r in recs]
    return initial_state(params, np.array([r.gyr_rad_s[0] for r in recs]), np.array(acc0),
                         np.array([r.mag_uT[0] for r in recs]), geo.field_world_uT, geo.q_world_camera)


def _output_rows(out, rows_idx, N, n_state):
    """The state and ``diag(P)`` at every thigh sample ``(N, n)`` and the rows with a state."""
    valid = np.zeros(N, bool)
    valid[rows_idx] = finite_rows(out["x"])
    if rows_idx.shape[0] == N:        # every thigh sample is an output row (the usual case)
        return out["x"], out["pdiag"], valid
    x = np.full((N, n_state), np.nan)
    pd = np.full((N, n_state), np.nan)
    x[rows_idx], pd[rows_idx] = out["x"], out["pdiag"]
    return x, pd, valid


def _segment_orientations(xv, valid, geo):
    """``q_world_thigh, q_world_shank (N, 4)`` from the valid rows' states ``xv`` (NaN elsewhere)."""
    N = valid.shape[0]
    q_th = np.full((N, 4), np.nan)
    q_sh = np.full((N, 4), np.nan)
    mo = M.mount_offset(xv.shape[1])
    q_s0s = [None, None]
    if mo >= 0:          # the mounting states' correction of the written mounting
        q_s0s = [M.q_segment0_segment(xv[:, mo + M.NM * s:mo + M.NM * (s + 1)]) for s in range(2)]
    q_th[valid] = quat_positive(_q_world_segment(xv[:, M.IQ:M.IQ + 4], geo.q_segment_sensor[0], q_s0s[0]))
    q_sh[valid] = quat_positive(_q_world_segment(xv[:, M.NS + M.IQ:M.NS + M.IQ + 4], geo.q_segment_sensor[1],
                                                 q_s0s[1]))
    return q_th, q_sh


def _camera_pose_corrected(geo, xv):
    """The geometry with ``q_world_camera`` corrected by the camera-pose states' estimate at
    the last output row (a constant calibration error: the hip and the joint refinement
    use the final estimate throughout; docs/model.md, "Camera-pose states"); ``geo``
    unchanged without them."""
    co = M.camera_pose_offset(xv.shape[1])
    if co < 0 or geo.q_world_camera is None or xv.shape[0] == 0:
        return geo
    delta = xv[-1, co:co + M.NC]
    if not np.all(np.isfinite(delta)):
        return geo
    return replace(geo, q_world_camera=quat_mul(M.q_camera_pose_correction(delta), geo.q_world_camera))


def _diagnostics(out, mode, recs, knee, camera, cam_kind, t_out, x, pd) -> dict:
    """``FusionResult.diagnostics`` (without ``faults``) from the driver's output."""
    N = t_out.shape[0]
    diag = {}
    for s, name in enumerate(("imu_thigh", "imu_shank")):
        rec = recs[s]
        n_s = rec.time_s.shape[0]
        diag[name] = {"time_s": rec.time_s.copy(), "innovation": out["d1_y"][s, :n_s],
                      "S_diag": out["d1_s"][s, :n_s], "nis": out["d1_nis"][s, :n_s],
                      "gate_open": out["d1_gate"][s, :n_s]}
    diag["knee"] = {"time_s": knee[0], "innovation": out["d2_y"], "S": out["d2_s"],
                    "nis": out["d2_nis"], "gate_open": np.isfinite(out["d2_nis"])}
    if mode == "fusion":
        diag["camera"] = {"time_s": np.asarray(camera.time_s, float), "kind": cam_kind, "innovation": out["d3_y"],
                          "S": out["d3_s"], "nis": out["d3_nis"], "gate_open": out["d3_ok"]}
    mo = M.mount_offset(x.shape[1])
    if mo >= 0:          # the mounting states: the correction learnt for each segment (rad)
        diag["mount"] = {"time_s": t_out.copy(), "theta_rad": x[:, mo:mo + 2 * M.NM].reshape(N, 2, M.NM),
                         "sd_rad": np.sqrt(np.maximum(pd[:, mo:mo + 2 * M.NM], 0.0)).reshape(N, 2, M.NM)}
    co = M.camera_pose_offset(x.shape[1])
    if co >= 0:          # the camera-pose states: the correction of q_world_camera (rad, world)
        diag["camera_pose"] = {"time_s": t_out.copy(), "delta_rad": x[:, co:co + M.NC].copy(),
                               "sd_rad": np.sqrt(np.maximum(pd[:, co:co + M.NC], 0.0))}
    health = out["health"]
    diag["health"] = {"time_s": np.array([h[0] for h in health], float),
                      "segment": np.array([h[1] for h in health], np.int64),
                      "reasons": np.array([h[2] for h in health], np.int64)}
    return diag


def _q_world_segment(q_world_sensor, q_segment_sensor, q_segment0_segment=None):
    """``q_world_sensor * conj(q_segment_sensor) [* q_segment0_segment]`` per row."""
    q = q_world_segment_from_sensor(q_world_sensor, q_segment_sensor)
    return q if q_segment0_segment is None else quat_mul(q, q_segment0_segment)
