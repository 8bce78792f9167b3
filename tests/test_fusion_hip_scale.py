"""The reprojection hips' depth scale from the camera's own hip depths (docs/model.md, section 7e)."""
from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from legtrack.fusion import FusionGeometry, FusionParams, run_fusion
from legtrack.fusion.hip_scale import marker_patterns, reprojection_depth_scale


def _frames(rho_r, rho_a, seed=0, duration_s=12.0, noise_m=0.01):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 1 / 30)
    z = 2.2 + 0.05 * np.sin(2 * np.pi * 0.9 * t)
    z_r = z * (1 + rho_r) + rng.normal(0, noise_m, t.shape)
    z_a = z * (1 + rho_a) + rng.normal(0, noise_m, t.shape)
    return t, z, z_r, z_a


def test_the_estimate_is_the_posterior_mean_by_hand():
    t, _, z_r, z_a = _frames(0.03, 0.002)
    pat = np.full(t.shape, 7)
    pat[:30] = 1                                  # one marker: the pooled estimate
    pat[30:45] = 3                                # a rare set (half a second): the pooled estimate
    s_r, s_a = 0.02, 0.005
    ds = reprojection_depth_scale(t, z_r, z_a, pat, s_r, s_a, block_s=1.0, min_blocks=3)
    # by hand, all frames with two markers or more (sets 3 and 7), then set 7 alone
    for sel, key in ((pat != 1, -1), (pat == 7, 7)):
        d = z_r[sel] / z_a[sel] - 1
        blk = np.floor((t[sel] - t[sel][0]) / 1.0).astype(int)
        means = np.array([d[blk == b].mean() for b in np.unique(blk)])
        v = np.pi / 2 * means.var(ddof=1) / means.size
        rho = s_r ** 2 / (s_r ** 2 + s_a ** 2 + v) * np.median(means)
        assert ds.by_pattern[key]["rho"] == pytest.approx(rho, rel=1e-12)
        assert ds.by_pattern[key]["var_rho"] == pytest.approx(s_r ** 2 * (s_a ** 2 + v) / (s_r ** 2 + s_a ** 2 + v),
                                                              rel=1e-12)
    assert 3 not in ds.by_pattern
    np.testing.assert_allclose(ds.factor[pat == 7], 1 / (1 + ds.by_pattern[7]["rho"]))
    np.testing.assert_allclose(ds.factor[pat != 7], 1 / (1 + ds.by_pattern[-1]["rho"]))
    # the written scale 3 % off, the camera's 0.2 %: the difference, shrunk by the priors
    assert ds.by_pattern[7]["rho"] == pytest.approx(0.028 * s_r ** 2 / (s_r ** 2 + s_a ** 2), abs=1e-3)
    off = reprojection_depth_scale(t, z_r, z_a, pat, 0.0, s_a)
    assert np.all(off.factor == 1.0) and off.by_pattern == {}



def test_a_set_seen_in_a_few_isolated_frames_takes_the_pooled_estimate():
    t, _, z_r, z_a = _frames(0.03, 0.0)
    pat = np.full(t.shape, 7)
    pat[[40, 100, 160]] = 5                       # three frames, three blocks: too few frames
    z_r[[40, 100, 160]] *= 1.2                    # their own scale would be far off
    ds = reprojection_depth_scale(t, z_r, z_a, pat, 0.02, 0.005, min_blocks=3)
    assert 5 not in ds.by_pattern
    np.testing.assert_allclose(ds.factor[pat == 5], 1 / (1 + ds.by_pattern[-1]["rho"]))
    own = reprojection_depth_scale(t, z_r, z_a, pat, 0.02, 0.005, min_blocks=3, min_frames=3)
    assert own.by_pattern[5]["blocks"] == 3 and own.by_pattern[5]["rho"] > 0.1

def test_the_posterior_variance_is_the_error_over_sessions():
    """Sessions drawn from the priors: the corrected scale's error has the stated variance,
    below both the uncorrected (sigma_r^2) and the fully corrected (sigma_a^2 + v) ones."""
    s_r, s_a = 0.02, 0.02
    rng = np.random.default_rng(3)
    err, var, err_full = [], [], []
    for k in range(400):
        rho_r, rho_a = rng.normal(0, s_r), rng.normal(0, s_a)
        t, _, z_r, z_a = _frames(rho_r, rho_a, seed=k, duration_s=6.0)
        est = reprojection_depth_scale(t, z_r, z_a, np.full(t.shape, 7), s_r, s_a).by_pattern[7]
        err.append(est["rho"] - rho_r)
        err_full.append(est["d"] - rho_r)
        var.append(est["var_rho"])
    mse = np.mean(np.square(err))
    assert mse == pytest.approx(np.mean(var), rel=0.2)
    assert mse < 0.75 * s_r ** 2 and mse < 0.75 * np.mean(np.square(err_full))


def test_marker_patterns():
    uv = np.full((3, 3, 2), np.nan)
    uv[0] = 1.0
    uv[1, 1:] = 2.0
    assert marker_patterns(uv).tolist() == [7, 6, 0]


@pytest.fixture(scope="module")
def written_long(simulated):
    """Clean 8 s walk in place, camera joints synthesised from the truth (1 cm depth noise: a
    good area depth), the segment lengths written 3 % long (the subject model wrong)."""
    from legtrack.io import read_session
    from legtrack.simulate import read_truth, synthesize_camera_joints
    path = simulated("walk", duration_s=8.0, realism="clean", seed=5, render_video=False, static_s=1.5)
    truth, session = read_truth(path), read_session(path)
    session = dataclasses.replace(session, config=dataclasses.replace(session.config, camera=truth.camera))
    cam = synthesize_camera_joints(truth, sigma_px=0.3, sigma_depth_m=0.01, seed=2)
    c = truth.camera
    geo = FusionGeometry.from_session(session)
    geo = dataclasses.replace(geo, q_world_camera=c.q_world_camera, p_world_camera_m=c.p_world_camera_m,
                              length_m=np.asarray(geo.length_m, float) * 1.03)
    return session, truth, cam, geo


def test_a_wrong_subject_model_leaves_the_fused_hip_below_both(written_long):
    session, truth, cam, geo = written_long
    t0 = float(truth.static_s) + 0.5

    def hip_cm(sigma):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = run_fusion(session, cam, "fusion", FusionParams.default().with_(hip_depth_scale_sigma=sigma),
                           geometry=geo)
        rows = r.time_s >= t0
        e = r.p_world_joints_m[rows, 0] - truth.interp("p_world_joints_m", r.time_s[rows])[:, 0]
        return 100 * np.sqrt(np.mean(np.sum(e ** 2, axis=1)))

    tf = np.asarray(cam.time_s)
    sel = tf >= t0
    pc = np.asarray(cam.p_camera_joints_m)[sel, 0]
    from legtrack.rotations import quat_to_matrix
    pw = pc @ quat_to_matrix(geo.q_world_camera).T + np.asarray(geo.p_world_camera_m)
    camera_cm = 100 * np.sqrt(np.mean(np.sum((pw - truth.interp("p_world_joints_m", tf[sel])[:, 0]) ** 2, axis=1)))
    off_cm, on_cm = hip_cm(0.0), hip_cm(0.02)
    # 3 % of ~2.2 m through the reprojection: several cm; the camera's own hip ~1 cm (noise)
    assert off_cm > 3.0
    assert on_cm < 0.6 * camera_cm and on_cm < 0.2 * off_cm
