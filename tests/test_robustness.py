"""Robustness of the fusion: sensor faults, camera loss, filter health.

Faults are injected by post-processing simulated sessions (in memory: the arrays of the
Session read from disk, and the camera measurements); docs/robustness.md lists them with
the measured figures.
"""
from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from legtrack.fusion import FusionGeometry, FusionParams, HybridEKF, run_fusion
from legtrack.fusion.faults import FLAG, FLAG_NAMES, FusionWarning
from legtrack.fusion.screening import screen_imu as _screen_imu
from legtrack.rotations import quat_angle_rad


def _load(path, sigma_depth_m=0.04, seed=0):
    from legtrack.io import read_session
    from legtrack.simulate import read_truth, synthesize_camera_joints
    truth = read_truth(path)
    session = read_session(path)
    cam = synthesize_camera_joints(truth, sigma_depth_m=sigma_depth_m, seed=seed)
    geo = dataclasses.replace(FusionGeometry.from_session(session), q_world_camera=truth.camera.q_world_camera,
                              p_world_camera_m=truth.camera.p_world_camera_m)
    return session, truth, cam, geo


def _with_imu(session, seg, rec=None, **cfg):
    """A copy of the session with one IMU's recording and/or config fields replaced."""
    imu = dict(session.imu)
    if rec is not None:
        imu[seg] = rec
    config = session.config
    if cfg:
        imus = dict(config.imus)
        imus[seg] = dataclasses.replace(imus[seg], **cfg)
        config = dataclasses.replace(config, imus=imus)
    return dataclasses.replace(session, imu=imu, config=config)


def _rec(rec, keep=None, **arrays):
    r = rec if keep is None else rec.slice(keep)
    return dataclasses.replace(r, **{k: v for k, v in arrays.items()})


def _err_cm(res, truth, lo, hi, joints=(1, 2)):
    m = (res.time_s >= lo) & (res.time_s < hi)
    e = np.linalg.norm(res.p_world_joints_m[m] - truth.interp("p_world_joints_m", res.time_s[m]), axis=-1)
    return 100 * np.sqrt(np.mean(e[:, list(joints)] ** 2, axis=0))


def _quiet(fn, *a, **kw):
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        out = fn(*a, **kw)
    return out, [str(x.message) for x in w if issubclass(x.category, FusionWarning)]


@pytest.fixture(scope="module")
def walk26(simulated):
    return _load(simulated("walk", duration_s=26.0, realism="clean", seed=3, render_video=False, static_s=1.0))


@pytest.fixture(scope="module")
def walk_lab(simulated):
    return _load(simulated("walk", duration_s=12.0, realism="lab", seed=5, render_video=False, static_s=1.0))


# Camera loss: the stated recovery criterion (docs/robustness.md).
LOSS_S = (8.0, 18.0)
RECOVERY_S = 3.0
RECOVERY_FACTOR = 2.5


def test_camera_loss_10_s_recovers(walk26):
    """All markers lost for 10 s: the filter bridges on the IMUs (flagged), and within
    RECOVERY_S of the markers' return the knee/ankle error is back within RECOVERY_FACTOR
    of the error before the loss."""
    session, truth, cam, geo = walk26
    lost = (cam.time_s >= LOSS_S[0]) & (cam.time_s < LOSS_S[1])
    P, C = cam.p_camera_joints_m.copy(), cam.cov_camera_joints_m2.copy()
    P[lost], C[lost] = np.nan, np.nan
    cam_lost = dataclasses.replace(cam, p_camera_joints_m=P, cov_camera_joints_m2=C)
    res, msgs = _quiet(run_fusion, session, cam_lost, "fusion", geometry=geo)
    assert np.all(np.isfinite(res.p_world_joints_m))
    before = _err_cm(res, truth, 3.0, LOSS_S[0])
    during = _err_cm(res, truth, LOSS_S[0] + 2.0, LOSS_S[1])
    after = _err_cm(res, truth, LOSS_S[1] + RECOVERY_S, 26.0)
    assert np.all(during > 3 * before), (before, during)          # the loss is real ...
    assert np.all(after < RECOVERY_FACTOR * before), (before, during, after)   # ... and recovered from
    c = res.fault_counts
    assert c["camera_lost_intervals"] == 1
    # a row is 'lost' only camera_lost_s after the last accepted frame
    assert c["camera_lost_s"] == pytest.approx(10.0 - res.params.camera_lost_s, abs=0.05)
    flagged = (res.flags & FLAG["camera_lost"]) != 0
    t = res.time_s
    assert np.all(flagged[(t > LOSS_S[0] + 0.6) & (t < LOSS_S[1] - 0.1)])
    assert not np.any(flagged[(t < LOSS_S[0]) | (t > LOSS_S[1] + 0.1)])
    assert any("camera lost 1 time" in m for m in msgs)


def test_imu_faults_are_bridged_rejected_and_counted(walk_lab):
    """Gaps (0.5 s thigh, 3 s shank), NaN and saturated samples, a disturbed magnetometer:
    the filter continues, every output row is finite, each fault is counted exactly and
    flagged where it happened, and the joint error stays bounded."""
    session, truth, cam, geo = walk_lab
    th, sh = session.imu["thigh"], session.imu["shank"]
    t_th, t_sh = th.time_s, sh.time_s
    keep_th = ~((t_th >= 4.0) & (t_th < 4.5))                  # 0.5 s thigh gap
    keep_sh = ~((t_sh >= 6.0) & (t_sh < 9.0))                  # 3 s shank gap
    gyr, acc = th.gyr_rad_s.copy(), th.acc_m_s2.copy()
    nan_rows = np.arange(300, 310)
    gyr[nan_rows, 1] = np.nan
    rng = 20.0
    sat_rows = np.arange(500, 505)
    gyr[sat_rows, 2] = rng                                      # at +-range: saturated
    acc[700:703] = np.nan                                       # accelerometer only
    mag = sh.mag_uT.copy()
    dist = (t_sh >= 2.0) & (t_sh < 3.0)
    mag[dist] += np.array([0.0, 80.0, 0.0])                    # a strong local field
    th2 = _rec(th, gyr_rad_s=gyr, acc_m_s2=acc)
    sh2 = _rec(sh, mag_uT=mag)
    s2 = _with_imu(_with_imu(session, "thigh", th2.slice(keep_th), gyr_range_rad_s=rng), "shank", sh2.slice(keep_sh))
    clean = run_fusion(session, cam, "fusion", geometry=geo)
    res, msgs = _quiet(run_fusion, s2, cam, "fusion", geometry=geo)
    c = res.fault_counts
    assert res.time_s.shape[0] == keep_th.sum()                # one row per thigh sample present
    assert np.all(np.isfinite(res.p_world_joints_m)) and np.all(np.isfinite(res.q_world_shank))
    assert c["thigh_nonfinite"] == 10 and c["thigh_gyr_saturated"] == 5 and c["thigh_acc_nonfinite"] == 3
    # the 0.5 s gap, and the 10 consecutive NaN samples (0.11 s without a usable sample)
    assert c["thigh_gaps"] == 2 and c["thigh_gap_s"] == pytest.approx(0.51 + 0.11, abs=0.02)
    assert c["shank_gaps"] == 1 and c["shank_gap_s"] == pytest.approx(3.01, abs=0.011)
    assert c["shank_mag_rejected"] == dist.sum() and c["thigh_mag_rejected"] == 0
    assert c["health_recoveries"] == 0
    f, t = res.flags, res.time_s
    assert np.all(f[(t > 6.2) & (t < 8.95)] & FLAG["shank_predicted"])
    assert not np.any(f[((t > 0.02) & (t < 5.9)) | (t > 9.1)] & FLAG["shank_predicted"])
    assert np.sum((f & FLAG["recording_gap"]) != 0) == 1 and t[(f & FLAG["recording_gap"]) != 0][0] == pytest.approx(4.5, abs=0.011)
    assert np.sum((f & FLAG["thigh_rejected"]) != 0) == 15
    assert np.sum((f & FLAG["thigh_acc_rejected"]) != 0) == 3
    assert 0.7 * dist.sum() <= np.sum((f & FLAG["shank_mag_rejected"]) != 0) <= dist.sum()
    assert len(msgs) >= 5
    # After the faults (the shank re-initialised at its first sample after the 3 s gap,
    # imu_gap_reset_s = 1 s) the error is back within 1.5x the clean run's (+0.3 cm);
    # measured 1.2 / 1.5 cm (knee / ankle) at 10-12 s against 1.1 / 1.6 cm clean.
    e_clean, e_fault = _err_cm(clean, truth, 10.0, 12.0), _err_cm(res, truth, 10.0, 12.0)
    assert np.all(e_fault < 1.5 * e_clean + 0.3), (e_clean, e_fault)
    assert c["health_gap_reset"] == 1 and res.diagnostics["health"]["time_s"][0] == pytest.approx(9.0, abs=0.011)


def test_disturbed_magnetometer_rejection_helps_imu_only(walk_lab):
    """A strong local field on the shank for 4 s: rejecting it (norm/dip check) keeps the
    IMU-only shank heading close to the undisturbed run; accepting it does not. With the
    gradient-descent measurement the screening gate does the rejecting; the split filter
    (the default measurement) has its own detector, so it stays close with the gate off too."""
    session, truth, cam, geo = walk_lab
    sh = session.imu["shank"]
    mag = sh.mag_uT.copy()
    dist = (sh.time_s >= 2.0) & (sh.time_s < 6.0)
    mag[dist] = mag[dist] * 1.8 + np.array([10.0, -10.0, 5.0])     # |m| >= 70 uT vs 48 uT
    s2 = _with_imu(session, "shank", _rec(sh, mag_uT=mag))
    gd = FusionParams.default().with_(imu_orientation="gd")
    off = gd.with_(mag_norm_tol=np.inf, mag_dip_tol_deg=np.inf)
    base = run_fusion(session, None, "imu", params=gd, hip="none")
    rej, _ = _quiet(run_fusion, s2, None, "imu", params=gd, hip="none")
    acc_, _ = _quiet(run_fusion, s2, None, "imu", params=off, hip="none")
    assert rej.fault_counts["shank_mag_rejected"] >= 0.95 * dist.sum()
    assert acc_.fault_counts["shank_mag_rejected"] == 0

    def err(r):
        m = (r.time_s >= 2.0) & (r.time_s < 8.0)
        q_t = truth.interp("q_world_shank", r.time_s[m])
        return np.degrees(np.sqrt(np.mean(quat_angle_rad(r.q_world_shank[m], q_t) ** 2)))
    # measured (seed 5): 4.49 deg undisturbed, 4.37 rejected, 4.81 accepted
    assert err(rej) < err(base) + 0.5 and err(rej) < err(acc_), (err(base), err(rej), err(acc_))
    # the split measurement: its own detector rejects the field with the screening gate off
    # (measured: 6.71 undisturbed, 6.90 gate on, 6.78 gate off)
    base_s = run_fusion(session, None, "imu", hip="none")
    open_s, _ = _quiet(run_fusion, s2, None, "imu", params=FusionParams.default().with_(
        mag_norm_tol=np.inf, mag_dip_tol_deg=np.inf), hip="none")
    assert err(open_s) < err(base_s) + 0.5, (err(base_s), err(open_s))


def test_absent_magnetometer(walk_lab):
    session, truth, cam, geo = walk_lab
    s2 = session
    for seg in ("thigh", "shank"):
        r = s2.imu[seg]
        s2 = _with_imu(s2, seg, _rec(r, mag_uT=np.full_like(r.mag_uT, np.nan)))
    res = run_fusion(s2, cam, "fusion", geometry=geo)
    assert res.fault_counts["thigh_mag_absent"] == session.imu["thigh"].time_s.shape[0]
    assert res.fault_counts["thigh_mag_rejected"] == 0
    assert np.all(np.isfinite(res.p_world_joints_m))
    # Weak (docs/robustness.md): the heading starts at 0 and the camera corrects it only
    # slowly: measured 5.5 / 9.6 cm knee / ankle (with the magnetometer ~1.2 / 1.5 cm).
    assert np.all(_err_cm(res, truth, 4.0, 12.0) < 15.0)


def test_accelerometer_clipping_while_running(simulated):
    """An accelerometer clipping during running: samples at +-acc_range_m_s2 are rejected
    (gyro-only update, no knee constraint there). The simulated running in place peaks at
    ~7 g, so the 16 g clip is emulated with a 3 g range (same code path)."""
    session, truth, cam, geo = _load(simulated("run", duration_s=8.0, realism="clean", seed=2, render_video=False,
                                               static_s=1.0))
    rng = 3 * 9.80665
    s2 = session
    n_clip = 0
    for seg in ("thigh", "shank"):
        r = s2.imu[seg]
        acc = np.clip(r.acc_m_s2, -rng, rng)
        n = int(np.sum(np.any(np.abs(acc) >= rng, axis=1)))
        n_clip += n
        s2 = _with_imu(s2, seg, _rec(r, acc_m_s2=acc), acc_range_m_s2=rng)
    assert n_clip > 50
    res, msgs = _quiet(run_fusion, s2, cam, "fusion", geometry=geo)
    assert res.fault_counts["thigh_acc_saturated"] + res.fault_counts["shank_acc_saturated"] == n_clip
    assert any("accelerometer samples rejected" in m for m in msgs)
    assert not np.any(np.isin(res.diagnostics["knee"]["time_s"], session.imu["thigh"].time_s[
        np.any(np.abs(s2.imu["thigh"].acc_m_s2) >= rng, axis=1)]))
    # Measured (docs/robustness.md): unclipped 0.73 / 0.98 cm, clipped samples rejected
    # 1.84 / 1.45 cm, clipped samples used (range unknown) 1.40 / 1.25 cm: at this clipping
    # rate losing the knee constraint costs more than the clipped values do.
    blind = _with_imu(_with_imu(s2, "thigh", acc_range_m_s2=None), "shank", acc_range_m_s2=None)
    e_ok = _err_cm(run_fusion(session, cam, "fusion", geometry=geo), truth, 3.0, 8.0)
    e_rej = _err_cm(res, truth, 3.0, 8.0)
    e_blind = _err_cm(run_fusion(blind, cam, "fusion", geometry=geo), truth, 3.0, 8.0)
    assert np.all(e_rej < 3.0 * e_ok), (e_ok, e_rej, e_blind)


def test_saturation_at_the_stated_range():
    from legtrack.io.model import ImuConfig, ImuRecording
    n = 6
    acc = np.tile([0.0, 0.0, -9.81], (n, 1))
    acc[1, 0] = 156.9
    acc[2, 1] = -156.9
    acc[3, 2] = 156.8
    gyr = np.zeros((n, 3))
    gyr[4, 0] = -34.9
    rec = ImuRecording(time_s=np.arange(n) * 0.01, gyr_rad_s=gyr, acc_m_s2=acc, mag_uT=np.full((n, 3), np.nan))
    cfg = ImuConfig("thigh", "imu/thigh.csv", np.array([1.0, 0, 0, 0]), np.zeros(3), 156.9, 34.9)
    sc = _screen_imu(rec, cfg, FusionGeometry(), FusionParams.default())
    np.testing.assert_array_equal(sc["acc_saturated"], [False, True, True, False, False, False])
    np.testing.assert_array_equal(sc["gyr_saturated"], [False, False, False, False, True, False])
    np.testing.assert_array_equal(sc["keep"], [True, True, True, True, False, True])
    sc0 = _screen_imu(rec, dataclasses.replace(cfg, acc_range_m_s2=None, gyr_range_rad_s=None), FusionGeometry(),
                      FusionParams.default())
    assert not sc0["acc_saturated"].any() and not sc0["gyr_saturated"].any()


def test_frame_rate_hiccups(walk_lab):
    """Irregular frame times, a repeated frame (same time), a duplicated image (same data at
    the next time) and skipped frames: the bad frames are rejected and counted, the rest used."""
    session, truth, cam, geo = walk_lab
    F = cam.time_s.shape[0]
    rng = np.random.default_rng(0)
    t = cam.time_s + rng.uniform(-0.004, 0.004, F)             # jitter (< 1/4 frame)
    order = list(range(F))
    order.insert(101, 100)                                      # frame 100 delivered twice (same time)
    P = cam.p_camera_joints_m.copy()
    C = cam.cov_camera_joints_m2.copy()
    P[201], C[201] = P[200], C[200]                             # image 200 repeated as frame 201
    skip = np.ones(F, bool)
    skip[[150, 151, 250]] = False                               # three frames skipped
    idx = np.array([i for i in order if skip[i]])
    cam2 = dataclasses.replace(cam, time_s=t[idx], p_camera_joints_m=P[idx], p_camera_markers_m=P[idx],
                               cov_camera_joints_m2=C[idx], uv_px=cam.uv_px[idx])
    res, msgs = _quiet(run_fusion, session, cam2, "fusion", geometry=geo)
    c = res.fault_counts
    assert c["camera_out_of_order"] == 1 and c["camera_duplicated"] == 1
    assert c["camera_skipped"] == 4                             # 150, 151, 250 and the duplicate 201
    assert c["camera_frames"] == F - 3 - 1
    assert any("1 out of order, 1 repeated" in m for m in msgs)
    e0 = _err_cm(run_fusion(session, cam, "fusion", geometry=geo), truth, 3.0, 12.0)
    assert np.all(_err_cm(res, truth, 3.0, 12.0) < 1.2 * e0 + 0.2)


def _spiked(session, row=400, seg="thigh"):
    r = session.imu[seg]
    g = r.gyr_rad_s.copy()
    g[row] = [1e300, 0.0, 0.0]          # finite, no stated range: overflows the propagation
    return _with_imu(session, seg, _rec(r, gyr_rad_s=g), gyr_range_rad_s=None)


def test_health_recovery_instead_of_nans(walk_lab):
    """A pathological gyro sample (1e300 rad/s, no stated range) makes the propagation
    overflow: the health check catches the non-finite state, re-initialises that segment
    from its accelerometer and magnetometer, counts it, warns, and the output stays finite
    and returns to the clean run's accuracy within 2 s."""
    session, truth, cam, geo = walk_lab
    s2 = _spiked(session)
    t_spike = session.imu["thigh"].time_s[400]
    res, msgs = _quiet(run_fusion, s2, cam, "fusion", geometry=geo)
    c = res.fault_counts
    assert c["health_recoveries"] >= 1 and c["health_nonfinite"] >= 1
    h = res.diagnostics["health"]
    assert h["segment"][0] == 0 and h["time_s"][0] == pytest.approx(t_spike, abs=0.011)
    assert np.all(np.isfinite(res.x)) and np.all(np.isfinite(res.p_world_joints_m))
    assert 1 <= np.sum((res.flags & FLAG["recovered"]) != 0) <= c["health_recoveries"]
    assert any("filter health" in m for m in msgs)
    e0 = _err_cm(run_fusion(session, cam, "fusion", geometry=geo), truth, t_spike + 2.0, 12.0)
    assert np.all(_err_cm(res, truth, t_spike + 2.0, 12.0) < 1.5 * e0 + 0.3)
    # Without the check the NaN would propagate: the same state, NaN, exists in the log reason.
    assert h["reasons"][0] & 1


def test_streaming_health_api(walk_lab):
    session, truth, cam, geo = walk_lab
    th, sh = session.imu["thigh"], session.imu["shank"]
    f = HybridEKF(FusionParams.default(), geo)
    f.initialize(0.0, [th.gyr_rad_s[0], sh.gyr_rad_s[0]], [th.acc_m_s2[0], sh.acc_m_s2[0]],
                 [th.mag_uT[0], sh.mag_uT[0]])
    assert not f.check_health().any()
    f.P[3, 3] = -1.0
    f.x[16] = np.nan
    np.testing.assert_array_equal(f.check_health(), [4, 1])
    f.reinitialize_segment("shank", sh.acc_m_s2[0], sh.mag_uT[0])
    f.reinitialize_segment("thigh", th.acc_m_s2[0], th.mag_uT[0])
    assert not f.check_health(chol=True).any()
    from legtrack.imu.gradient_descent import initial_orientation
    q = initial_orientation(sh.acc_m_s2[0], sh.mag_uT[0], geo.field_world_uT)
    np.testing.assert_allclose(f.x[16:20], q)
    f.P[0, 10] = f.P[10, 0] = 1.0                              # cross-covariance not PD
    assert np.all(f.check_health(chol=True) == 8) and not f.check_health(chol=False).any()


def test_backends_agree_on_a_faulty_session(simulated):
    """numba kernel == NumPy reference (1e-9) with every fault at once, a health recovery
    and a gap re-initialisation included."""
    session, truth, cam, geo = _load(simulated("walk", duration_s=3.0, realism="lab", seed=4, render_video=False,
                                               static_s=0.5, ramp_s=0.5))
    th, sh = session.imu["thigh"], session.imu["shank"]
    g = th.gyr_rad_s.copy()
    g[50:53, 0] = np.nan
    g[250] = [1e300, 0.0, 0.0]                              # pathological: a health recovery
    a = th.acc_m_s2.copy()
    a[90:95, 2] = -40.0
    gs = sh.gyr_rad_s.copy()
    gs[60, 1] = 25.0
    m = sh.mag_uT.copy()
    m[100:140] += 70.0
    keep_sh = ~((sh.time_s > 1.0) & (sh.time_s < 2.2))      # > imu_gap_reset_s: a reset
    s2 = _with_imu(session, "thigh", _rec(th, gyr_rad_s=g, acc_m_s2=a), gyr_range_rad_s=None, acc_range_m_s2=40.0)
    s2 = _with_imu(s2, "shank", _rec(sh, mag_uT=m, gyr_rad_s=gs).slice(keep_sh), gyr_range_rad_s=25.0)
    P = cam.p_camera_joints_m.copy()
    C = cam.cov_camera_joints_m2.copy()
    P[20:40], C[20:40] = np.nan, np.nan
    P[60], C[60] = P[59], C[59]
    cam2 = dataclasses.replace(cam, p_camera_joints_m=P, cov_camera_joints_m2=C)
    a_, _ = _quiet(run_fusion, s2, cam2, "fusion", geometry=geo, backend="numba")
    b_, _ = _quiet(run_fusion, s2, cam2, "fusion", geometry=geo, backend="numpy")
    assert a_.fault_counts == b_.fault_counts
    assert a_.fault_counts["shank_gaps"] == 1 and a_.fault_counts["shank_gyr_saturated"] == 1
    assert a_.fault_counts["health_recoveries"] >= 1 and a_.fault_counts["health_gap_reset"] == 1
    assert a_.fault_counts["thigh_acc_saturated"] == 5 and a_.fault_counts["camera_duplicated"] == 1
    np.testing.assert_array_equal(a_.flags, b_.flags)
    np.testing.assert_allclose(a_.x, b_.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a_.p_diag, b_.p_diag, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(a_.p_world_joints_m, b_.p_world_joints_m, rtol=0, atol=1e-9)
    for kind in a_.diagnostics:
        for name, v in a_.diagnostics[kind].items():
            np.testing.assert_allclose(v, b_.diagnostics[kind][name], rtol=1e-7, atol=1e-9, err_msg=f"{kind}/{name}")


def test_flags_written_backwards_compatibly(walk_lab, tmp_path):
    session, truth, cam, geo = walk_lab
    s2 = _spiked(session)
    res, _ = _quiet(run_fusion, s2, cam, "fusion", geometry=geo)
    paths = res.write(tmp_path)
    lines = paths["flags"].read_text().splitlines()
    assert lines[0] == ",".join(("time_s", "flags") + FLAG_NAMES)
    assert len(lines) == 1 + res.time_s.shape[0]
    rows = np.loadtxt(paths["flags"], delimiter=",", skiprows=1)
    np.testing.assert_array_equal(rows[:, 1].astype(np.int64), res.flags)
    bits = rows[:, 2:].astype(np.int64)
    np.testing.assert_array_equal((bits << np.arange(len(FLAG_NAMES))).sum(axis=1), res.flags)
    d = np.load(paths["diagnostics"])
    np.testing.assert_array_equal(d["meta/flags"], res.flags)
    assert d["health/segment"].shape[0] == res.fault_counts["health_recoveries"]
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]    # no temp file left


def test_nis_window_recovery_both_backends(simulated):
    """The sliding-window NIS check: the paper preset's frozen rates make measurement 1
    inconsistent (NIS per dof in the hundreds); with the window check on (it is off in that
    preset) it re-initialises segments, identically in both backends; the default preset
    never fires it on the same session."""
    session, truth, cam, geo = _load(simulated("walk", duration_s=3.0, realism="lab", seed=4, render_video=False,
                                               static_s=0.5, ramp_s=0.5))
    p = FusionParams.paper().with_(health_nis_max=100.0, health_nis_window=50)
    a_, msgs = _quiet(run_fusion, session, cam, "fusion", params=p, geometry=geo, backend="numba")
    b_, _ = _quiet(run_fusion, session, cam, "fusion", params=p, geometry=geo, backend="numpy")
    assert a_.fault_counts["health_nis_window"] >= 1 and a_.fault_counts == b_.fault_counts
    np.testing.assert_array_equal(a_.diagnostics["health"]["reasons"], b_.diagnostics["health"]["reasons"])
    np.testing.assert_allclose(a_.x, b_.x, rtol=0, atol=1e-9)
    assert any("nis_window" in m for m in msgs)
    assert run_fusion(session, cam, "fusion", params=FusionParams.paper(), geometry=geo).fault_counts[
        "health_recoveries"] == 0
    assert run_fusion(session, cam, "fusion", geometry=geo).fault_counts["health_recoveries"] == 0
