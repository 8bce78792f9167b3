"""Offline smoothing of the camera's depth filter (``legtrack.camera.smooth``).

Known answers:

- the RTS smoother on a linear Gaussian model (with a reset of part of the state in the
  middle, as ``DepthFilter.reset_marker`` does) equals the brute-force batch
  least-squares solution over all states, means and covariances, to 1e-9;
- the depth filter alone on a swinging leg (exact rays, noisy areas): the smoothed depth
  error is below the filtered one; at a marker reset the recorded map ``A`` and prior are
  ``P_prior = A P_post A^T + F W F^T + Q``;
- the whole batch tracker on a simulated run seen by a yawed camera: the offline tilt runs,
  the smoothed joint depths are nearer the ground truth than the causal ones and than those
  smoothed without the tilt, the knee's and ankle's own process noise brings theirs nearer,
  so does the blob moments' tilt (``offline_tilt_moments``), and the streaming tracker's
  results are unchanged.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from legtrack.camera.depth import DepthFilter, DepthParams
from legtrack.camera.smooth import rts_smooth, smooth_depth_log


def _linear_model(seed: int = 3, N: int = 40, n: int = 4, m: int = 2):
    """A random linear Gaussian model, simulated; a reset of states 0 and 2 before step 25."""
    rng = np.random.default_rng(seed)
    F = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    L = 0.2 * rng.normal(size=(n, n))
    Q = L @ L.T + 0.01 * np.eye(n)
    H = rng.normal(size=(m, n))
    R = np.diag(rng.uniform(0.05, 0.3, m))
    m0, P0 = rng.normal(size=n), np.diag(rng.uniform(0.5, 2.0, n))
    reset_at, reset_idx = 25, [0, 2]
    T = np.eye(n)
    T[reset_idx, :] = 0.0
    u = np.zeros(n)
    u[reset_idx] = rng.normal(size=2)
    W = np.zeros((n, n))
    W[reset_idx, reset_idx] = [0.7, 0.4]
    # the model: x_k = F (T_k x_{k-1} + u_k + w_reset) + w,  z_k = H x_k + v
    x = rng.multivariate_normal(m0, P0)
    zs = []
    for k in range(N):
        if k > 0:
            if k == reset_at:
                x = T @ x + u + rng.multivariate_normal(np.zeros(n), W)
            x = F @ x + rng.multivariate_normal(np.zeros(n), Q)
        zs.append(H @ x + rng.multivariate_normal(np.zeros(m), R))
    return dict(F=F, Q=Q, H=H, R=R, m0=m0, P0=P0, T=T, u=u, W=W, reset_at=reset_at, z=np.array(zs))


def _kalman(mod):
    """Forward Kalman filter storing priors, posteriors and the maps A_k (the reset inside A)."""
    F, Q, H, R = mod["F"], mod["Q"], mod["H"], mod["R"]
    xp, Pp, xo, Po, A = [], [], [], [], []
    x, P = mod["m0"], mod["P0"]
    for k, z in enumerate(mod["z"]):
        if k == 0:
            Ak = np.eye(len(x))
        else:
            if k == mod["reset_at"]:
                x, P = mod["T"] @ x + mod["u"], mod["T"] @ P @ mod["T"].T + mod["W"]
                Ak = F @ mod["T"]
            else:
                Ak = F
            x, P = F @ x, F @ P @ F.T + Q
        xp.append(x)
        Pp.append(P)
        A.append(Ak)
        S = H @ P @ H.T + R
        K = np.linalg.solve(S, H @ P).T
        x = x + K @ (z - H @ x)
        P = (np.eye(len(x)) - K @ H) @ P
        xo.append(x)
        Po.append(P)
    return tuple(np.array(v) for v in (xp, Pp, xo, Po, A))


def _batch_least_squares(mod):
    """All states at once: minimise the prior, process and measurement terms (normal equations);
    mean = the solution, covariance = the inverse of the information matrix."""
    F, Q, H, R = mod["F"], mod["Q"], mod["H"], mod["R"]
    N, n = len(mod["z"]), len(mod["m0"])
    info = np.zeros((N * n, N * n))
    vec = np.zeros(N * n)

    def add(G, c, Cov):
        # a term (G x - c)^T Cov^-1 (G x - c), G (r, N n)
        Wi = np.linalg.inv(Cov)
        info[:] += G.T @ Wi @ G
        vec[:] += G.T @ Wi @ c

    G = np.zeros((n, N * n))
    G[:, :n] = np.eye(n)
    add(G, mod["m0"], mod["P0"])
    for k in range(1, N):
        if k == mod["reset_at"]:
            Ak, ck, Ck = F @ mod["T"], F @ mod["u"], F @ mod["W"] @ F.T + Q
        else:
            Ak, ck, Ck = F, np.zeros(n), Q
        G = np.zeros((n, N * n))
        G[:, k * n:(k + 1) * n] = np.eye(n)
        G[:, (k - 1) * n:k * n] = -Ak
        add(G, ck, Ck)
    for k in range(N):
        G = np.zeros((H.shape[0], N * n))
        G[:, k * n:(k + 1) * n] = H
        add(G, mod["z"][k], R)
    cov = np.linalg.inv(info)
    mean = cov @ vec
    return mean.reshape(N, n), np.array([cov[k * n:(k + 1) * n, k * n:(k + 1) * n] for k in range(N)])


def test_rts_equals_batch_least_squares_with_a_reset():
    mod = _linear_model()
    xp, Pp, xo, Po, A = _kalman(mod)
    start = np.zeros(len(xp), bool)
    start[0] = True
    xs, Ps = rts_smooth(xp, Pp, xo, Po, A, start)
    mean, cov = _batch_least_squares(mod)
    np.testing.assert_allclose(xs, mean, atol=1e-9, rtol=0)
    np.testing.assert_allclose(Ps, cov, atol=1e-9, rtol=0)
    # the last step is the filter's own posterior; every earlier one is tighter than the filter
    np.testing.assert_allclose(xs[-1], xo[-1], atol=1e-12)
    assert all(np.trace(Ps[k]) < np.trace(Po[k]) - 1e-6 for k in range(len(xp) - 1))


def test_rts_stretches_are_independent():
    """A stretch start cuts the link: each stretch smoothed alone gives the same answer."""
    mod = _linear_model(seed=5, N=30)
    xp, Pp, xo, Po, A = _kalman(mod)
    start = np.zeros(30, bool)
    start[[0, 12]] = True
    xs, Ps = rts_smooth(xp, Pp, xo, Po, A, start)
    a = rts_smooth(xp[:12], Pp[:12], xo[:12], Po[:12], A[:12], start[:12])
    b = rts_smooth(xp[12:], Pp[12:], xo[12:], Po[12:], A[12:], start[12:])
    np.testing.assert_allclose(xs, np.r_[a[0], b[0]], atol=1e-12)
    np.testing.assert_allclose(Ps, np.r_[a[1], b[1]], atol=1e-12)
    np.testing.assert_allclose(xs[11], xo[11], atol=1e-12)


def test_smoothed_depth_filter_beats_the_forward_one_on_a_swinging_leg():
    from legtrack.camera.synth import leg_markers_camera
    rng = np.random.default_rng(1)
    t = np.arange(240) / 30.0
    _, pm, _, _ = leg_markers_camera(t, offsets_m=((0, 0, 0),) * 3, out_of_plane_rad=0.05)
    A = 0.05 ** 2
    D = (np.linalg.norm(pm[0, 0] - pm[0, 1]), np.linalg.norm(pm[0, 1] - pm[0, 2]))
    f = DepthFilter(DepthParams(), D)
    log, filt = [], []
    for i in range(len(t)):
        a = A / pm[i][:, 2] ** 2 * (1 + 0.03 * rng.normal(size=3))
        if i == 120:
            f.reset_marker(1, float(np.median(f.x[:3])), 0.15)    # a reset, as after a gap
        log.append(f.update(t[i], pm[i] / pm[i][:, 2:3], a, np.ones(3), A))
        filt.append(f.x[:3].copy())
    assert log[0].A is None and log[1].A is not None
    # at the reset, the recorded map and priors are the reset then the constant-velocity step:
    # P_prior = A P_post A^T + F W F^T + Q (W the reset's own variance), x_prior = A x_post + F u
    F, Q = f._transition(float(t[120] - t[119]))
    u, W = np.zeros(9), np.zeros((9, 9))
    u[1] = log[120].x_prior[1] - log[120].x_prior[4] * float(t[120] - t[119])   # the reset's depth
    W[1, 1], W[4, 4] = 0.15 ** 2, DepthParams().initial_velocity_sigma_m_s ** 2
    Ar, post = log[120].A, log[119]
    T = np.eye(9)
    T[[1, 4]] = 0.0
    np.testing.assert_allclose(Ar, F @ T, atol=1e-15)
    np.testing.assert_allclose(log[120].P_prior, Ar @ post.P_post @ Ar.T + F @ W @ F.T + Q, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(log[120].x_prior, Ar @ post.x_post + F @ u, rtol=1e-12, atol=1e-15)
    assert log[120].x_prior[4] == 0.0 and u[1] == pytest.approx(float(np.median(post.x_post[:3])), rel=1e-12)
    have, xs, Ps = smooth_depth_log(log)
    assert have.all()
    z = pm[..., 2]
    rms_f = np.sqrt(np.mean((np.array(filt) - z)[30:] ** 2, axis=0))
    rms_s = np.sqrt(np.mean((xs[:, :3] - z)[30:] ** 2, axis=0))
    assert np.all(rms_s < 0.9 * rms_f), (rms_s, rms_f)    # measured 0.80 / 0.96 / 0.93 against 1.42 / 1.55 / 1.12 cm
    # the smoother's own sd is below the filter's, and it predicts its error (within 2x)
    sd_s = np.sqrt(np.median(np.diagonal(Ps, axis1=1, axis2=2)[30:, :3], axis=0))
    sd_f = np.sqrt(np.median(np.array([np.diag(u.P_post)[:3] for u in log])[30:], axis=0))
    assert np.all(sd_s < sd_f)
    assert np.all((rms_s > 0.5 * sd_s) & (rms_s < 2.0 * sd_s)), (rms_s, sd_s)


def test_batch_tracker_smoothed_depths_nearer_the_truth(simulated):
    import dataclasses
    from legtrack.camera import CameraParams, CameraTracker
    from legtrack.camera.track import finish_track, iter_video_frames, track_frames
    from legtrack.io import read_session
    from legtrack.simulate import read_truth
    path = simulated("run", duration_s=12.0, realism="clean", seed=2, camera_yaw_deg=-15.0)
    s = read_session(path, load_reference=False)
    truth = read_truth(path)
    cols, tracker = track_frames(s)
    smoothed = finish_track(cols, tracker)
    # the offline tilt ran: the recording's yaw was clear (the simulator's -15 deg for a right
    # leg is +15 in the estimator's convention; measured +11.0) and the depth filter ran again
    psi, info = tracker.offline_yaw
    assert tracker.lateral.sign == 1.0 and 5.0 < math.degrees(psi) < 20.0, (psi, info)
    refined = tracker.depth_log_refined
    assert refined is not None and len(refined) == len(tracker.depth_log)
    assert info["psi_passes_deg"] == [math.degrees(psi)]          # one pass by default
    # the NIS check keeps this yaw (the right sign, below its negative and the optical axis)
    tracker.depth_log_refined = None
    checked = finish_track(cols, tracker, dataclasses.replace(CameraParams(), offline_tilt_nis_check=True))
    nis = tracker.offline_yaw[1]["nis"]
    assert nis["yaw"] < min(nis["negative"], nis["optical_axis"]), nis
    np.testing.assert_array_equal(checked.depth_m, smoothed.depth_m)
    # further passes: each pass's yaw recorded, at most the number asked for
    tracker.depth_log_refined = None
    finish_track(cols, tracker, dataclasses.replace(CameraParams(), offline_tilt_iterations=3))
    assert 1 <= len(tracker.offline_yaw[1]["psi_passes_deg"]) <= 3
    assert tracker.offline_yaw[1]["psi_passes_deg"][0] == math.degrees(psi)
    tracker.depth_log_refined = None
    no_tilt = finish_track(cols, tracker, dataclasses.replace(CameraParams(), offline_tilt=False))
    assert tracker.depth_log_refined is None
    causal = finish_track(cols, tracker, dataclasses.replace(CameraParams(), smooth_depth=False))
    moving = truth.frame_true_time_s >= float(truth.static_s)
    zt = truth.p_camera_joints_m[moving, :, 2]

    def rms(tr):
        return np.sqrt(np.nanmean((tr.p_camera_joints_m[moving, :, 2] - zt) ** 2, axis=0))

    r_s, r_c, r_n = rms(smoothed), rms(causal), rms(no_tilt)
    # measured 2.28 / 2.57 / 2.90 (default), 4.0 / 5.2 / 5.2 (smoothed without the tilt), 4.4 / 4.5 / 4.9 cm (causal)
    assert r_s.mean() < 0.9 * r_c.mean() and np.all(r_s < 1.1 * r_c), (r_s, r_c)
    assert np.all(r_s < 0.9 * r_n), (r_s, r_n)
    # the knee's and ankle's own process noise: with the hip's 4 m/s^2 for all three
    # 2.24 / 3.09 / 3.65 cm
    r_y = rms(finish_track(cols, tracker, dataclasses.replace(CameraParams(), offline_depth_accel_sigma_m_s2=(4.0, 4.0, 4.0))))
    assert np.all(r_s[1:] < 0.9 * r_y[1:]) and r_s[0] < 1.05 * r_y[0], (r_s, r_y)
    # the moments' tilt (off by default): these 13.6 px blobs, turned 15 deg from the camera,
    # have moments that scatter ~1 % frame to frame, so they weigh > 0.9 against the
    # segment's 4 %, and the depths come nearer (measured 0.97 / 1.26 / 1.81 cm)
    from legtrack.camera.track import moments_weights
    w = moments_weights(np.array([np.full(3, np.nan) if u[2] is None else u[2][7] for u in tracker.depth_log]),
                        CameraParams().offline_segment_tilt_sigma)
    assert np.all(w > 0.9), w
    r_m = rms(finish_track(cols, tracker, dataclasses.replace(CameraParams(), offline_tilt_moments=True)))
    assert np.all(r_m < 0.7 * r_y), (r_m, r_y)
    # only the depths (and what follows from them) change: statuses and centroids are the same
    assert np.array_equal(smoothed.status, causal.status)
    np.testing.assert_array_equal(smoothed.uv_px, causal.uv_px)
    np.testing.assert_array_equal(np.isfinite(smoothed.depth_m), np.isfinite(causal.depth_m))
    # covariance outputs consistent with the depths: cov_depth_m2's diagonal is the joint's z variance
    d = np.diagonal(smoothed.cov_depth_m2, axis1=1, axis2=2)
    np.testing.assert_allclose(d, smoothed.cov_camera_joints_m2[..., 2, 2], rtol=1e-12, equal_nan=True)
    ok = np.isfinite(d)
    np.testing.assert_allclose(d[ok], (smoothed.depth_sigma_m ** 2 + 0.005 ** 2)[ok], rtol=1e-9)
    assert np.nanmedian(smoothed.depth_sigma_m) < np.nanmedian(causal.depth_sigma_m)
    # the causal finish is the streaming tracker, frame by frame
    cfg = s.config
    trk = CameraTracker(cfg.camera, cfg.markers, cfg.subject)
    assert trk.depth_log is None
    for i, frame in iter_video_frames(s):
        r = trk.process(frame, float(s.frame_times_s[i]))
        if i == 40:
            break
    np.testing.assert_allclose(r.depth_m, causal.depth_m[40], rtol=0, atol=1e-12, equal_nan=True)
    np.testing.assert_allclose(r.p_camera_joints_m, causal.p_camera_joints_m[40], rtol=0, atol=1e-12, equal_nan=True)


def test_stacked_gains_equal_step_by_step_solves_bit_for_bit():
    """``gains_transposed`` solves all steps at once; each gain is the one solved alone."""
    from legtrack.camera.smooth import gains_transposed
    mod = _linear_model(seed=7, N=40)
    xp, Pp, xo, Po, A = _kalman(mod)
    Pp = Pp.copy()
    Pp[20:30, 0, :] = Pp[20:30, :, 0] = 0.0      # a state held fixed on some steps (no prior variance)
    Pp[33] = 0.0                                  # and a step with no variance at all
    start = np.zeros(40, bool)
    start[[0, 12]] = True
    got = gains_transposed(Pp, Po, A, start)
    for k in range(39):
        act = np.flatnonzero(np.diag(Pp[k + 1]) > 0.0)
        if start[k + 1] or act.size == 0:
            assert got[k] is None
            continue
        AP = A[k + 1] @ Po[k]
        want = np.zeros_like(AP)
        want[act] = np.linalg.solve(Pp[k + 1][np.ix_(act, act)], AP[act])
        assert got[k].tobytes() == want.tobytes()
    assert got[39] is None
