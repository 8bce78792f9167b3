"""The streaming HybridEKF (health policy on) equals the batch run_fusion, faults included.

Both run the filter-health policy of ``legtrack.fusion.health``: checks after the prediction
and the update, the gap reset, the NIS window and the recovery. The session carries every
fault the screening and the health policy handle (gyro dropouts and saturation, accelerometer
clipping, a disturbed magnetometer, a gap longer than the reset threshold, a pathological
sample that forces a recovery, lost and repeated camera frames).
"""
from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from legtrack.fusion import FusionGeometry, FusionParams, HybridEKF, run_fusion
from legtrack.fusion import batch
from legtrack.fusion.layout import EV_CAMERA, EV_KNEE, EV_N_IMU
from legtrack.fusion.lost_camera import camera_losses, carry_orientation, loss_offsets
from legtrack.fusion.reacquire import camera_returns, widen_orientation


def _with_imu(session, seg, rec, **cfg):
    imus = dict(session.config.imus)
    imus[seg] = dataclasses.replace(imus[seg], **cfg)
    return dataclasses.replace(session, imu={**session.imu, seg: rec},
                               config=dataclasses.replace(session.config, imus=imus))


@pytest.fixture(scope="module")
def faulty(simulated):
    from legtrack.io import read_session
    from legtrack.simulate import read_truth, synthesize_camera_joints
    path = simulated("walk", duration_s=3.0, realism="lab", seed=4, render_video=False, static_s=0.5, ramp_s=0.5)
    truth, session = read_truth(path), read_session(path)
    cam = synthesize_camera_joints(truth, sigma_depth_m=0.04, seed=0)
    geo = dataclasses.replace(FusionGeometry.from_session(session), q_world_camera=truth.camera.q_world_camera,
                              p_world_camera_m=truth.camera.p_world_camera_m)
    th, sh = session.imu["thigh"], session.imu["shank"]
    g = th.gyr_rad_s.copy()
    g[50:53, 0] = np.nan                                    # gyro dropout
    g[250] = [1e300, 0.0, 0.0]                              # pathological: a health recovery
    a = th.acc_m_s2.copy()
    a[90:95, 2] = -40.0                                     # accelerometer clipping
    gs = sh.gyr_rad_s.copy()
    gs[60, 1] = 25.0                                        # gyro saturation
    m = sh.mag_uT.copy()
    m[40:80] += 70.0                                        # magnetic disturbance
    keep_sh = ~((sh.time_s > 1.0) & (sh.time_s < 2.2))      # a gap > imu_gap_reset_s
    s2 = _with_imu(session, "thigh", dataclasses.replace(th, gyr_rad_s=g, acc_m_s2=a), gyr_range_rad_s=None,
                   acc_range_m_s2=40.0)
    s2 = _with_imu(s2, "shank", dataclasses.replace(sh, mag_uT=m, gyr_rad_s=gs).slice(keep_sh), gyr_range_rad_s=25.0)
    P, C = cam.p_camera_joints_m.copy(), cam.cov_camera_joints_m2.copy()
    P[20:40], C[20:40] = np.nan, np.nan                     # camera lost
    P[60], C[60] = P[59], C[59]                             # a repeated frame
    return s2, dataclasses.replace(cam, p_camera_joints_m=P, cov_camera_joints_m2=C), geo


def _batch_with_inputs(monkeypatch, session, cam, geo, backend):
    """run_fusion, and the inputs its driver was given (events, samples, camera vectors)."""
    seen = {}
    original = batch._run_events

    def spy(*a, **kw):
        seen["args"], seen["kw"] = a, kw
        return original(*a, **kw)

    monkeypatch.setattr(batch, "_run_events", spy)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_fusion(session, cam, "fusion", geometry=geo, backend=backend)
    monkeypatch.setattr(batch, "_run_events", original)
    return res, seen


def _stream(args, kw, split_at=None):
    """Feed the batch's events one by one to a streaming HybridEKF (health on); with
    ``split_at``, save the state there and continue in a new filter. The batch driver's
    widening at the camera's return after a loss (legtrack.fusion.reacquire) is applied
    at the same events, and so is its measurement 1 while the camera is lost
    (legtrack.fusion.lost_camera: the offset from the rows filtered so far)."""
    ev, nseg, x0, P0, t0, imu_t, imu, knee_f, knee_dw, cam, params, geometry, _ = args
    cam_kind, cam_z, cam_R = cam
    r_ev, r_gap = camera_returns(ev.t, ev.type, ev.idx, cam_kind, params.camera_lost_s)
    returns = dict(zip(r_ev.tolist(), ((params.camera_return_rotation_rate_rad_s * r_gap) ** 2).tolist()))
    f = HybridEKF(params, geometry, nseg=nseg, health=True)
    first = [np.flatnonzero(np.all(np.isfinite(a), axis=1))[0] for _, a, _ in imu]
    f.start(t0, x0, P0, np.array([imu[s][1][first[s]] for s in range(nseg)]),
            np.array([imu[s][2][first[s]] for s in range(nseg)]))
    nxt = np.zeros(nseg, np.int64)
    rows = np.full((kw["n_out"], x0.shape[0]), np.nan)
    nis1 = [np.full(g.shape[0], np.nan) for g, _, _ in imu]
    nmax = max(g.shape[0] for g, _, _ in imu)
    acc, mag = np.full((nseg, nmax, 3), np.nan), np.full((nseg, nmax, 3), np.nan)
    tim, nsamp = np.full((nseg, nmax), np.inf), np.array([g.shape[0] for g, _, _ in imu])
    for s in range(nseg):
        acc[s, :nsamp[s]], mag[s, :nsamp[s]], tim[s, :nsamp[s]] = imu[s][1], imu[s][2], imu_t[s]
    q_ref = kw.get("q_lost_reference")
    losses = {} if q_ref is None else {
        e: (a, b, c) for e, a, b, c in camera_losses(ev.t, ev.type, ev.idx, cam_kind, params.camera_lost_s)}
    row_t = np.full(kw["n_out"], np.nan)
    row_t[ev.row[ev.row >= 0]] = ev.t[ev.row >= 0]
    for e in range(ev.t.shape[0]):
        if e in losses:
            t_last, t_start, t_end = losses[e]
            off = loss_offsets(row_t, rows, t_last, params.camera_lost_window_s, imu_t, q_ref, nseg)
            carry_orientation(acc, mag, tim, nsamp, q_ref, off, t_start, t_end, params.camera_lost_offset_tau_s,
                              geometry.field_world_uT, geometry.gravity_m_s2, params.camera_lost_every)
        if e == split_at:
            state = f.get_state()
            f = HybridEKF(params, geometry, nseg=nseg, health=True)
            f.set_state(state)
        te, typ, i = ev.t[e], ev.type[e], ev.idx[e]
        for s in range(nseg):        # the next gyro sample of each segment, as the batch announces it
            j = nxt[s]
            known = j < imu_t[s].shape[0]
            f.set_next_gyro(s, imu_t[s][j] if known else None, imu[s][0][j] if known else None)
        if typ < EV_N_IMU:
            f.update_imu(typ, te, imu[typ][0][i], acc[typ, i], mag[typ, i])
            nxt[typ] = i + 1
            nis1[typ][i] = f.nis
        elif typ == EV_KNEE:
            f.update_knee(te, knee_f[i], knee_dw[i])
        elif typ == EV_CAMERA:
            if e in returns and returns[e] > 0:
                widen_orientation(f.x, f.P, nseg, returns[e])
            f.update_camera_vectors(int(cam_kind[i]), cam_z[i], cam_R[i], te)
        else:
            f.advance(te)
        if ev.row[e] >= 0:
            rows[ev.row[e]] = f.x
    return rows, nis1, f.health_monitor.log


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_streaming_equals_batch_with_faults(faulty, monkeypatch, backend):
    session, cam, geo = faulty
    res, seen = _batch_with_inputs(monkeypatch, session, cam, geo, backend)
    c = res.fault_counts
    # every fault type is present
    assert c["thigh_nonfinite"] == 3 and c["shank_gyr_saturated"] == 1 and c["thigh_acc_saturated"] == 5
    assert c["shank_mag_rejected"] > 0 and c["camera_duplicated"] == 1 and c["camera_lost_intervals"] >= 1
    assert c["health_gap_reset"] == 1 and c["health_recoveries"] >= 1 and c["health_nonfinite"] >= 1
    with np.errstate(all="ignore"):      # the pathological sample overflows until the recovery
        rows, nis1, log = _stream(seen["args"], seen["kw"])
    assert [(s, r) for _, s, r in log] == list(zip(res.diagnostics["health"]["segment"],
                                                   res.diagnostics["health"]["reasons"]))
    np.testing.assert_allclose([t for t, _, _ in log], res.diagnostics["health"]["time_s"], rtol=0, atol=0)
    rows_idx = np.flatnonzero(np.isfinite(res.x[:, 0]))
    assert rows_idx.shape[0] == rows.shape[0]
    np.testing.assert_allclose(rows, res.x[rows_idx], rtol=0, atol=1e-9)
    for s, name in enumerate(("imu_thigh", "imu_shank")):
        np.testing.assert_allclose(nis1[s], res.diagnostics[name]["nis"], rtol=1e-7, atol=1e-9)


def test_streaming_split_with_health_equals_one_run(faulty, monkeypatch):
    """The state saved in the middle (NIS windows, event count and recovery samples
    included) and restored in a new filter gives the same run, the recoveries included."""
    session, cam, geo = faulty
    _, seen = _batch_with_inputs(monkeypatch, session, cam, geo, "numba")
    with np.errstate(all="ignore"):
        whole, _, log_w = _stream(seen["args"], seen["kw"])
    ev = seen["args"][0]
    gap_e = int(np.flatnonzero((ev.type == 1) & (ev.t > 2.2))[0])       # the shank's first sample after the gap
    with np.errstate(all="ignore"):
        split, _, log_s = _stream(seen["args"], seen["kw"], split_at=gap_e)
    assert log_s == log_w and any(r == 32 for _, _, r in log_w)
    np.testing.assert_array_equal(split, whole)


def test_hybrid_ekf_needs_the_geometry():
    with pytest.raises(TypeError):
        HybridEKF(FusionParams.default())                   # no invented leg
    with pytest.raises(TypeError):
        HybridEKF(FusionParams.default(), None)
